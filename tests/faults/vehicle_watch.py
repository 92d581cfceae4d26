"""Ground truth for fault tests: every vehicle's position straight from its simvehicle.

A simvehicle streams every frame to every client that sent it a datagram recently
(simvehicle/clients.py), so one UDP socket that sends a GCS HEARTBEAT to each vehicle once a
second receives the GLOBAL_POSITION_INT stream the agents asked for, without asking for
anything itself. That keeps working while the bus is down (router restarted, a link cut),
when the agents' own states cannot be seen, so the minimum separation over a whole flight
is measured here, in 3-D, from the vehicles themselves.

Each position is placed at the instant the vehicle itself stamped it (time_boot_ms, on the
wall clock by :class:`VehicleClock`), not at the instant it was read here: a datagram held up
on its way (a loaded machine, Docker's userland proxy of a published port, a netem link) would
otherwise be compared, as if current, with another vehicle's newer position.
"""

from __future__ import annotations

import math
import selectors
import socket
import threading
import time
from collections import deque

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.maths.geodesy import global_to_ned

HEARTBEAT_PERIOD_S = 1.0
#: A position older than this (wall seconds) is left out of the separation: a vehicle that
#: stopped streaming (restarting) must not be compared at a stale place. Younger ones are
#: carried forward along their velocity to the instant of the sample they are compared with.
MAX_AGE_S = 0.25
OWN_SYSID = 251
#: How far back (wall s) a vehicle's clock offset is taken from: the quickest delivery over
#: this window. Long enough that a held-up burst never sets it; short enough to follow a
#: simvehicle whose simulated time slipped (it lets time slip when over 2 s behind).
CLOCK_WINDOW_S = 10.0


class VehicleClock:
    """Wall time of a vehicle's own instants (time_boot_ms, in simulated ms at ``speedup``).

    The offset from the vehicle's clock to the wall is its smallest receive-minus-stamp over
    the last ``window_s`` (the quickest delivery: the usual one-way estimate); a clock that
    goes back (the vehicle rebooted) starts the estimate again."""

    def __init__(self, speedup: float, window_s: float = CLOCK_WINDOW_S) -> None:
        self.speedup = speedup
        self.window_s = window_s
        self._lags: deque[tuple[float, float]] = deque()  # (receive s, lag s), lags rising
        self._last_boot_s = -math.inf

    def wall_s(self, time_boot_ms: int, recv_s: float) -> float:
        boot_s = time_boot_ms * 1e-3 / self.speedup
        if boot_s < self._last_boot_s:
            self._lags.clear()
        self._last_boot_s = boot_s
        lag = recv_s - boot_s
        while self._lags and self._lags[-1][1] >= lag:
            self._lags.pop()
        self._lags.append((recv_s, lag))
        while self._lags[0][0] < recv_s - self.window_s:
            self._lags.popleft()
        return boot_s + self._lags[0][1]


class VehicleWatch:
    """Latest NED position of each vehicle and the minimum 3-D separation seen over time."""

    def __init__(self, urls: dict[int, str], origin: tuple[float, float, float], speedup: float,
                 local_hosts: dict[int, str] | None = None) -> None:
        """``local_hosts``: the address to reach vehicle ``sysid`` from (default loopback;
        a vehicle in a network namespace is reached from this side of its veth link)."""
        self.origin = origin
        self.speedup = speedup
        self._socks: dict[str, socket.socket] = {}
        self._targets: dict[int, tuple[socket.socket, tuple[str, int]]] = {}
        for sysid, url in urls.items():
            host = (local_hosts or {}).get(sysid, "127.0.0.1")
            if host not in self._socks:
                sock = self._socks[host] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.bind((host, 0))
                sock.setblocking(False)
            self._targets[sysid] = (self._socks[host], _address(url))
        self._mav = mavlink2.MAVLink(None, srcSystem=OWN_SYSID, srcComponent=190)
        self._parsers: dict[tuple[str, int], mavlink2.MAVLink] = {}
        self._clocks: dict[int, VehicleClock] = {}
        self._lock = threading.Lock()
        # sysid -> (wall s of the vehicle's stamp, NED m, NED m/s)
        self.pos: dict[int, tuple[float, np.ndarray, np.ndarray]] = {}
        self.heard_s: dict[int, float] = {}  # sysid -> wall s a position last came in
        # (wall s of the vehicle's stamp, separation m, sysid a, sysid b) of every position sample
        self.samples: deque[tuple[float, float, int, int]] = deque(maxlen=500_000)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vehicle-watch", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        for sock in self._socks.values():
            sock.close()

    def _send_heartbeats(self) -> None:
        frame = self._mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID,
                                           0, 0, mavlink2.MAV_STATE_ACTIVE).pack(self._mav)
        for sock, address in self._targets.values():
            try:
                sock.sendto(frame, address)
            except OSError:
                pass  # a vehicle restarting: ICMP unreachable comes back on the socket

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        for sock in self._socks.values():
            sel.register(sock, selectors.EVENT_READ)
        next_beat = 0.0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_beat:
                    self._send_heartbeats()
                    next_beat = now + HEARTBEAT_PERIOD_S
                for key, _events in sel.select(timeout=0.2):
                    self._drain(key.fileobj)
        finally:
            sel.close()

    def _drain(self, sock: socket.socket) -> None:
        while True:
            try:
                data, address = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # ICMP error of an earlier send: read on
            parser = self._parsers.get(address)
            if parser is None:
                parser = self._parsers[address] = mavlink2.MAVLink(None)
                parser.robust_parsing = True
            try:
                msgs = parser.parse_buffer(data) or []
            except mavlink2.MAVError:
                continue
            for msg in msgs:
                if msg.get_type() == "GLOBAL_POSITION_INT":
                    self._on_position(msg)

    def _on_position(self, msg) -> None:
        sysid = msg.get_srcSystem()
        if sysid not in self._targets or (msg.lat == 0 and msg.lon == 0):
            return
        now = time.time()
        ned = global_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, self.origin)
        vel = np.array([msg.vx, msg.vy, msg.vz]) * 0.01
        clock = self._clocks.setdefault(sysid, VehicleClock(self.speedup))
        at = clock.wall_s(msg.time_boot_ms, now)
        with self._lock:
            self.pos[sysid] = (at, ned, vel)
            self.heard_s[sysid] = now
            others = [(j, p + v * (at - t) * self.speedup) for j, (t, p, v) in self.pos.items()
                      if j != sysid and abs(at - t) <= MAX_AGE_S]
            if others:
                d = [float(np.linalg.norm(p - ned)) for _, p in others]
                k = int(np.argmin(d))
                self.samples.append((at, d[k], sysid, others[k][0]))

    # --- what tests read ----------------------------------------------------------------

    def min_separation_since(self, t0_s: float) -> tuple[float, int, int, float, int]:
        """(metres, sysid a, sysid b, wall time, samples) of the closest approach of any two
        vehicles measured since wall time ``t0_s``."""
        with self._lock:
            window = [s for s in self.samples if s[0] >= t0_s]
        if not window:
            return float("inf"), 0, 0, t0_s, 0
        t, d, a, b = min(window, key=lambda s: s[1])
        return d, a, b, t, len(window)

    def last_heard_s(self, sysid: int) -> float:
        with self._lock:
            return self.heard_s.get(sysid, 0.0)


def _address(url: str) -> tuple[str, int]:
    host, port = url.split("://", 1)[1].rsplit(":", 1)
    return host, int(port)
