"""CPU of `groundstation record` (the recorder `groundstation up` runs) per UAV.

Starts a Zenoh router (`groundstation router`), N vehicles in one ``simvehicle --count N``
process, and the recorder as a real process (``groundstation record --vehicles ... --zenoh
...``), the way `up` runs it. This process then plays the rest of the swarm:

- per vehicle, what an agent asks of it: a HEARTBEAT at 1 Hz and SET_MESSAGE_INTERVAL for the
  agent's streams (agent.vehicle.autopilots.STREAMS); simvehicle sends every frame to every
  client, so the recorder gets the agent's streams, as in `up`;
- on the bus, K UavStates at 10 Hz and K UavStats at 1 Hz (K = N unless ``--states K``) (agent-sized, with neighbours and
  links), and the swarm's settings (origin, formation) for the recorder's first fetch.

Over a window it reads the recorder's CPU time (/proc/PID/stat, user + system) and what it
wrote: tlog frames (from the files' sizes, whole records only) and swarm-log lines, against
the states published. ``--trees A,B`` runs the recorder from other source trees (say a git
worktree of the commit before), alternating ``--rounds`` times, so that before and after are
measured under the same load; every figure has the load average next to it.

    python bench/bench_record.py [--uavs 50] [--states K] [--window 20] [--trees .,/tmp/before] [--rounds 2]

Prints a table and one JSON line; asserts nothing. Loopback only; every process it starts is
stopped by its own handle.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from agent.bus.payloads import (  # noqa: E402
    FormationSetting, GeoPoint, LinkStat, OriginSetting, UavState, UavStats,
)
from agent.bus.session import SwarmBus  # noqa: E402
from agent.bus.settings import SettingsStore  # noqa: E402
from agent.vehicle.autopilots import autopilot_for  # noqa: E402

SWARM = "benchrec"
HOME = (47.3977, 8.5456, 488.0)
STATE_HZ = 10.0
READY = re.compile(r"simvehicle ready sysid=(\d+) url=(udpout://([\d.]+):(\d+))")
CLK_TCK = os.sysconf("SC_CLK_TCK")
STARTUP_TIMEOUT_S = 60.0


def _cpu_s(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_line(proc: subprocess.Popen, stream, pattern: str, what: str) -> str:
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    for line in stream:
        if re.search(pattern, line):
            return line
        if time.monotonic() > deadline:
            break
    raise RuntimeError(f"{what} not ready (exit code {proc.poll()})")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _drain(stream) -> None:
    """Keep a child's pipe read so that it never blocks on it."""
    threading.Thread(target=lambda: [None for _ in stream], daemon=True).start()


