"""The operator's setting commands against a real local swarm (router, simvehicles, agents).

Each command runs as the real `groundstation` process; what it claims is checked against the
UavStates the agents publish (the revision each one runs), and refusals against the swarm
running on unchanged.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.agent.swarm_harness import Swarm

pytestmark = pytest.mark.e2e
N = 3


def gs(swarm: Swarm, *argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    exe = str(Path(sys.executable).with_name("groundstation"))
    return subprocess.run([exe, *argv, "--zenoh", swarm.endpoint, "--swarm", swarm.name],
                          capture_output=True, text=True, timeout=timeout_s)


def revision(swarm: Swarm, kind: str) -> dict[int, int]:
    return {i: s.revisions.get(kind, -1) for i, s in swarm.latest.items()}


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    s = Swarm(N, tmp_path_factory.mktemp("swarm"), speedup=2.0, name="gscmd").start()
    try:
        s.set_origin()
        s.wait_for(lambda st, _: len(st) == N and all("origin" in x.revisions for x in st.values()),
                   60, "every agent running the origin")
        yield s
    finally:
        s.stop()


def test_formation_set_is_applied_by_every_agent(swarm):
    r = gs(swarm, "formation", "set", "line", "--spacing", "5", "--vehicles", str(N))
    assert r.returncode == 0, r.stderr
    assert f"running on {N}/{N} UAVs" in r.stdout
    revs = set(swarm.wait_for(lambda st, _: (lambda d: d if len(set(d.values())) == 1 and -1 not in d.values() else None)(
        {i: s.revisions.get("formation", -1) for i, s in st.items()}), 30, "one formation revision").values())
    assert len(revs) == 1


def test_unstable_gains_are_refused_and_nothing_is_sent(swarm):
    before = revision(swarm, "gains")
    r = gs(swarm, "gains", "set", "0.9,0.01", "--sigma", "1.0")
    assert r.returncode == 2
    assert "nothing sent" in r.stderr and "unstable" in r.stderr
    assert revision(swarm, "gains") == before


def test_gains_auto_designs_stable_gains_that_every_agent_runs(swarm):
    r = gs(swarm, "gains", "auto", "--sigma", "0.5")
    assert r.returncode == 0, r.stderr
    assert "spectral radius" in r.stdout and f"running on {N}/{N}" in r.stdout
    radius = float(r.stdout.split("spectral radius ")[1].split(",")[0])
    assert radius < 1.0


def test_the_step_delay_goes_with_the_gains_and_is_checked(swarm):
    r = gs(swarm, "gains", "set", "0.4,0.39", "--sigma", "0.5", "--step-delay", "0.3")
    assert r.returncode == 0 and "step delay 0.3 T" in r.stdout, r.stdout + r.stderr
    t0 = time.time()
    swarm.wait_for(lambda _, st: all(st[i].stamp_s > t0 and st[i].step_delay_s == pytest.approx(0.3 * 0.25)
                                     for i in range(1, N + 1)), 30, "every agent computing at 0.3 T")
    r = gs(swarm, "gains", "set", "0.4,0.39", "--step-delay", "0.95")
    assert r.returncode == 2 and "step_delay_fraction" in r.stderr
    r = gs(swarm, "gains", "set", "0.4,0.39", "--step-delay", "0.4")
    assert r.returncode == 0, r.stderr


def test_bad_shape_and_bad_topology_file_are_refused(swarm, tmp_path):
    r = gs(swarm, "formation", "set", "pentagram")
    assert r.returncode == 2 and "unknown shape" in r.stderr
    bad = tmp_path / "w.json"
    bad.write_text('{"n": 3, "edges": [[0, 1]]')
    r = gs(swarm, "topology", "set", str(bad))
    assert r.returncode == 2 and "topology" in r.stderr
    disconnected = tmp_path / "cut.json"
    disconnected.write_text('{"n": 3, "edges": [[0, 1]]}')
    before = revision(swarm, "topology")
    r = gs(swarm, "topology", "set", str(disconnected))
    assert r.returncode == 2 and "not connected" in r.stderr
    assert revision(swarm, "topology") == before


def test_phis_that_do_not_sum_to_one_are_refused(swarm):
    r = gs(swarm, "avoidance", "set", "--phi", "0.5,0.3,0.1")
    assert r.returncode == 2 and "phi" in r.stderr


def test_the_shield_is_switched_off_and_on_and_its_distance_checked(swarm):
    for shield in ("off", "on"):
        r = gs(swarm, "avoidance", "set", "--shield", shield)
        assert r.returncode == 0 and f"shield={shield}" in r.stdout, r.stdout + r.stderr
        assert f"running on {N}/{N} UAVs" in r.stdout
    r = gs(swarm, "avoidance", "set", "--safety-distance", "-1")
    assert r.returncode == 2 and "safety_distance_m" in r.stderr


def test_an_agent_started_after_a_change_runs_it(swarm):
    swarm.kill_agent(N)
    r = gs(swarm, "formation", "set", "v", "--spacing", "6", "--vehicles", str(N))
    assert r.returncode == 0, r.stderr
    assert f"running on {N - 1}/{N - 1} UAVs" in r.stdout
    newest = max(revision(swarm, "formation").values())
    swarm.start_agent(N)
    swarm.wait_for(lambda st, _: st[N].revisions.get("formation", -1) == newest
                   and st[N].stamp_s > 0, 60, "the restarted agent running the new formation")


def test_takeoff_needs_an_altitude_and_unknown_ids_are_refused(swarm):
    r = gs(swarm, "takeoff")
    assert r.returncode == 2 and "--alt" in r.stderr
    before = revision(swarm, "flight")
    r = gs(swarm, "takeoff", "--alt", "5", "--climb-timeout", "-1")
    assert r.returncode == 2 and "--climb-timeout -1" in r.stderr and "running on" not in r.stdout
    assert revision(swarm, "flight") == before
    r = gs(swarm, "land", "--ids", "9")
    assert r.returncode == 2 and "not on the bus" in r.stderr


def test_takeoff_reaches_altitude(swarm):
    r = gs(swarm, "takeoff", "--alt", "5")
    assert r.returncode == 0, r.stderr
    swarm.wait_for(lambda st, _: len(st) == N and all(s.armed and -s.pos_ned_m[2] > 4.0 for s in st.values()),
                   90, "every UAV armed and at 5 m")


def test_start_flies_formation(swarm):
    r = gs(swarm, "start")
    assert r.returncode == 0, r.stderr
    swarm.wait_for(lambda st, _: len(st) == N and all(s.mode == "formation" for s in st.values()),
                   60, "every UAV in formation mode")


def test_links_set_shows_in_the_agents_stats_and_clear_restores(swarm):
    r = gs(swarm, "links", "set", "--loss", "0.5", "--seed", "7")
    assert r.returncode == 0, r.stderr
    assert "loss 0.5" in r.stdout and f"running on {N}/{N}" in r.stdout
    # Every agent now drops about half of what its neighbours send.
    swarm.wait_for(lambda _, stats: len(stats) == N and all(
        sum(link.dropped for link in s.links) > 10 for s in stats.values()), 60, "dropped links in stats")
    r = gs(swarm, "links", "clear")
    assert r.returncode == 0, r.stderr
    assert "no injected loss" in r.stdout


def test_injected_intruder_reaches_agents_and_vehicles(swarm):
    import asyncio

    import numpy as np

    from groundstation.vehicle_link import VehicleLink

    xs = swarm.positions(dim=3)
    centre = xs.mean(axis=0)
    start = centre + np.array([25.0, 0.0, 0.0])
    seen_adsb = []

    async def listen_while_injecting():
        async with VehicleLink(swarm.urls[1]) as link:
            await link.wait_heartbeat(30)
            proc = await asyncio.create_subprocess_exec(
                str(Path(sys.executable).with_name("groundstation")), "intruder", "inject",
                "--from=" + ",".join(f"{c:.2f}" for c in start), "--velocity=-5,0,0",
                "--duration", "10", "--radius", "1", "--name", "hawk", "--speedup", str(swarm.speedup),
                "--vehicles", swarm.urls[1], "--zenoh", swarm.endpoint, "--swarm", swarm.name,
                stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
            msg = await link.recv(lambda m: m.get_type() == "ADSB_VEHICLE", timeout_s=60)
            seen_adsb.append(msg)
            out, err = await asyncio.wait_for(proc.communicate(), 120)
            return proc.returncode, out.decode(), err.decode()

    rc, out, err = asyncio.run(listen_while_injecting())
    assert rc == 0, err
    assert "withdrawn" in out
    assert seen_adsb and str(seen_adsb[0].callsign).rstrip("\0") == "hawk"
    # The track crossed the formation: agents switched to avoidance on the way.
    assert any(s.mode == "avoid" for _, s in list(swarm.history)), "no agent ever avoided the intruder"


def test_bad_track_file_is_refused(swarm, tmp_path):
    bad = tmp_path / "track.csv"
    bad.write_text("t_s,north,east\n0,0,0\n0,5,5\n")
    r = gs(swarm, "intruder", "inject", "--file", str(bad))
    assert r.returncode == 2 and "increasing" in r.stderr


def test_status_json_and_table_show_every_uav(swarm):
    import json

    r = gs(swarm, "status", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert [u["id"] for u in doc["uavs"]] == list(range(1, N + 1))
    assert all(u["autopilot"] == "ardupilot" and u["age_s"] < 10 for u in doc["uavs"])
    assert doc["figures"]["reporting"] == N
    assert doc["settings"]["formation"]["shape"] == "v"
    r = gs(swarm, "status")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split()[0] == "id" and len(lines) == N + 3
    assert f"{N} reporting" in lines[-2]
    assert lines[-1].startswith("step T 250 ms, delta 100 ms"), lines[-1]  # sigma 0.5 s at speedup 2
    timing = doc["step_timing"]
    assert timing["agents"] == N and timing["period_s"] == pytest.approx(0.25)


@pytest.mark.signals
def test_status_watch_refreshes_until_interrupted(swarm):
    import signal

    from tests.processes import popen

    exe = str(Path(sys.executable).with_name("groundstation"))
    proc = popen([exe, "status", "--watch", "--zenoh", swarm.endpoint, "--swarm", swarm.name],
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        tables = 0
        for line in proc.stdout:
            if line.startswith("(Ctrl-C to quit)"):
                tables += 1
                if tables == 2:
                    break
        assert tables == 2
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
