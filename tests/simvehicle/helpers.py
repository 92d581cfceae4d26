"""Real clients and real vehicles for the simvehicle tests.

``MavClient``: a pymavlink MAVLink 2 endpoint on its own loopback socket, sending to one
vehicle and waiting on messages with generous timeouts. ``running_server``: vehicles
in-process on a thread (for units of logic). ``SimProcess``: ``simvehicle`` as a real process
on free ports, stopped by its own handle.
"""

from __future__ import annotations

import collections
import contextlib
import queue
import re
import socket
import subprocess
import sys
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from simvehicle.cli import build_parser, configs_from_args
from simvehicle.server import Server
from tests import processes

READY_RE = re.compile(r"simvehicle ready sysid=(\d+) url=udpout://([\d.]+):(\d+) autopilot=(\w+)")
WAIT_S = 20.0


class MavClient:
    """A GCS-like pymavlink client talking to one vehicle at ``port``."""

    def __init__(self, port: int, src_system: int = 255, src_component: int = 190,
                 signing_key: bytes | None = None, host: str = "127.0.0.1",
                 heartbeat_s: float | None = 1.0) -> None:
        # Like a GCS, send a heartbeat every ``heartbeat_s`` while waiting, so that the
        # vehicle does not forget us (None: stay silent unless told, for failsafe tests).
        self.heartbeat_s = heartbeat_s
        self._last_heartbeat = 0.0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.address = (host, port)
        client = self

        class _Out:
            def write(self, buf: bytes) -> None:
                client.sock.sendto(bytes(buf), client.address)

        self.mav = mavlink2.MAVLink(_Out(), srcSystem=src_system, srcComponent=src_component)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self._pending: collections.deque = collections.deque()

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "MavClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _read(self) -> None:
        """Move whatever has arrived into the pending queue (one short wait at most)."""
        if self.heartbeat_s is not None and time.monotonic() - self._last_heartbeat >= self.heartbeat_s:
            self._last_heartbeat = time.monotonic()
            self.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        try:
            while True:
                data = self.sock.recv(65535)
                self._pending.extend(self.mav.parse_buffer(data) or [])
                self.sock.settimeout(0.0)
        except (socket.timeout, BlockingIOError):
            pass
        finally:
            self.sock.settimeout(0.1)

    def poll(self) -> list:
        """Every message not consumed yet, in arrival order (consumes them)."""
        self._read()
        out = list(self._pending)
        self._pending.clear()
        return out

    def wait(self, mtype: str | set[str], cond=lambda m: True, timeout_s: float = WAIT_S):
        """The next message of ``mtype`` satisfying ``cond``, consuming the messages before
        it; AssertionError after the timeout."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        deadline = time.monotonic() + timeout_s
        while True:
            while self._pending:
                m = self._pending.popleft()
                if m.get_type() in types and cond(m):
                    return m
            if time.monotonic() >= deadline:
                raise AssertionError(f"no {sorted(types)} matching within {timeout_s} s")
            self._read()

    def absent(self, mtype: str, during_s: float) -> bool:
        """True if no ``mtype`` arrives during ``during_s`` (for 'not streamed' checks)."""
        deadline = time.monotonic() + during_s
        while time.monotonic() < deadline:
            if any(m.get_type() == mtype for m in self.poll()):
                return False
        return True

    def hello(self, timeout_s: float = WAIT_S):
        """Send GCS heartbeats at 1 Hz, as a GCS does, until the vehicle's heartbeat comes
        (a single datagram can be lost when the vehicle's socket is flooded)."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            try:
                return self.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout_s=1.0)
            except AssertionError:
                if time.monotonic() >= deadline:
                    raise

    def command(self, command: int, *params: float, target: int = 1, timeout_s: float = WAIT_S):
        """COMMAND_LONG and its COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(target, 1, command, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout_s)

    def set_mode(self, custom_mode: int, target: int = 1):
        self.mav.set_mode_send(target, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
        return self.wait("COMMAND_ACK", lambda m: m.command == mavlink2.MAVLINK_MSG_ID_SET_MODE)

    def stream_all(self, hz: int = 10, target: int = 1) -> None:
        self.mav.request_data_stream_send(target, 1, mavlink2.MAV_DATA_STREAM_ALL, hz, 1)


@contextlib.contextmanager
def running_server(*args: str, speedup: float = 1.0, seed: int = 0):
    """Vehicles of ``simvehicle ARGS`` in this process on a thread, on free ports."""
    cfgs = configs_from_args(build_parser().parse_args(["--listen", "udp://127.0.0.1:0", *args]))
    server = Server(cfgs, speedup=speedup, seed=seed).start()
    try:
        yield server
    finally:
        server.stop()


def port_of(server: Server, index: int = 0) -> int:
    return server.endpoints()[index][2]


class SimProcess:
    """``simvehicle ARGS --listen udp://127.0.0.1:0`` as a real process."""

    def __init__(self, *args: str, count: int = 1, ready_timeout_s: float = 30.0,
                 console_script: bool = False, env: dict[str, str] | None = None) -> None:
        # console_script: the installed `simvehicle` entry point rather than the module
        program = [processes.console_script("simvehicle")] if console_script else [sys.executable, "-m", "simvehicle.cli"]
        argv = [*program, "--listen", "udp://127.0.0.1:0", *args]
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.ports: list[int] = []
        self.sysids: list[int] = []
        self.stderr_lines: list[str] = []
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._pump, args=(self.proc.stdout, lines), daemon=True).start()
        threading.Thread(target=self._collect, args=(self.proc.stderr,), daemon=True).start()
        deadline = time.monotonic() + ready_timeout_s
        try:
            while len(self.ports) < count:
                line = lines.get(timeout=max(0.01, deadline - time.monotonic()))
                if line is None:
                    raise RuntimeError(f"simvehicle exited: {''.join(self.stderr_lines)[-2000:]}")
                m = READY_RE.search(line)
                if m:
                    self.sysids.append(int(m.group(1)))
                    self.ports.append(int(m.group(3)))
        except BaseException:
            self.stop()
            raise

    @staticmethod
    def _pump(stream, lines: queue.Queue) -> None:
        with contextlib.suppress(ValueError, OSError):
            for line in stream:
                lines.put(line)
        lines.put(None)

    def _collect(self, stream) -> None:
        with contextlib.suppress(ValueError, OSError):
            for line in stream:
                self.stderr_lines.append(line)

    @property
    def port(self) -> int:
        return self.ports[0]

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int:
        return processes.stop(self.proc, timeout_s=10)

    def __enter__(self) -> "SimProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
