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
every control step; what remains is the phase between agents, GPS noise and the odd avoidance
step the noisy (17) takes when two UAVs are predicted to come close.
"""

from __future__ import annotations

import asyncio
import json
import signal
import time

import numpy as np
import pytest

from agent.bus.payloads import (FlightSetting, FormationSetting, GainsSetting, IntruderTrack,
                                LinksSetting, TopologySetting)
from agent.maths import metrics
from agent.maths.algorithm1 import Gains
from agent.maths.avoidance import AvoidanceParams
from agent.maths.shapes import paper_v
from agent.settings import DEFAULT_LIMITS
from groundstation.sim import SimConfig, run_lockstep
from tests.agent.swarm_harness import Swarm

pytestmark = pytest.mark.e2e

N = 11
IDS = list(range(1, N + 1))
SPEEDUP = 2.0
SIGMA_S = 0.5
ALT_M = 10.0
PAPER_K = (0.4, 0.39)
GENTLE_K = (0.04, 0.12)  # exact spectral radius 0.67 on the complete graph; no UAV saturates
FORMED_M = 0.3  # formation error (spread of x_i - f_i about its mean) counted as formed
LOCKSTEP_TOLERANCE_M = 1.0
MAX_LAG_PERIODS = 3
C0_M = AvoidanceParams().c0_m  # the agents' internal safe distance (default avoidance setting)
COMPLETE = [(a, b) for a in IDS for b in range(a + 1, N + 1)]
V = paper_v()
WIDE_V = 1.5 * V


def wall_s(sim_s: float) -> float:
    return sim_s / SPEEDUP


def formation_error(swarm, offsets, ids=IDS) -> float:
    return metrics.formation_error(swarm.positions(ids), offsets[np.array(ids) - 1])


def wait_formed(swarm, offsets, timeout_sim_s=120.0, ids=IDS, what="the formation"):
    def formed(st, _):
        if not all(i in st and st[i].mode in ("formation", "avoid") and st[i].healthy for i in ids):
            return False
        return formation_error(swarm, offsets, ids) < FORMED_M

    swarm.wait_for(formed, wall_s(timeout_sim_s), what)


def wait_running(swarm, setting, ids=IDS):
    """Until every agent in ``ids`` reports running ``setting`` (UavState.revisions)."""
    swarm.wait_for(lambda st, _: all(i in st and st[i].revisions.get(setting.KIND) == setting.revision
                                     for i in ids), 30, f"agents running {setting.KIND}")


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    s = Swarm(N, tmp_path_factory.mktemp("swarm11"), speedup=SPEEDUP)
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
    """Each UAV's newest published position at or before wall time ``t_wall``."""
    out = {}
    for _t, st in history:
        if st.stamp_s <= t_wall:
            out[st.id] = st.pos_ned_m[:2]
    return np.array([out[i] for i in ids])


def test_eleven_uavs_form_the_v_like_the_lockstep_simulator(swarm):
    gentle = GainsSetting(k1=GENTLE_K[0], k2=GENTLE_K[1], sigma_s=SIGMA_S)
    swarm.publish(gentle)
    wait_running(swarm, gentle)
    wait_formed(swarm, WIDE_V, what="the wide V settled")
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

    def gaps_with_lag(d):  # the reference delayed by d control periods
        ref_k = ref.positions[np.clip(np.arange(steps + 1) - d, 0, steps)]
        return np.linalg.norm(agent - ref_k, axis=2)

    lag = min(range(MAX_LAG_PERIODS + 1), key=lambda d: gaps_with_lag(d).max())
    gaps = gaps_with_lag(lag)
    print(f"lock-step agreement with a lag of {lag} control periods: max {gaps.max():.2f} m "
          f"(UAV {gaps.max(axis=0).argmax() + 1}, step {gaps.max(axis=1).argmax()}), "
          f"mean {gaps.mean():.2f} m; without lag max {gaps_with_lag(0).max():.2f} m")
    assert ref.formation_error[0] > 3.0 and ref.formation_error[-1] < FORMED_M
    assert gaps.max() < LOCKSTEP_TOLERANCE_M
    wait_formed(swarm, V, what="the V formed")
