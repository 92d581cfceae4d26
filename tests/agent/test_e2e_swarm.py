"""End to end: 11 simvehicles, 11 swarm-agents and a router, all real processes on loopback.

One swarm serves the tests of this module in order; each test starts from a formed V (at
1.5 x or 1 x the paper's spacing) and leaves one. Times in the assertions are simulated
seconds (wall seconds x SPEEDUP).

Agreement with the lock-step simulator (groundstation.sim, the same agent.maths step on the
whole swarm at once): from a formed V at 1.5 x spacing, at rest, the swarm is told to form the
paper's V with gains gentle enough that no UAV reaches the acceleration limit (so the model is
the paper's linear one and the formation centre stays put). The distributed loop runs
behind the lock-step one: an agent acts up to one period after the setting arrives, its
neighbours' states are up to one period old, and the vehicle follows a setpoint with a
first-order lag (0.35 s in simvehicle): together 1-2 control periods. So the reference is
delayed by one lag of at most MAX_LAG_PERIODS periods (the best for the whole swarm, reported),
and then every UAV's position must stay within LOCKSTEP_TOLERANCE_M of the simulator's at
every control step (and within LOCKSTEP_MEAN_TOLERANCE_M on average), both taken about the
formation centre. The centre itself stays put in
the model (no UAV saturates); the swarm's centre may creep with the common velocity left over
from earlier manoeuvres (consensus (12) keeps any common velocity; the agents' leader at rest,
a pull of k2 x 0.2 on each UAV's velocity, only damps it over some 40 s here) and the odd step of
the noisy (17) when two UAVs are predicted to come close, so it is only bounded (5 m in 30 s).
What remains in the tolerance is that damping, the phase between agents and GPS noise.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import signal
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from agent.bus.payloads import (FlightSetting, FormationSetting, GainsSetting, IntruderTrack,
                                LinksSetting, TopologySetting)
from agent.maths import metrics
from agent.maths.algorithm1 import Gains
from agent.maths.avoidance import AvoidanceParams
from agent.maths.geodesy import global_to_ned
from agent.maths.shapes import paper_v
from agent.settings import DEFAULT_LIMITS
from agent.slots import DEFAULT_DELTA_FRACTION
from groundstation.sim import Intruder, SimConfig, run_lockstep
from tests.agent.lockstep_agreement import agreement, grid_of
from tests.agent.swarm_harness import Swarm
from tests.faults.vehicle_watch import VehicleWatch

pytestmark = pytest.mark.e2e

N = 11
IDS = list(range(1, N + 1))
SPEEDUP = 2.0
SIGMA_S = 0.5
ALT_M = 10.0
PAPER_K = (0.4, 0.39)
GENTLE_K = (0.04, 0.12)  # exact spectral radius 0.67 on the complete graph; no UAV saturates
FORMED_M = 0.3  # formation error (spread of x_i - f_i about its mean) counted as formed
LOCKSTEP_TOLERANCE_M = 1.5
LOCKSTEP_MEAN_TOLERANCE_M = 0.3
MAX_LAG_PERIODS = 3
C0_M = AvoidanceParams().c0_m  # the agents' internal safe distance (default avoidance setting)
COMPLETE = [(a, b) for a in IDS for b in range(a + 1, N + 1)]
V = paper_v()
WIDE_V = 1.5 * V


def wall_s(sim_s: float) -> float:
    return sim_s / SPEEDUP


def formation_error(swarm, offsets, ids=IDS) -> float:
    return metrics.formation_error(swarm.positions(ids), offsets[np.array(ids) - 1])


def wait_formed(swarm, offsets, timeout_sim_s=240.0, ids=IDS, what="the formation"):
    def formed(st, _):
        if not all(i in st and st[i].mode in ("formation", "avoid") for i in ids):
            return False
        return formation_error(swarm, offsets, ids) < FORMED_M

    swarm.wait_for(formed, wall_s(timeout_sim_s), what)


def wait_running(swarm, setting, ids=IDS):
    """Until every agent in ``ids`` reports running ``setting`` (UavState.revisions)."""
    swarm.wait_for(lambda st, _: all(i in st and st[i].revisions.get(setting.KIND) == setting.revision
                                     for i in ids), 30, f"agents running {setting.KIND}")


@pytest.fixture(scope="module")
def swarm():
    # UAV 6's agent is killed alone (also when the others are co-hosted)
    s = Swarm(N, Path(tempfile.mkdtemp(prefix="agent-e2e-")), speedup=SPEEDUP, alone=(6,))
    try:
        s.start()
        s.set_origin()
        s.publish(TopologySetting(n=N, edges=COMPLETE, name="complete"))
        s.publish(GainsSetting(k1=PAPER_K[0], k2=PAPER_K[1], sigma_s=SIGMA_S))
        formation = FormationSetting(offsets_ned_m=WIDE_V, shape="v", spacing_m=1.5, alt_m=ALT_M)
        s.publish(formation)
        wait_running(s, formation)
        s.publish(FlightSetting(action="takeoff", alt_m=ALT_M))
        s.wait_for(lambda st, _: len(st) == N and all(
            x.mode == "hold" and abs(x.pos_ned_m[2] + ALT_M) < 0.5 for x in st.values()),
            wall_s(120), "every UAV hovering at the takeoff altitude")
        assert formation_error(s, WIDE_V) > 5.0  # simvehicle stands them in a row
        s.publish(FlightSetting(action="start"))
        wait_formed(s, WIDE_V, what="the wide V formed from the row")
        yield s
    finally:
        s.stop()


def positions_at(history, t_wall, ids=IDS):
    """Each UAV's position at wall time ``t_wall``: its newest published one at or before it,
    moved on along its velocity to ``t_wall`` (agents step at different moments: their
    newest states are up to a control period apart)."""
    out = {}
    for _t, st in history:
        if st.stamp_s <= t_wall:
            out[st.id] = st
    return np.array([np.add(out[i].pos_ned_m[:2], np.multiply(out[i].vel_ned_mps[:2],
                                                               (t_wall - out[i].stamp_s) * SPEEDUP))
                     for i in ids])


def at_rest_with(swarm, gains: GainsSetting, what: str) -> None:
    """Hold until every UAV stands still, set ``gains``, fly the wide V again: the lock-step
    references start from zero velocities, and consensus (12) keeps whatever common velocity
    the swarm had (from forming out of the row, or a UAV killed and back)."""
    swarm.publish(FlightSetting(action="hold"))
    swarm.wait_for(lambda st, _: all(st[i].mode == "hold" and np.linalg.norm(st[i].vel_ned_mps) < 0.1
                                     for i in IDS), wall_s(60), "every UAV holding still")
    swarm.publish(gains)
    wait_running(swarm, gains)
    swarm.publish(FlightSetting(action="start"))
    wait_formed(swarm, WIDE_V, what=what)


def test_eleven_uavs_form_the_v_like_the_lockstep_simulator(swarm):
    at_rest_with(swarm, GainsSetting(k1=GENTLE_K[0], k2=GENTLE_K[1], sigma_s=SIGMA_S),
                 "the wide V flying again")
    x0, v0 = swarm.positions(IDS), np.zeros((N, 2))
    t0 = time.time()
    swarm.publish(FormationSetting(offsets_ned_m=V, shape="v", alt_m=ALT_M))
    steps = 60
    swarm.wait_for(lambda st, _: all(st[i].stamp_s > t0 + wall_s(steps * SIGMA_S) for i in IDS),
                   wall_s(steps * SIGMA_S) + 30, "the run to last as long as the reference")
    history = swarm.history_since(t0 - 1.0)

    ref = run_lockstep(SimConfig(offsets=V, w=np.ones((N, N)) - np.eye(N), x0=x0, v0=v0,
                                 sigma=SIGMA_S, gains=Gains(*GENTLE_K), steps=steps,
                                 avoidance=AvoidanceParams(), limits=DEFAULT_LIMITS))
    assert not ref.avoid.any()  # the reference is the linear formation model throughout
    agent = np.array([positions_at(history, t0 + wall_s(k * SIGMA_S)) for k in range(steps + 1)])

    centred = agent - agent.mean(axis=1, keepdims=True)
    ref_centred = ref.positions - ref.positions.mean(axis=1, keepdims=True)

    def gaps_with_lag(d):  # the reference delayed by d control periods
        ref_k = ref_centred[np.clip(np.arange(steps + 1) - d, 0, steps)]
        return np.linalg.norm(centred - ref_k, axis=2)

    lag = min(range(MAX_LAG_PERIODS + 1), key=lambda d: gaps_with_lag(d).max())
    gaps = gaps_with_lag(lag)
    print(f"lock-step agreement with a lag of {lag} control periods: max {gaps.max():.2f} m "
          f"(UAV {gaps.max(axis=0).argmax() + 1}, step {gaps.max(axis=1).argmax()}), "
          f"mean {gaps.mean():.2f} m; without lag max {gaps_with_lag(0).max():.2f} m")
    assert ref.formation_error[0] > 3.0 and ref.formation_error[-1] < FORMED_M
    assert gaps.max() < LOCKSTEP_TOLERANCE_M and gaps.mean() < LOCKSTEP_MEAN_TOLERANCE_M
    drift = np.linalg.norm(agent[-1].mean(axis=0) - agent[0].mean(axis=0))
    assert drift < 5.0, f"the formation centre moved {drift:.2f} m"
    # and against the agents' own step in lock step with simvehicle's response (what is left
    # is what the distributed system adds: latency, jitter, late states)
    agr = agreement(swarm, history, grid_of(history, wall_s(SIGMA_S), DEFAULT_DELTA_FRACTION), t0, steps)
    rms = agr.formation_error_rms(V)
    print(f"formation error curve against the agents' lock step: {100 * rms:.1f} % RMS "
          f"({agr.missing_states} slot states missing)")
    assert rms < 0.2  # bench/bench_sync_agreement.py prints the figure (aim: 10 %)
    wait_formed(swarm, V, what="the V formed")
    paper = GainsSetting(k1=PAPER_K[0], k2=PAPER_K[1], sigma_s=SIGMA_S)  # for the tests after
    swarm.publish(paper)
    wait_running(swarm, paper)


def test_bad_payloads_and_invalid_settings_are_rejected_while_flying_on(swarm):
    before = dict(swarm.latest)
    running = before[1].revisions
    rejected0 = {i: swarm.stats[i].rejected_settings for i in IDS}
    bad0 = {i: swarm.stats[i].bad_payloads for i in IDS}
    session, name = swarm.bus.session, swarm.name
    # sent once each and counted by every agent that listens: not dropped under congestion (a
    # put's default). UAV 5's own key is heard by the others (all within reach in the V), not
    # by agent 5 (agent.interest: a process takes its own UAVs' states only for another of them)
    bad_new = {i: 1 if i == 5 else 3 for i in IDS}
    block = zenoh.CongestionControl.BLOCK
    session.put(f"swarm/{name}/uav/5/state", b"\x00garbage", congestion_control=block)
    session.put(f"swarm/{name}/uav/5/state", json.dumps(  # sender and key disagree
        {"v": 1, "type": "state", "sender": "7", "id": 7, "seq": 1, "stamp_s": time.time(),
         "pos_ned_m": [0, 0, 0], "vel_ned_mps": [0, 0, 0]}).encode(), congestion_control=block)
    session.put(f"swarm/{name}/cmd/formation",  # NaN is not JSON; the reader refuses it
                b'{"v":1,"type":"formation","sender":"gs","revision":1,"offsets_ned_m":[[NaN,0]]}',
                congestion_control=block)
    invalid = [
        TopologySetting(n=N, edges=[(1, 2), (3, 4)], name="broken"),  # disconnected
        GainsSetting(k1=0.9, k2=0.99, sigma_s=2.0),  # unstable on the complete graph
        FlightSetting(action="land", ids=[42]),  # no UAV 42 in this swarm
        FormationSetting(offsets_ned_m=V[:5], shape="v"),  # UAVs 6..11 without an offset
    ]
    for setting in invalid:
        swarm.publish(setting)
    try:
        swarm.wait_for(lambda _, stats: all(stats[i].rejected_settings >= rejected0[i] + len(invalid)
                                            and stats[i].bad_payloads >= bad0[i] + bad_new[i] for i in IDS),
                       60, "every agent to reject the bad input")
    except AssertionError:
        counts = {i: (rejected0[i], swarm.stats[i].rejected_settings, bad0[i], swarm.stats[i].bad_payloads)
                  for i in IDS}
        raise AssertionError(f"(rejected before, after, bad before, after) per agent: {counts}") from None
    # nobody runs any of it: same revisions, still flying the V, nobody landed
    after = swarm.wait_for(lambda st, _: all(st[i].stamp_s > time.time() - 1 for i in IDS) and st, 10,
                           "fresh states")
    for i in IDS:
        assert after[i].revisions == running, i
        assert after[i].mode in ("formation", "avoid")
    assert formation_error(swarm, V) < FORMED_M
    log = swarm.agent_log(3)
    assert "not connected" in log and "unstable" in log and "unknown UAV id(s) [42]" in log
    assert "topology is over 11 UAVs but the formation has 5" in log
    assert "UAV id 9 has no offset in a formation of 5 UAVs" in swarm.agent_log(9)


def test_thirty_percent_link_loss_still_converges(swarm):
    loss = LinksSetting(loss_p=0.3, seed=5)
    swarm.publish(loss)
    wait_running(swarm, loss)
    links0 = {i: {l.peer_id: l for l in swarm.stats[i].links} for i in IDS}
    swarm.publish(FormationSetting(offsets_ned_m=WIDE_V, shape="v", spacing_m=1.5, alt_m=ALT_M))
    wait_formed(swarm, WIDE_V, what="the wide V formed under 30 % link loss")

    def counted(stats) -> tuple[int, int]:
        used = dropped = 0
        for i in IDS:
            for link in stats[i].links:
                old = links0[i].get(link.peer_id)
                used += link.used - (old.used if old else 0)
                dropped += link.dropped - (old.dropped if old else 0)
        return used, dropped

    # enough link decisions for the measured rate to mean something (the V may form quickly)
    used, dropped = swarm.wait_for(lambda _, st: sum(counted(st)) > 1000 and counted(st), 120,
                                   "over 1000 link decisions counted under loss")
    print(f"links under loss: {dropped} dropped of {used + dropped}")
    assert 0.2 < dropped / (used + dropped) < 0.4  # the configured 30 % (both ends count a link)
    clear = LinksSetting(loss_p=0.0)
    swarm.publish(clear)
    wait_running(swarm, clear)


def test_killed_agent_leaves_its_vehicle_holding_and_its_restart_rejoins(swarm):
    from agent.vehicle.vehicle import Vehicle

    victim = 6
    others = [i for i in IDS if i != victim]
    assert swarm.kill_agent(victim, signal.SIGKILL) == -signal.SIGKILL

    async def watch_vehicle():
        vehicle = await Vehicle.connect(swarm.urls[victim], target_sysid=victim, speedup=SPEEDUP)
        try:
            # ArduCopter holds 3 s after the last setpoint; give it that and time to brake from
            # the swarm's common velocity, then watch it stay
            await asyncio.sleep(wall_s(8.0))
            first = vehicle.state
            await asyncio.sleep(wall_s(6.0))
            return first, vehicle.state
        finally:
            await vehicle.close()

    try:
        first, last = asyncio.run(watch_vehicle())
        moved = np.linalg.norm(global_to_ned(last.lat_deg, last.lon_deg, last.alt_m,
                                             (first.lat_deg, first.lon_deg, first.alt_m))[:2])
        assert last.armed and last.relative_alt_m > ALT_M - 1.0
        assert moved < 0.5, f"UAV {victim} drifted {moved:.2f} m without its agent"
        # the others fly on in formation, their links to the dead agent now counted stale
        t = time.time()
        swarm.wait_for(lambda st, _: all(st[i].stamp_s > t and st[i].mode in ("formation", "avoid")
                                         and victim not in st[i].neighbours for i in others), 10,
                       "the others flying on without UAV 6")
        # ... and hold the V among themselves (settling from the dead UAV's last seconds)
        wait_formed(swarm, WIDE_V, timeout_sim_s=30.0, ids=others, what="the V without UAV 6")
    finally:
        swarm.start_agent(victim)  # the later tests need it back even if this one failed
    t = time.time()
    swarm.wait_for(lambda st, _: st[victim].stamp_s > t and st[victim].mode == "formation"
                   and victim in st[1].neighbours, 30, "UAV 6 rejoining")
    wait_formed(swarm, WIDE_V, what="the wide V with UAV 6 back")


def test_intruder_passing_through_keeps_every_uav_clear(swarm):
    # At rest where the reference starts: in one CI run the V, still drifting after the test
    # before, was never within c of the intruder's path (0 UAVs avoided, 12.04 m), where at
    # rest two UAVs stand 1.6 m from it.
    at_rest_with(swarm, GainsSetting(k1=PAPER_K[0], k2=PAPER_K[1], sigma_s=SIGMA_S),
                 "the wide V at rest before the intruder")
    x_now = swarm.positions(IDS)
    centre = x_now.mean(axis=0)
    speed_mps = 1.0
    start = np.array([centre[0] - 5.0, centre[1] + 40.0, -ALT_M])  # east of the V, flying west
    # the same crossing in the lock-step simulator: the scenario is one the controllers handle
    ref = run_lockstep(SimConfig(offsets=WIDE_V, w=np.ones((N, N)) - np.eye(N), x0=x_now,
                                 v0=np.zeros((N, 2)), sigma=SIGMA_S, gains=Gains(*PAPER_K),
                                 steps=int(80.0 / speed_mps / SIGMA_S), avoidance=AvoidanceParams(),
                                 limits=DEFAULT_LIMITS,
                                 intruders=(Intruder(start[:2], np.array([0.0, -speed_mps]), 0.5),)))
    assert ref.min_intruder_distance.min() > C0_M and ref.min_separation.min() > C0_M
    # UAV separations from the vehicles themselves: the agents' states lag their vehicles on
    # a loaded machine (see groundstation.separations)
    watch = VehicleWatch(swarm.urls, swarm.origin, swarm.speedup)
    try:
        t0 = time.time()
        track = IntruderTrack(name="bird", pos_ned_m=start, vel_ned_mps=[0.0, -speed_mps, 0.0],
                              radius_m=0.5, stamp_s=t0)
        swarm.publish(track)
        crossing_sim_s = 80.0 / speed_mps
        # Reported again every few seconds, as a sensor does: agents forget a track not
        # refreshed for INTRUDER_EXPIRE_S (60 simulated s), and the crossing takes 80.
        end_s = t0 + wall_s(crossing_sim_s)
        while (now := time.time()) < end_s:
            time.sleep(min(wall_s(5.0), end_s - now))  # the sensor's report period
            now = time.time()
            swarm.publish(dataclasses.replace(track, pos_ned_m=tuple(start + track_offset(now - t0, speed_mps)),
                                              stamp_s=now))
        swarm.wait_for(lambda st, _: all(st[i].stamp_s > t0 + wall_s(crossing_sim_s) for i in IDS),
                       wall_s(crossing_sim_s) + 30, "the intruder to cross the formation")
        nearest_uav, a, b, _t, samples = watch.min_separation_since(t0)
    finally:
        watch.close()
    assert samples > 0
    history = swarm.history_since(t0 - 1.0)
    avoided = {st.id for _t, st in history if st.mode == "avoid"}
    nearest_intruder = min(
        np.linalg.norm(np.subtract(st.pos_ned_m[:2], (start + track_offset(st.stamp_s - t0, speed_mps))[:2]))
        - track.radius_m for _t, st in history)
    grid = np.arange(t0, t0 + wall_s(crossing_sim_s), wall_s(SIGMA_S))
    bus_nearest_uav = min(metrics.min_separation(positions_at(history, t)) for t in grid[1:])
    print(f"intruder: {len(avoided)} UAVs avoided, nearest approach {nearest_intruder:.2f} m, "
          f"nearest UAV pair {nearest_uav:.2f} m (UAVs {a}, {b}; by the bus states "
          f"{bus_nearest_uav:.2f} m) (lock-step: {ref.min_intruder_distance.min():.2f} m, "
          f"{ref.min_separation.min():.2f} m)")
    assert avoided  # the intruder came within c of some UAVs ...
    assert nearest_intruder > C0_M  # ... and none let it within c0
    assert nearest_uav > C0_M
    # the same crossing flown by the agents' own step in lock step
    agr = agreement(swarm, history, grid_of(history, wall_s(SIGMA_S), DEFAULT_DELTA_FRACTION), t0,
                    int(crossing_sim_s / SIGMA_S) - 2, [track])
    ref_avoided = agr.reference.avoided()
    print(f"UAVs that avoided: {sorted(avoided)}; in the agents' lock step: {sorted(ref_avoided)}")
    assert ref_avoided and len(avoided ^ ref_avoided) <= 2  # bench_sync_agreement prints it
    swarm.bus.clear_intruder("bird")
    wait_formed(swarm, WIDE_V, what="the wide V re-formed after the intruder")


def track_offset(dt_wall_s: float, speed_mps: float) -> np.ndarray:
    return np.array([0.0, -speed_mps * dt_wall_s * SPEEDUP, 0.0])
