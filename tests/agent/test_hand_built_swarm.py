"""A swarm assembled by hand, as around real autopilots: a router, one `simvehicle --count 3`,
three `swarm-agent` processes, no `groundstation up` and no origin set by anyone.

The agents report from their vehicles' first HEARTBEAT on, so `status` shows every UAV
before there is an origin, and every flight and setting command is acknowledged by every
agent (exit 0). The origin comes from the ground station: by hand (`origin set`) or taken
from the lowest-id UAV's home by the first command that needs it (`start` on the
ArduPilot-flavoured swarm, `formation set` on the PX4-flavoured one); changing it under a
flying swarm is refused without --force.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from agent.maths import metrics
from agent.maths.shapes import resolve_shape
from groundstation.status_table import NO_ORIGIN
from tests.agent.swarm_harness import HOME, Swarm
from tests.agent.test_e2e_mission_bus import ROUTE
from tests.groundstation.test_mission_files import plan

pytestmark = pytest.mark.e2e

N = 3
IDS = [1, 2, 3]
SPEEDUP = 4.0
ALT_M = 10.0
SPACING_M = 5.0
FLY_TIMEOUT_S = 240.0 / SPEEDUP


@pytest.fixture(scope="module", params=["ardupilot", "px4"])
def swarm(request):
    s = Swarm(N, Path(tempfile.mkdtemp(prefix=f"agent-hand-{request.param}-")), speedup=SPEEDUP,
              autopilot=request.param, name=f"hand-{request.param}")
    try:
        s.start()
        # every agent reports its vehicle (with a position and a fixed, ready estimator)
        s.wait_for(lambda st, _: set(st) == set(IDS) and all(
            x.global_position is not None and x.home is not None and x.ekf_ready for x in st.values()), 60,
            "every UAV reporting its global position", reported=True)
        yield s
    finally:
        s.stop()


def gs(swarm: Swarm, *argv: str) -> subprocess.CompletedProcess:
    return swarm.groundstation(*argv, timeout_s=120.0)


def ok(r: subprocess.CompletedProcess, kind: str) -> None:
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"{kind}: " in r.stdout and f"running on {N}/{N} UAVs" in r.stdout, r.stdout


def test_status_shows_every_uav_before_any_origin(swarm):
    r = gs(swarm, "status")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[-2].startswith(f"{N} reporting, 0 armed"), r.stdout  # none missing
    assert lines[-1].startswith("step T "), r.stdout  # the agents step before any origin
    assert f"UAV(s) 1, 2, 3: no swarm-frame position: {NO_ORIGIN}" in r.stdout
    rows = [line.split() for line in lines[1:N + 1]]
    assert [row[0] for row in rows] == ["1", "2", "3"]
    for row in rows:
        assert row[1] == swarm.autopilot and row[5:8] == ["-", "-", "-"]
        assert abs(float(row[9]) - HOME[0]) < 1e-3 and abs(float(row[10]) - HOME[1]) < 1e-3
        assert row[12] == "3D/ok"

    r = gs(swarm, "status", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["members"] == IDS and "origin" not in doc["settings"]
    for uav in doc["uavs"]:
        assert uav["pos_ned_m"] is None and uav["no_swarm_position"] == NO_ORIGIN
        assert uav["autopilot"] == swarm.autopilot and uav["armed"] is False
        assert uav["gps_fix_type"] >= 3 and uav["ekf_ready"] is True
        assert abs(uav["global_position"]["lat_deg"] - HOME[0]) < 1e-3
        assert abs(uav["global_position"]["alt_amsl_m"] - HOME[2]) < 1.0
        assert uav["home"] is not None

    r = gs(swarm, "origin", "show")
    assert r.returncode == 1 and "origin: none set" in r.stdout, r.stdout + r.stderr


def test_fly_with_an_origin_agreed_by_hand_or_by_the_first_command_that_needs_one(swarm):
    offsets = resolve_shape("line", N, SPACING_M)
    if swarm.autopilot == "px4":
        # the automatic origin taken by `formation set`, then one by hand from UAV 2's home
        r = gs(swarm, "formation", "set", "line", "--spacing", str(SPACING_M))
        ok(r, "formation")
        assert "origin: none was set; took UAV 1's home" in r.stdout, r.stdout
        r = gs(swarm, "origin", "set", "--from-uav", "2")
        ok(r, "origin")
        assert "UAV 2's home" in r.stdout
        picked = swarm.reported[2].home
    else:  # the automatic one, taken by `start` below
        picked = swarm.reported[1].home
    ok(gs(swarm, "arm"), "flight")
    ok(gs(swarm, "takeoff", "--alt", str(ALT_M)), "flight")
    swarm.wait_for(lambda st, _: all(i in st and st[i].armed and st[i].mode == "hold"
                                     and abs(st[i].relative_alt_m - ALT_M) < 1.0 for i in IDS),
                   FLY_TIMEOUT_S, "every UAV at its takeoff altitude", reported=True)

    r = gs(swarm, "start")
    ok(r, "flight")
    if swarm.autopilot == "ardupilot":
        assert "origin: none was set; took UAV 1's home" in r.stdout, r.stdout
    origin = json.loads(gs(swarm, "status", "--json").stdout)["settings"]["origin"]
    assert (origin["lat_deg"], origin["lon_deg"], origin["alt_m"]) == pytest.approx(
        (picked.lat_deg, picked.lon_deg, picked.alt_amsl_m))

    if swarm.autopilot == "ardupilot":
        ok(gs(swarm, "formation", "set", "line", "--spacing", str(SPACING_M)), "formation")

    def formed(st, _):
        return (set(st) == set(IDS) and all(st[i].mode == "formation" for i in IDS)
                and metrics.formation_error(swarm.positions(IDS), offsets) < 0.5)

    swarm.wait_for(formed, FLY_TIMEOUT_S, "the line formed in the agreed swarm frame")

    # a flying swarm keeps its origin: refused, and nothing sent
    before = {i: s.revisions["origin"] for i, s in swarm.reported.items()}
    lat, lon, alt = HOME  # south: typed as it is
    r = gs(swarm, "origin", "set", f"{lat + 0.001},{lon},{alt}")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "fly" in r.stderr and "--force" in r.stderr and "running on" not in r.stdout
    assert {i: s.revisions["origin"] for i, s in swarm.reported.items()} == before
    # --force sends it (the same point again here, so the flight goes on undisturbed)
    r = gs(swarm, "origin", "set", "--force", f"{origin['lat_deg']!r},{origin['lon_deg']!r},"
                                                   f"{origin['alt_m']!r}")
    ok(r, "origin")

    ok(gs(swarm, "land"), "flight")
    swarm.wait_for(lambda st, _: all(i in st and not st[i].armed and st[i].relative_alt_m < 0.5
                                     for i in IDS), FLY_TIMEOUT_S, "every UAV landed and disarmed",
                   reported=True)
    # on the ground the origin may move: by hand, south of the field
    r = gs(swarm, "origin", "set", f"{lat - 0.001!r},{lon!r},{alt!r}")
    ok(r, "origin")
    shifted = swarm.wait_for(lambda st, _: all(
        i in st and st[i].revisions["origin"] > before[i] for i in IDS) and st, 30, "the new origin run")
    # the UAVs now sit about 111 m north of the origin
    assert all(100.0 < shifted[i].pos_ned_m[0] < 122.0 for i in IDS), {
        i: shifted[i].pos_ned_m for i in IDS}
    r = gs(swarm, "origin", "show")
    assert r.returncode == 0 and f"running on {N}/{N} UAVs" in r.stdout, r.stdout + r.stderr
    assert np.isclose(float(r.stdout.split()[1].split(",")[0]), lat - 0.001)

    # a mission with no vehicle list: every agent carries it to its own vehicle (on the ground:
    # its route, also sent, would lead the formation off at once)
    path = Path(tempfile.mkdtemp(prefix="hand-route-")) / "route.plan"
    path.write_text(json.dumps(plan(ROUTE, home=HOME)))
    r = gs(swarm, "mission", "upload", str(path))
    assert r.returncode == 0, r.stdout + r.stderr
    for uav_id in IDS:
        assert f"vehicle {uav_id} through agent {uav_id}: uploaded ({len(ROUTE)} items, verified)" in r.stdout
    assert f"running on {N}/{N} UAVs" in r.stdout, r.stdout


def test_takeoff_waits_for_the_climb_and_one_sent_while_landing_climbs_back(swarm):
    """`takeoff` returns when its UAVs are up (and says which are not, exit 1); one sent while
    the swarm lands climbs back from the air: ArduCopter refuses its takeoff command there,
    which once left every UAV holding in GUIDED under a metre up."""
    def holding_at(alt_m):
        return lambda st, _: all(i in st and st[i].armed and st[i].mode == "hold"
                                 and abs(st[i].relative_alt_m - alt_m) < 1.0 for i in IDS)

    # from the ground, given too little time: the UAVs not yet up are named, exit 1
    r = gs(swarm, "takeoff", "--alt", str(ALT_M), "--climb-timeout", "0.2")
    assert r.returncode == 1, r.stdout + r.stderr
    assert f"running on {N}/{N} UAVs" in r.stdout and "not up after 0.2 s" in r.stdout, r.stdout
    swarm.wait_for(holding_at(ALT_M), FLY_TIMEOUT_S, "every UAV at its takeoff altitude", reported=True)
    r = gs(swarm, "takeoff", "--alt", str(ALT_M))  # already up: at once
    ok(r, "flight")
    assert f"takeoff: {N}/{N} UAVs up at {ALT_M:g} m" in r.stdout, r.stdout

    ok(gs(swarm, "land"), "flight")
    swarm.wait_for(lambda st, _: all(i in st and st[i].mode == "land" and st[i].armed
                                     and st[i].relative_alt_m < 0.4 * ALT_M for i in IDS),
                   FLY_TIMEOUT_S, "every UAV landing, below 40 % of the altitude", reported=True)
    r = gs(swarm, "takeoff", "--alt", str(ALT_M))
    ok(r, "flight")
    assert f"takeoff: {N}/{N} UAVs up at {ALT_M:g} m" in r.stdout, r.stdout
    swarm.wait_for(holding_at(ALT_M), 10.0, "every UAV holding at its takeoff altitude", reported=True)

    ok(gs(swarm, "land"), "flight")
    swarm.wait_for(lambda st, _: all(i in st and not st[i].armed for i in IDS), FLY_TIMEOUT_S,
                   "every UAV landed and disarmed", reported=True)
