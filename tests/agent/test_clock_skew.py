"""The synchronous step with one agent's clock off (agent.slots, docs/architecture.md).

Three real agents, simvehicles and a router; agent 3 runs on a clock shifted by an injected
offset (agent.cli's test hook: the whole process sees it, as on a host whose clock is off).
A skew well under delta leaves every state in its step and the run synchronous; a skew past
delta makes agent 3 compute before its neighbours' states of the slot exist (late), and its
states reach the others before their slot's instant: the step timing says so.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import pytest

from agent.bus.payloads import FormationSetting, GainsSetting, TopologySetting
from agent.cli import CLOCK_OFFSET_ENV
from agent.maths.shapes import make_shape
from groundstation.step_timing import step_timing
from tests.agent.swarm_harness import Swarm

pytestmark = pytest.mark.e2e

N = 3
IDS = [1, 2, 3]
SPEEDUP = 2.0
SIGMA_S = 0.5  # T = 0.25 s, delta = 0.1 s
FLY_WALL_S = 8.0  # of formation flight, some 30 slots


def fly_with_skew(offset_s: float):
    swarm = Swarm(N, Path(tempfile.mkdtemp(prefix="agent-skew-")), speedup=SPEEDUP, name="skew")
    try:
        swarm.start(agent_env={3: {CLOCK_OFFSET_ENV: repr(offset_s)}})
        swarm.set_origin()
        swarm.publish(TopologySetting(n=N, edges=[(1, 2), (2, 3), (1, 3)], name="complete"))
        swarm.publish(GainsSetting(k1=0.4, k2=0.39, sigma_s=SIGMA_S))
        swarm.publish(FormationSetting(offsets_ned_m=make_shape("line", N, 5.0), shape="line", alt_m=10.0))
        swarm.take_off_and_start()
        t0 = time.time()
        # stats of every agent stamped after some seconds of formation flight
        return swarm.wait_for(
            lambda _, st: all(i in st and st[i].stamp_s > t0 + FLY_WALL_S for i in IDS) and st,
            FLY_WALL_S + 30, "stats after formation flight")
    finally:
        swarm.stop()


def test_a_small_skew_keeps_the_step_synchronous():
    stats = fly_with_skew(0.01)  # 10 ms: NTP on a LAN does better
    timing = step_timing(stats.values())
    assert timing.synchronous, timing.reasons
    assert timing.used_states > 0
    assert stats[3].arrival_min_ms > 0  # agent 3, ahead, gets the others' states late by its clock


def test_a_skew_past_delta_is_seen_and_said():
    stats = fly_with_skew(0.2)  # twice delta: agent 3 steps before the others publish
    timing = step_timing(stats.values())
    assert not timing.synchronous
    assert any(r.startswith("clock skew") for r in timing.reasons), timing.reasons
    assert min(stats[i].arrival_min_ms for i in (1, 2)) < -100.0  # its states: 200 ms early
    late = {link.peer_id: link.late for link in stats[3].links}
    used = {link.peer_id: link.used for link in stats[3].links}
    assert late[1] > used[1] and late[2] > used[2], stats[3].links
