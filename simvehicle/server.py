"""The event loop: one UDP socket per vehicle, one selector, all physics stepped together.

Simulated time advances in fixed steps of ``STEP_S``; at ``speedup`` F, F simulated seconds
pass per wall second. When the process falls behind (a loaded machine) it runs at most
``MAX_CATCHUP_STEPS`` steps per turn and lets simulated time slip rather than burst.
"""

from __future__ import annotations

import logging
import selectors
import socket
import threading
import time
from typing import Callable

from simvehicle.config import VehicleConfig
from simvehicle.errors import ConfigError
from simvehicle.fleet import Fleet
from simvehicle.vehicle import SimVehicle

log = logging.getLogger(__name__)
STEP_S = 0.04  # 25 Hz: ample for a velocity loop with a 0.35 s lag, half the cost of 50 Hz
MAX_CATCHUP_STEPS = 50
WALL_TICK_S = 0.2
MAX_DATAGRAMS_PER_WAKE = 64
RECV_BYTES = 65535


class Server:
    """Runs the vehicles of ``configs``; :meth:`run` blocks, :meth:`start` uses a thread."""

    def __init__(self, configs: list[VehicleConfig], speedup: float = 1.0, seed: int = 0) -> None:
        if not configs:
            raise ConfigError("no vehicles to run")
        if not speedup > 0.0:
            raise ConfigError(f"--speedup {speedup}: must be positive")
        self.speedup = float(speedup)
        self.fleet = Fleet(configs[0].home, len(configs), seed)
        self.selector = selectors.DefaultSelector()
        self.vehicles: list[SimVehicle] = []
        self.sockets: list[socket.socket] = []
        self.time_s = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        try:
            for cfg in configs:
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self.sockets.append(sock)
                try:
                    sock.bind(cfg.listen)
                except OSError as exc:
                    raise ConfigError(f"cannot listen on udp {cfg.listen[0]}:{cfg.listen[1]}: {exc.strerror}") from None
                sock.setblocking(False)
                vehicle = SimVehicle(cfg, self.fleet, self._sender(sock))
                self.vehicles.append(vehicle)
                self.selector.register(sock, selectors.EVENT_READ, vehicle)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _sender(sock: socket.socket):
        def transmit(buf: bytes, address) -> None:
            try:
                sock.sendto(buf, address)
            except OSError:
                pass  # a peer that went away: the client table will expire it
        return transmit

    def endpoints(self) -> list[tuple[int, str, int]]:
        """(sysid, host, port) of every vehicle as bound (port 0 resolved)."""
        return [(v.sysid, *s.getsockname()[:2]) for v, s in zip(self.vehicles, self.sockets)]

    def ready_lines(self) -> list[str]:
        """One line per vehicle: what launchers wait for and parse."""
        return [f"simvehicle ready sysid={sysid} url=udpout://{host}:{port} "
                f"autopilot={v.flavour.name} instance={v.instance}"
                for (sysid, host, port), v in zip(self.endpoints(), self.vehicles)]

    # ------------------------------------------------------------------ loop
    def run(self, stopping: Callable[[], bool] = lambda: False) -> None:
        """Serve until :meth:`stop`, or until ``stopping()`` (checked every step) holds."""
        wall_start = time.monotonic()
        next_wall_tick = wall_start
        while not self._stop.is_set() and not stopping():
            due = wall_start + (self.time_s + STEP_S) / self.speedup
            timeout = max(0.0, due - time.monotonic())
            for key, _ in self.selector.select(min(timeout, 0.1)):
                self._drain(key.fileobj, key.data)
            now = time.monotonic()
            steps = int(((now - wall_start) * self.speedup - self.time_s) / STEP_S)
            if steps > MAX_CATCHUP_STEPS:
                # Behind by more than we will catch up: let simulated time slip.
                wall_start += (steps - MAX_CATCHUP_STEPS) * STEP_S / self.speedup
                steps = MAX_CATCHUP_STEPS
            for _ in range(steps):
                self._step()
            if now >= next_wall_tick:
                next_wall_tick = now + WALL_TICK_S
                for v in self.vehicles:
                    v.wall_tick(now)

    def _step(self) -> None:
        self.time_s += STEP_S
        t = self.time_s
        for v in self.vehicles:
            self._guarded(v, v.control, t)
        self.fleet.step(STEP_S)
        for v in self.vehicles:
            self._guarded(v, v.publish, t)

    @staticmethod
    def _guarded(vehicle: SimVehicle, work, time_s: float) -> None:
        # One vehicle's failure must not stop the others (or the process): count and log it.
        try:
            work(time_s)
        except Exception:
            vehicle.counters.step_errors += 1
            if vehicle.counters.step_errors <= 3:
                log.exception("vehicle %d: step failed", vehicle.sysid)

    @staticmethod
    def _drain(sock: socket.socket, vehicle: SimVehicle) -> None:
        for _ in range(MAX_DATAGRAMS_PER_WAKE):
            try:
                data, address = sock.recvfrom(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable reported on the socket
            vehicle.handle_datagram(data, address[:2])

    def start(self) -> "Server":
        """Run in a daemon thread (tests, embedding); :meth:`stop` ends it."""
        self._thread = threading.Thread(target=self._run_then_close, name="simvehicle", daemon=True)
        self._thread.start()
        return self

    def _run_then_close(self) -> None:
        try:
            self.run()
        finally:
            self.close()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def close(self) -> None:
        for sock in self.sockets:
            try:
                self.selector.unregister(sock)
            except (KeyError, ValueError):
                pass
            sock.close()
        self.selector.close()

    def __enter__(self) -> "Server":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
