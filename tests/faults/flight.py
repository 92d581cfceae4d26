"""Formation flight of the fault tests: the swarm's numbers and what "re-formed and healthy" means.

Six UAVs fly the first six offsets of the paper's V at 1.5 x its spacing over the complete
graph with the paper's gains (as tests/agent/test_e2e_swarm.py does). UAV 6's vehicle is its
own simvehicle process (restartable alone); UAV 3 reaches the router through a LinkCutter.
Times given as simulated seconds are turned into wall seconds with ``wall_s``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from agent.bus.payloads import FlightSetting, FormationSetting, GainsSetting, TopologySetting
from agent.maths.avoidance import AvoidanceParams
from agent.maths.shapes import paper_v
from tests.faults.fault_swarm import FaultSwarm
from tests.groundstation.test_swarm_commands import gs  # noqa: F401 (the faults tests' too)

N = 6
IDS = list(range(1, N + 1))
CUT_ID = 3
SPEEDUP = 2.5
SIGMA_S = 0.5
ALT_M = 10.0
PAPER_K = (0.4, 0.39)
V = 1.5 * paper_v()[:N]  # neighbours 6 m apart: c0 leaves 3.5 m of margin
# Formed: every UAV within SLOT_M of its slot (x_i - f_i about their mean) and none faster
# than STILL_MPS (the V holds its place: consensus (12) would keep any common drift).
SLOT_M = 1.0
STILL_MPS = 0.5
C0_M = AvoidanceParams().c0_m  # the agents' internal safe distance: no two UAVs closer
FRESH_S = 2.0  # wall seconds: a state older than this means the agent is not publishing


def wall_s(sim_s: float) -> float:
    return sim_s / SPEEDUP


def slot_error_m(swarm: FaultSwarm, ids=IDS, offsets=V) -> float:
    """The largest distance of a UAV from its slot in the formation (about their mean)."""
    return slot_error_of(swarm.positions(ids), ids, offsets)


def slot_error_of(positions_ned_m, ids, offsets) -> float:
    """``slot_error_m`` of the 2-D ``positions_ned_m`` of UAVs ``ids`` (row by row)."""
    y = np.asarray(positions_ned_m)[:, :2] - np.asarray(offsets)[np.array(ids) - 1]
    return float(np.linalg.norm(y - y.mean(axis=0), axis=1).max())


def formed(swarm: FaultSwarm, ids=IDS, offsets=V, still: bool = True) -> bool:
    return slot_error_m(swarm, ids, offsets) < SLOT_M and (
        not still or float(np.linalg.norm(swarm.velocities(ids), axis=1).max()) < STILL_MPS)


def flying(states, ids=IDS, since_s: float = 0.0) -> bool:
    now = time.time()
    return all(i in states and states[i].mode in ("formation", "avoid") and states[i].healthy
               and states[i].armed and states[i].stamp_s > max(since_s, now - FRESH_S) for i in ids)


def wait_formed(swarm: FaultSwarm, what: str, *, since_s: float = 0.0, timeout_sim_s: float = 120.0,
                ids=IDS, offsets=V, still: bool = True) -> float:
    """Wait until every UAV in ``ids`` flies formation and ``offsets`` (the V) are formed,
    with states sent after ``since_s``; returns the wall seconds it took."""
    t0 = time.monotonic()
    swarm.wait_for(lambda st, _: flying(st, ids, since_s) and formed(swarm, ids, offsets, still),
                   wall_s(timeout_sim_s), what)
    return time.monotonic() - t0


def settle(swarm: FaultSwarm, ids=IDS, offsets=V) -> float:
    """Hold, then fly formation again from rest, until the V is formed and still; returns
    the wall seconds it took. Forming after large moves leaves the V a common velocity,
    which consensus (12) keeps for ever: the faults must hit a V that holds its place."""
    t0 = time.monotonic()
    swarm.publish(FlightSetting(action="hold"))
    swarm.wait_for(lambda st, _: all(st[i].mode == "hold" and np.linalg.norm(st[i].vel_ned_mps) < 0.1
                                     for i in ids), wall_s(60), "every UAV holding still")
    swarm.publish(FlightSetting(action="start"))
    wait_formed(swarm, "the V flying again from rest", ids=ids, offsets=offsets)
    return time.monotonic() - t0


def recover(swarm: FaultSwarm, grounded=()) -> None:
    """Bring the swarm back to a still V after a test that failed mid-fault: every UAV
    holds, the ``grounded`` ones take off again, then the V forms and settles."""
    swarm.publish(FlightSetting(action="hold"))
    if grounded:
        swarm.publish(FlightSetting(action="takeoff", alt_m=ALT_M, ids=list(grounded)))
        swarm.wait_for(lambda st, _: all(st[i].armed and abs(st[i].pos_ned_m[2] + ALT_M) < 0.5
                                         and st[i].mode == "hold" for i in grounded),
                       wall_s(90), "the grounded UAVs back at altitude")
    swarm.publish(FlightSetting(action="start"))
    wait_formed(swarm, "the V formed again", still=False)
    settle(swarm)


def assert_healthy(swarm: FaultSwarm) -> None:
    """Every process runs; every agent publishes fresh, healthy states and stats with its
    vehicle link up, flies formation, runs one and the same revision of every setting, and
    its vehicle streams positions."""
    for name, proc in swarm.processes().items():
        assert proc.poll() is None, f"{name} exited with {proc.returncode}"
    t = time.time()
    stats = swarm.wait_for(lambda _, s: all(i in s and s[i].stamp_s > t for i in IDS) and s, 10,
                           "fresh stats from every agent")
    for i in IDS:
        assert stats[i].vehicle_link_up, f"agent {i} has no vehicle link"
        assert time.time() - swarm.watch.last_heard_s(i) < FRESH_S, f"vehicle {i} is silent"
    states = dict(swarm.latest)
    assert flying(states), {i: (states[i].mode, states[i].healthy) for i in IDS if i in states}
    assert len({tuple(sorted(states[i].revisions.items())) for i in IDS}) == 1, \
        {i: states[i].revisions for i in IDS}


def min_separation_since(swarm: FaultSwarm, t0_s: float, what: str) -> float:
    d, a, b, t, samples = swarm.watch.min_separation_since(t0_s)
    print(f"{what}: min separation {d:.2f} m (UAVs {a}, {b}, {(t - t0_s) * SPEEDUP:.1f} simulated s "
          f"in; {samples} vehicle samples)")
    assert samples > 100, "too few vehicle positions to judge"
    if d <= C0_M:
        around = [f"{tr - t:+.2f} s UAV {st.id} {st.mode} {np.round(st.pos_ned_m[:2], 2).tolist()} "
                  f"v {np.round(st.vel_ned_mps[:2], 2).tolist()} n {list(st.neighbours)}"
                  for tr, st in swarm.history_since(t - 4.0) if st.id in (a, b) and tr < t + 1.0]
        raise AssertionError(f"{what}: UAVs {a} and {b} came within {d:.2f} m (c0 = {C0_M} m); "
                             "their states on the bus around then:\n" + "\n".join(around))
    return d


def fly_v(swarm, *, ids=IDS, offsets=V, spacing_m: float = 1.5, settings=()) -> float:
    """Settings for the V over the complete graph with the paper's gains (and ``settings``),
    takeoff to ALT_M, start, and wait until the V is formed and still; returns the wall
    seconds from the start command. ``swarm``: a FaultSwarm or anything with its methods."""
    n = len(ids)
    swarm.publish(TopologySetting(n=n, edges=[(a, b) for a in ids for b in ids if a < b], name="complete"))
    swarm.publish(GainsSetting(k1=PAPER_K[0], k2=PAPER_K[1], sigma_s=SIGMA_S))
    for setting in settings:
        swarm.publish(setting)
    formation = FormationSetting(offsets_ned_m=offsets, shape="v", spacing_m=spacing_m, alt_m=ALT_M)
    swarm.publish(formation)
    swarm.wait_for(lambda st, _: all(i in st and st[i].revisions.get("formation") == formation.revision
                                     for i in ids), 60, "every agent running the formation")
    swarm.publish(FlightSetting(action="takeoff", alt_m=ALT_M))
    swarm.wait_for(lambda st, _: all(i in st and st[i].mode == "hold" and abs(st[i].pos_ned_m[2] + ALT_M) < 0.5
                                     for i in ids), wall_s(120), "every UAV hovering at the takeoff altitude")
    swarm.publish(FlightSetting(action="start"))
    took = wait_formed(swarm, "the V formed from the row", ids=ids, offsets=offsets, still=False)
    return took + settle(swarm, ids, offsets)


def start_flying_swarm(tmp_path: Path, **swarm) -> FaultSwarm:
    """Router, vehicles and agents started, the V formed at ALT_M; the caller stops it.
    ``swarm``: FaultSwarm's options, in place of the fault tests' (UAV 3 cut off through its
    relay, UAV 5's agent killed alone: test_a_uav_whose_agent_died_is_still_kept_clear_of)."""
    swarm = {"cut_id": CUT_ID, "alone": (5,), "name": "faults", **swarm}
    s = FaultSwarm(N, tmp_path, speedup=SPEEDUP, **swarm)
    try:
        s.start()
        s.set_origin()
        took = fly_v(s)
        print(f"V formed from the row in {took * SPEEDUP:.0f} simulated s")
        return s
    except BaseException:
        s.stop()
        raise
