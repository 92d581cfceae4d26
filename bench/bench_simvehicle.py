"""CPU (% of one core) and memory per simulated vehicle at real time.

For 1, 11 and 100 vehicles: one ``simvehicle --count N`` process, and one client (this
process) that, like an agent per vehicle, asks for position at 10 Hz and status at 2 Hz,
puts each vehicle in GUIDED, arms it, takes off, and streams velocity setpoints at 10 Hz to
every vehicle. The simvehicle process's CPU time is read from /proc over a measuring window.

    python bench/bench_simvehicle.py [--window 20] [--counts 1,11,100]
"""

from __future__ import annotations

import argparse
import math
import os
import re
import selectors
import socket
import subprocess
import sys
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

M = mavlink2
READY = re.compile(r"sysid=(\d+) url=udpout://([\d.]+):(\d+)")
CLK_TCK = os.sysconf("SC_CLK_TCK")
SETPOINT_HZ = 10.0


class _Frames:
    """Collects what a pymavlink encoder packs, so frames can be sent from any socket."""

    def __init__(self) -> None:
        self.last = b""

    def write(self, buf: bytes) -> None:
        self.last = bytes(buf)


def _cpu_s(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


def _rss_kib(pid: int) -> int:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def _start(count: int) -> tuple[subprocess.Popen, list[tuple[int, int]]]:
    proc = subprocess.Popen([sys.executable, "-m", "simvehicle.cli", "--count", str(count),
                             "--listen", "udp://127.0.0.1:0"], stdout=subprocess.PIPE, text=True)
    vehicles = []
    while len(vehicles) < count:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError("simvehicle exited before it was ready")
        m = READY.search(line)
        if m:
            vehicles.append((int(m.group(1)), int(m.group(3))))
    return proc, vehicles


class Client:
    """One GCS-like client for all vehicles: a socket per vehicle, setpoints at 10 Hz."""

    def __init__(self, vehicles: list[tuple[int, int]]) -> None:
        self.vehicles = vehicles
        self.frames = _Frames()
        self.mav = M.MAVLink(self.frames, srcSystem=255, srcComponent=190)
        self.selector = selectors.DefaultSelector()
        self.socks = []
        for _ in vehicles:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            self.selector.register(s, selectors.EVENT_READ)
            self.socks.append(s)
        self.received = 0

    def _send_all(self, build) -> None:
        for (sysid, port), sock in zip(self.vehicles, self.socks):
            build(sysid)
            sock.sendto(self.frames.last, ("127.0.0.1", port))

    def _drain(self, timeout_s: float) -> None:
        for key, _ in self.selector.select(timeout_s):
            while True:
                try:
                    key.fileobj.recv(65535)
                    self.received += 1
                except BlockingIOError:
                    break

    def run(self, duration_s: float, t0: float) -> None:
        """Stream for ``duration_s``; the takeoff script runs in the first seconds after t0."""
        script = {
            0: lambda s: self.mav.heartbeat_send(6, 8, 0, 0, 0),
            1: lambda s: self.mav.command_long_send(s, 1, 511, 0, 33, 100_000, 0, 0, 0, 0, 0),
            2: lambda s: self.mav.request_data_stream_send(s, 1, M.MAV_DATA_STREAM_EXTENDED_STATUS, 2, 1),
            30: lambda s: self.mav.set_mode_send(s, 1, 4),
            31: lambda s: self.mav.command_long_send(s, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            32: lambda s: self.mav.command_long_send(s, 1, 22, 0, 0, 0, 0, 0, 0, 0, 10),
        }
        period = 1.0 / SETPOINT_HZ
        tick = 0
        next_send = time.monotonic()
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self._drain(max(0.0, next_send - time.monotonic()))
            if time.monotonic() < next_send:
                continue
            step = int((time.monotonic() - t0) / period)
            for due in sorted(k for k in script if k <= step):
                self._send_all(script.pop(due))
            if tick % 10 == 0:
                self._send_all(lambda s: self.mav.heartbeat_send(6, 8, 0, 0, 0))
            phase = 2 * math.pi * tick / 200.0
            vn, ve = 2.0 * math.cos(phase), 2.0 * math.sin(phase)
            self._send_all(lambda s: self.mav.set_position_target_local_ned_send(
                0, s, 1, M.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, vn, ve, 0, 0, 0, 0, 0, 0))
            tick += 1
            next_send += period

    def close(self) -> None:
        for s in self.socks:
            s.close()
        self.selector.close()


def measure(count: int, warmup_s: float, window_s: float) -> dict[str, float]:
    proc, vehicles = _start(count)
    client = Client(vehicles)
    try:
        t0 = time.monotonic()
        client.run(warmup_s, t0)
        cpu0, wall0 = _cpu_s(proc.pid), time.monotonic()
        received0 = client.received
        client.run(window_s, t0)
        cpu1, wall1 = _cpu_s(proc.pid), time.monotonic()
        rss = _rss_kib(proc.pid)
        return {"count": count, "cpu_pct": 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
                "rss_mib": rss / 1024.0,
                "msgs_per_vehicle_s": (client.received - received0) / (wall1 - wall0) / count}
    finally:
        client.close()
        proc.terminate()
        proc.wait(timeout=10)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--window", type=float, default=20.0, help="measuring window, wall seconds")
    p.add_argument("--warmup", type=float, default=6.0, help="seconds before measuring (takeoff)")
    p.add_argument("--counts", default="1,11,100")
    args = p.parse_args()
    rows = [measure(int(n), args.warmup, args.window) for n in args.counts.split(",")]
    base = rows[0]
    print(f"{'vehicles':>8} {'CPU % of a core':>16} {'CPU %/vehicle':>14} {'RSS MiB':>8} "
          f"{'RSS MiB/vehicle':>16} {'marginal MiB/vehicle':>21} {'msgs/s/vehicle out':>19}")
    for r in rows:
        marginal = (r["rss_mib"] - base["rss_mib"]) / (r["count"] - base["count"]) if r["count"] > base["count"] else float("nan")
        print(f"{r['count']:>8} {r['cpu_pct']:>16.2f} {r['cpu_pct'] / r['count']:>14.3f} {r['rss_mib']:>8.1f} "
              f"{r['rss_mib'] / r['count']:>16.2f} {marginal:>21.3f} {r['msgs_per_vehicle_s']:>19.1f}")
    print(f"(load average while measuring: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
          "a loaded machine inflates the CPU figures)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