class AgentLinks:
    """What the agents ask of their vehicles: heartbeats and their message intervals."""

    def __init__(self, vehicles: list[tuple[int, int]]) -> None:
        self.vehicles = vehicles
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self._frame = b""
        self.mav = mavlink2.MAVLink(self, srcSystem=245, srcComponent=191)
        self.streams = autopilot_for(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA).streams()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def write(self, buf: bytes) -> None:  # pymavlink's file: the frame it just packed
        self._frame = bytes(buf)

    def _send_all(self, build) -> None:
        for sysid, port in self.vehicles:
            build(sysid)
            try:
                self.sock.sendto(self._frame, ("127.0.0.1", port))
            except OSError:
                pass

    def _run(self) -> None:
        beats = 0
        while not self._stop.is_set():
            self._send_all(lambda s: self.mav.heartbeat_send(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                                                             mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            if beats in (1, 4):  # asked twice: a datagram may be lost under load
                for request in self.streams:
                    self._send_all(lambda s: self.mav.command_long_send(
                        s, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, request.msg_id,
                        1e6 / request.rate_hz, 0, 0, 0, 0, 0))
            while True:  # the vehicles answer and stream to us too: drop it
                try:
                    self.sock.recv(65535)
                except BlockingIOError:
                    break
            beats += 1
            self._stop.wait(1.0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.sock.close()


class StateFeed:
    """N agents' bus traffic: states at 10 Hz, stats at 1 Hz, settings served."""

    def __init__(self, endpoint: str, n: int) -> None:
        self.n = n
        offsets = tuple((-4.0 * (i // 10), 4.0 * (i % 10)) for i in range(max(n, 1)))
        self.store = SettingsStore([OriginSetting(lat_deg=HOME[0], lon_deg=HOME[1], alt_m=HOME[2]),
                                    FormationSetting(offsets_ned_m=offsets, shape="grid", spacing_m=4.0)])
        self.offsets = offsets
        self.bus = SwarmBus(endpoint, SWARM).open()
        self.bus.serve_settings(self.store)
        self.published = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _state(self, uav_id: int, seq: int, now: float) -> UavState:
        north, east = self.offsets[uav_id - 1]
        others = [j for j in range(1, self.n + 1) if j != uav_id]
        return UavState(
            id=uav_id, seq=seq, stamp_s=now, pos_ned_m=(north + 0.001 * seq, east - 0.0007 * seq, -10.0),
            vel_ned_mps=(0.1234, -0.0567, 0.0012),
            global_position=GeoPoint(lat_deg=HOME[0] + north * 9e-6, lon_deg=HOME[1] + east * 1.3e-5,
                                     alt_amsl_m=HOME[2] + 10.0),
            home=GeoPoint(lat_deg=HOME[0], lon_deg=HOME[1], alt_amsl_m=HOME[2]), relative_alt_m=10.02,
            gps_fix_type=3, ekf_ready=True, mode="formation", armed=True, flight_mode="GUIDED",
            autopilot="ardupilot", neighbours=tuple(others[:4]), revisions=self.store.revisions(),
            cmd_vel_ned_mps=(0.1301, -0.0601, 0.0), slot=seq)

    def _stats(self, uav_id: int, seq: int, now: float) -> UavStats:
        others = [j for j in range(1, self.n + 1) if j != uav_id]
        return UavStats(
            id=uav_id, stamp_s=now, period_s=0.1, steps=seq, loop_latency_p50_ms=1.23, loop_latency_p99_ms=4.56,
            neighbour_age_p50_s=0.031, neighbour_age_p99_s=0.052, setpoints_sent=seq,
            links=tuple(LinkStat(peer_id=j, used=seq, late=1) for j in others[:4]), step_delay_s=0.04,
            arrival_p50_ms=3.1, arrival_p99_ms=9.8, arrival_min_ms=0.4, compute_lateness_p99_ms=2.2)

    def _run(self) -> None:
        period = 1.0 / STATE_HZ
        seq = 0
        next_s = time.monotonic()
        while not self._stop.is_set():
            now = time.time()
            for uav_id in range(1, self.n + 1):
                self.bus.publish(self._state(uav_id, seq, now))
                if seq % int(STATE_HZ) == uav_id % int(STATE_HZ):  # stats spread over the second
                    self.bus.publish(self._stats(uav_id, seq, now))
            self.published += self.n
            seq += 1
            next_s += period
            self._stop.wait(max(0.0, next_s - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.bus.close()


def _tlog_frames(out: Path) -> int:
    """Whole tlog records written so far (each is an 8-byte stamp and one MAVLink frame)."""
    count = 0
    for path in out.glob("*.tlog"):
        data = path.read_bytes()
        i = 0
        while i + 8 + 3 <= len(data):
            magic = data[i + 8]
            if magic == 0xFD:
                n = 8 + 12 + data[i + 9] + (13 if data[i + 10] & 1 else 0)
            elif magic == 0xFE:
                n = 8 + 8 + data[i + 9]
            else:
                break  # not a record boundary: stop counting rather than guess
            if i + n > len(data):
                break
            i += n
            count += 1
    return count


def _lines(out: Path) -> tuple[int, int]:
    """(state lines, all lines) of the swarm log so far."""
    path = out / "swarm.jsonl"
    if not path.exists():
        return 0, 0
    text = path.read_bytes()
    return text.count(b'"type":"state"'), text.count(b"\n")


def measure(tree: Path, vehicles: list[str], feed: StateFeed, endpoint: str, warmup_s: float,
            window_s: float) -> dict:
    out = Path(tempfile.mkdtemp(prefix="bench-record-"))
    env = dict(os.environ, PYTHONPATH=str(tree))
    argv = [sys.executable, "-m", "groundstation.cli", "record", "--out", str(out / "rec"),
            "--vehicles", ",".join(vehicles), "--zenoh", endpoint, "--swarm", SWARM,
            "--origin=" + ",".join(map(repr, HOME)),
            # never ask for streams: a vehicle the recorder asked would stream every group to
            # every client from then on, the later rounds' recorders included
            "--stream-rate", "0"]
    proc = subprocess.Popen(argv, cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_line(proc, proc.stderr, r"^recording \d+ vehicle", "recorder")
        _drain(proc.stderr)
        time.sleep(warmup_s)  # every vehicle found, streams running
        rec = out / "rec"
        cpu0, wall0, published0 = _cpu_s(proc.pid), time.monotonic(), feed.published
        frames0, (states0, lines0) = _tlog_frames(rec), _lines(rec)
        load0 = os.getloadavg()[0]
        time.sleep(window_s)
        cpu1, wall1, published1 = _cpu_s(proc.pid), time.monotonic(), feed.published
        frames1, (states1, lines1) = _tlog_frames(rec), _lines(rec)
        load1 = os.getloadavg()[0]
        manifest = json.loads((rec / "manifest.json").read_text())
    finally:
        _stop(proc)
        shutil.rmtree(out, ignore_errors=True)
    span = wall1 - wall0
    n = len(vehicles)
    cpu_pct = 100.0 * (cpu1 - cpu0) / span
    return {"tree": str(tree), "uavs": n, "state_uavs": feed.n, "vehicles_recorded": len(manifest["vehicles"]),
            "cpu_pct": round(cpu_pct, 2), "cpu_pct_per_uav": round(cpu_pct / n, 3),
            "tlog_frames_per_uav_s": round((frames1 - frames0) / span / n, 1),
            "states_logged_of_published": round((states1 - states0) / max(1, published1 - published0), 3),
            "swarm_lines_per_s": round((lines1 - lines0) / span, 1),
            "load_start": round(load0, 2), "load_end": round(load1, 2)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--uavs", type=int, default=50, help="vehicles (default 50)")
    p.add_argument("--states", type=int, help="UAVs whose states and stats go on the bus (default: --uavs)")
    p.add_argument("--window", type=float, default=20.0, help="measuring window, wall seconds")
    p.add_argument("--warmup", type=float, default=8.0, help="seconds after the recorder is ready")
    p.add_argument("--trees", default=".", help="source trees to run the recorder from, comma-separated")
    p.add_argument("--rounds", type=int, default=1, help="times to measure each tree, alternating")
    args = p.parse_args()
    trees = [Path(t).resolve() for t in args.trees.split(",")]
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "groundstation.commands.router", "--listen", endpoint],
                              cwd=REPO, stdout=subprocess.PIPE, text=True)
    sim = feed = links = None
    try:
        _wait_line(router, router.stdout, r"^router ready", "router")
        _drain(router.stdout)
        sim = subprocess.Popen([sys.executable, "-m", "simvehicle.cli", "--count", str(args.uavs),
                                "--listen", "udp://127.0.0.1:0", "--home", ",".join(map(str, HOME))],
                               cwd=REPO, stdout=subprocess.PIPE, text=True)
        vehicles: list[tuple[int, int]] = []
        urls: list[str] = []
        while len(urls) < args.uavs:
            line = sim.stdout.readline()
            if not line:
                raise RuntimeError(f"simvehicle exited before it was ready ({sim.poll()})")
            if m := READY.search(line):
                vehicles.append((int(m.group(1)), int(m.group(4))))
                urls.append(m.group(2))
        _drain(sim.stdout)
        links = AgentLinks(vehicles)
        feed = StateFeed(endpoint, args.uavs if args.states is None else args.states)
        rows = [measure(tree, urls, feed, endpoint, args.warmup, args.window)
                for _ in range(args.rounds) for tree in trees]
    finally:
        for closer in (feed, links):
            if closer is not None:
                closer.close()
        for proc in (sim, router):
            if proc is not None:
                _stop(proc)
    print(f"{'tree':<28} {'UAVs':>4} {'states':>6} {'recorded':>8} {'CPU %':>6} {'%/UAV':>6} {'frames/s/UAV':>12} "
          f"{'states logged':>13} {'lines/s':>8} {'load':>11}")
    for r in rows:
        print(f"{r['tree'][-28:]:<28} {r['uavs']:>4} {r['state_uavs']:>6} {r['vehicles_recorded']:>8} {r['cpu_pct']:>6.1f} "
              f"{r['cpu_pct_per_uav']:>6.3f} {r['tlog_frames_per_uav_s']:>12.1f} "
              f"{r['states_logged_of_published']:>13.3f} {r['swarm_lines_per_s']:>8.1f} "
              f"{r['load_start']:>5.2f}-{r['load_end']:<5.2f}")
    print(f"(CPU % of one core; load average at the window's start and end, on {os.cpu_count()} cores "
          "shared with others: a loaded machine inflates the CPU figures)")
    print(json.dumps({"bench": "record", "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
