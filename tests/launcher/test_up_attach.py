"""`groundstation up --attach --zenoh`: a scenario flown on a swarm something else started.

The swarm is built by hand (router, one simvehicle process with three vehicles, one
swarm-agent each; no `up`): the ground station finds its UAVs on the bus, their number from
their presence tokens.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from agent.maths.geodesy import ned_to_global
from tests.agent.swarm_harness import HOME, Swarm

pytestmark = pytest.mark.e2e

N = 3
SPEEDUP = 4.0
UP_TIMEOUT_S = 600
# simvehicle stands its vehicles 5 m east of each other from HOME; the slots are 10 m north
# of them, each straight ahead of its UAV, so no two paths to the shape cross
ORIGIN = tuple(float(v) for v in ned_to_global(np.array([10.0, 5.0, 0.0]), HOME))
OFFSETS = [[0.0, -5.0], [3.0, 0.0], [0.0, 5.0]]


def scenario(path) -> str:
    path.write_text(json.dumps({
        "name": "attached", "vehicles": N,
        "origin": {"lat_deg": ORIGIN[0], "lon_deg": ORIGIN[1], "alt_m": HOME[2]},
        "takeoff_alt_m": 6.0,
        "formation": {"offsets_ned_m": OFFSETS},
        "topology": {"name": "ring"},
        "gains": {"k1": 0.4, "k2": 0.39, "sigma_s": 0.5},
        "route": {"waypoints_ned_m": [[0.0, 0.0], [20.0, 0.0]], "speed_mps": 2.0},
        "durations": {"takeoff_s": 90.0, "form_s": 120.0, "hover_s": 2.0, "route_s": 60.0,
                      "reform_s": 90.0, "land_s": 90.0},
        "formed_error_m": 1.0, "collision_distance_m": 1.0,
    }))
    return str(path)


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    s = Swarm(N, tmp_path_factory.mktemp("attach"), speedup=SPEEDUP, name="attached")
    try:
        yield s.start()
    finally:
        s.stop()


def up(*args: str, timeout_s: float = UP_TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "groundstation.cli", "up", "--attach", *args],
                          capture_output=True, text=True, timeout=timeout_s)


def test_a_scenario_flies_on_a_hand_built_swarm_found_on_the_bus(swarm, tmp_path):
    # no --speedup: the ground station takes the agents' from their control period
    done = up("--zenoh", swarm.endpoint, "--swarm", swarm.name, "--scenario", scenario(tmp_path / "s.json"),
              "--runs-dir", str(tmp_path / "runs"), "--json",
              "--record-vehicles", ",".join(swarm.urls[i] for i in range(1, N + 1)))
    assert done.returncode == 0, done.stderr[-5000:]
    assert f"attached to swarm 'attached' on {swarm.endpoint}: UAVs 1..3 present, speedup 4" in done.stderr
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["speedup"] == SPEEDUP
    print({k: summary[k] for k in ("formation_time_s", "reform_time_s", "min_separation_m",
                                   "bus_min_separation_m", "flight_wall_time_s")})
    assert summary["vehicles"] == N and summary["scenario"] == "attached"
    assert summary["formed"] and summary["reformed"] and summary["landed"] and summary["ok"]
    assert summary["collisions"] == 0 and summary["min_separation_m"] >= 1.0
    # the vehicles were recorded (the compose ground station's path): figures from their telemetry
    assert summary["recording"] and summary["figures"]
    # nothing of the swarm was started or stopped by the ground station
    assert all(p.poll() is None for p in swarm.agents.values()) and swarm.vehicles.poll() is None


def test_without_the_vehicles_links_the_summary_is_the_buss(swarm, tmp_path):
    # flown again from where the first flight landed; --vehicles 3: wait for UAVs 1..3
    done = up("--zenoh", swarm.endpoint, "--swarm", swarm.name, "--scenario", scenario(tmp_path / "s.json"),
              "--vehicles", str(N), "--runs-dir", str(tmp_path / "runs"), "--json")
    assert done.returncode == 0, done.stderr[-5000:]
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["ok"] and summary["landed"] and summary["collisions"] == 0
    assert summary["recording"] is None and summary["figures"] == []
    assert "bus_min_separation_m" not in summary  # the separations are the bus's own


def test_attach_refuses_a_speedup_other_than_the_swarms(swarm, tmp_path):
    done = up("--zenoh", swarm.endpoint, "--swarm", swarm.name, "--speedup", "2",
              "--runs-dir", str(tmp_path / "runs"), timeout_s=120)
    assert done.returncode == 2
    assert "--speedup 2: the agents run at speedup 4" in done.stderr, done.stderr
    assert not (tmp_path / "runs").exists()


def test_attach_to_a_swarm_with_nobody_on_it_says_so(swarm, tmp_path):
    done = up("--zenoh", swarm.endpoint, "--swarm", "nobody-here", "--ready-timeout", "3",
              "--runs-dir", str(tmp_path / "runs"), timeout_s=120)
    assert done.returncode == 2
    assert "no UAV on swarm 'nobody-here' after 3 s" in done.stderr, done.stderr
    assert not (tmp_path / "runs").exists()  # refused before a run folder was made


def test_attach_needs_the_bus_it_attaches_to(tmp_path):
    done = up("--scenario", "demo", "--runs-dir", str(tmp_path / "runs"), timeout_s=120)
    assert done.returncode == 2 and "--attach: give --zenoh ENDPOINT|FILE" in done.stderr, done.stderr
