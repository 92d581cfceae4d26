"""MAVLink 2 clients over their own UDP sockets, signed or not, and a simvehicle process."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import threading
import time
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from tests import processes

SIGNING_EPOCH_S = 1420070400  # MAVLink signing timestamps count 10 us units since 2015-01-01
FORCE_ARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that skips the pre-arm checks


def signing_now() -> int:
    return int((time.time() - SIGNING_EPOCH_S) * 100_000)


class _Socket:
    def __init__(self, sock: socket.socket, peer: tuple[str, int]) -> None:
        self._sock, self._peer = sock, peer

    def write(self, data: bytes) -> None:
        self._sock.sendto(data, self._peer)


class MavClient:
    """A ground-station-like MAVLink 2 endpoint: sends to a vehicle's port, parses replies."""

    def __init__(self, port: int, key: bytes | None, sysid: int = 255, compid: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.mav = mavlink2.MAVLink(_Socket(self.sock, ("127.0.0.1", port)), srcSystem=sysid,
                                    srcComponent=compid)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_now()
        self.received: list = []

    def close(self) -> None:
        self.sock.close()

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def arm(self, target: int) -> None:
        self.mav.command_long_send(target, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                   1, FORCE_ARM, 0, 0, 0, 0, 0)

    def drain(self) -> list:
        """Everything that has arrived so far, parsed (BAD_DATA included)."""
        got = []
        while True:
            try:
                data = self.sock.recv(65536)
            except (socket.timeout, BlockingIOError):
                break
            got += self.mav.parse_buffer(data) or []
        self.received += got
        return got

    def wait_for(self, predicate: Callable[[object], bool], timeout_s: float = 10.0):
        """The first message matching `predicate`, sending a heartbeat every half second so
        the vehicle keeps this client in its table; None at the timeout."""
        deadline = time.monotonic() + timeout_s
        next_beat = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_beat:
                self.heartbeat()
                next_beat = time.monotonic() + 0.5
            for msg in self.drain():
                if predicate(msg):
                    return msg
        return None


def is_ack(command: int, result: int | None = None) -> Callable[[object], bool]:
    return lambda m: (m.get_type() == "COMMAND_ACK" and m.command == command
                      and (result is None or m.result == result))


def vehicle_heartbeat(m) -> bool:
    return m.get_type() == "HEARTBEAT" and m.type != mavlink2.MAV_TYPE_GCS


def is_armed(heartbeat) -> bool:
    return bool(heartbeat.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)


class SimVehicleProcess:
    """`simvehicle --listen udp://127.0.0.1:0 ...` in its own process; `port` from its ready line."""

    def __init__(self, *args: str, stderr=subprocess.DEVNULL) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "simvehicle.cli", "--listen", "udp://127.0.0.1:0", *args],
            stdout=subprocess.PIPE, stderr=stderr, text=True)
        self.port, self.url = 0, ""
        ready = threading.Event()

        def read_ready() -> None:
            match = re.search(r"url=(udpout://127\.0\.0\.1:(\d+))", self.proc.stdout.readline())
            if match:
                self.url, self.port = match.group(1), int(match.group(2))
                ready.set()

        threading.Thread(target=read_ready, daemon=True).start()
        if not ready.wait(60):
            self.stop()
            raise RuntimeError(f"simvehicle did not start (rc={self.proc.poll()})")

    def stop(self) -> None:
        processes.stop(self.proc, timeout_s=15)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()
