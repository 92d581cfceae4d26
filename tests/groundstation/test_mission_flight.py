"""A mission flown by the real swarm: `groundstation up` (simvehicles, agents, router), then
`takeoff`, `mission upload --zenoh` and `start`; the formation centre follows the mission's
route and the UAVs end at its last waypoint, in formation, as the agents report on the bus."""

from __future__ import annotations

import json
import subprocess
import sys
import threading

import numpy as np
import pytest

from agent.bus.session import SwarmBus
from agent.maths.metrics import formation_error
from groundstation.missions import parse_mission, route_ned
from tests import processes

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(400)]

SPEEDUP = "4"
GS = (sys.executable, "-m", "groundstation.cli")


def gs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*GS, *args], capture_output=True, text=True, timeout=180)


class LiveSwarm:
    """`groundstation up --vehicles 3` on free ports, until closed (SIGTERM: it stops its children)."""

    def __init__(self, tmp_path, speedup: str = SPEEDUP) -> None:
        self.runs = tmp_path / "runs"
        self.proc = subprocess.Popen([*GS, "up", "--vehicles", "3", "--free-ports", "--speedup", speedup,
                                      "--runs-dir", str(self.runs)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self._ready = threading.Event()
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)
            if line.startswith("swarm up:"):
                self._ready.set()
        self._ready.set()

    def wait_ready(self, timeout_s: float) -> None:
        assert self._ready.wait(timeout_s) and self.proc.poll() is None, "".join(self.lines[-30:])
        (run_dir,) = self.runs.iterdir()
        procs = json.loads((run_dir / "processes.json").read_text())
        argv = {p["name"]: p["argv"] for p in procs}
        agents = sorted(n for n in argv if n.startswith("agent-"))
        self.vehicle_urls = [argv[a][argv[a].index("--vehicle") + 1] for a in agents]
        self.zenoh = argv[agents[0]][argv[agents[0]].index("--zenoh") + 1]

    def close(self) -> None:
        processes.stop(self.proc, timeout_s=60)
        self.proc.stderr.close()


def test_the_swarm_flies_an_uploaded_mission_to_its_last_waypoint_in_formation(tmp_path):
    swarm = LiveSwarm(tmp_path)
    bus = None
    try:
        swarm.wait_ready(120)
        bus = SwarmBus(swarm.zenoh, "default").open()
        latest: dict = {}
        changed = threading.Condition()

        def on_state(state, _recv_s) -> None:
            with changed:
                latest[state.id] = state
                changed.notify_all()

        bus.on_states(on_state)
        settings = bus.fetch_settings()
        origin = settings["origin"]
        offsets = np.array(settings["formation"].offsets_ned_m)
        lat0, lon0 = origin.lat_deg, origin.lon_deg
        path = tmp_path / "route.waypoints"
        path.write_text("QGC WPL 110\n"
                        f"0\t1\t0\t16\t0\t0\t0\t0\t{lat0}\t{lon0}\t{origin.alt_m}\t1\n"
                        f"1\t0\t3\t16\t0\t0\t0\t0\t{lat0 + 0.00018:.7f}\t{lon0:.7f}\t10\t1\n"
                        f"2\t0\t3\t16\t0\t0\t0\t0\t{lat0 + 0.00018:.7f}\t{lon0 + 0.00027:.7f}\t10\t1\n")

        took_off = gs("takeoff", "--alt", "10", "--zenoh", swarm.zenoh)
        assert took_off.returncode == 0, took_off.stdout + took_off.stderr
        up = gs("mission", "upload", str(path), "--vehicles", ",".join(swarm.vehicle_urls), "--zenoh", swarm.zenoh,
                "--speed", "4")
        assert up.returncode == 0, up.stdout + up.stderr
        assert "route: 2 waypoints at 4 m/s; running on 3/3 UAVs" in up.stdout
        started = gs("start", "--zenoh", swarm.zenoh)
        assert started.returncode == 0, started.stdout + started.stderr

        end = route_ned(parse_mission(path.read_text()), (lat0, lon0, origin.alt_m))[-1]
        target = end[:2] + offsets  # every UAV at its offset from the route's end

        def arrived() -> bool:
            if set(latest) != {1, 2, 3}:
                return False
            x = np.array([latest[i].pos_ned_m[:2] for i in (1, 2, 3)])
            return bool(np.all(np.linalg.norm(x - target, axis=1) < 1.5)
                        and formation_error(x, offsets) < 0.5)

        with changed:
            assert changed.wait_for(arrived, timeout=150), {i: s.pos_ned_m for i, s in latest.items()}
        assert all(abs(latest[i].pos_ned_m[2] + 10.0) < 1.5 for i in (1, 2, 3))
    finally:
        if bus is not None:
            bus.close()
        swarm.close()
