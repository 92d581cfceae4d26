"""Co-hosted agents end to end: six UAVs' agents in two processes of three (``swarm-agent
--ids``), with a real router, real simvehicles (UAV 6's in a process of its own) and Zenoh.

The swarm flies the fault tests' V (tests/faults/flight.py). Each UAV keeps its bus identity:
its own presence, states and stats under its own id, and it hears its neighbours whether they
share its process or not. Then UAV 6's vehicle is killed (SIGKILL of its simvehicle): its
agent reports the link down and keeps retrying, while the two agents co-hosted with it and
the other process's three fly on in formation, no two vehicles within c0.
"""

from __future__ import annotations

import signal
import time

import pytest

from tests.faults.flight import IDS, SIGMA_S, flying, min_separation_since, start_flying_swarm, wall_s

pytestmark = pytest.mark.e2e

PER_PROCESS = 3
FLY_ON_SIM_S = 15.0  # how long the others are watched flying without UAV 6's vehicle


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    s = start_flying_swarm(tmp_path_factory.mktemp("cohosted"), cut_id=None, alone=(),
                           name="cohosted", agents_per_process=PER_PROCESS)
    try:
        yield s
    finally:
        s.stop()


def test_each_co_hosted_uav_keeps_its_own_identity(swarm):
    assert swarm.groups == [(1, 2, 3), (4, 5, 6)]
    assert len(swarm.agent_processes()) == 2
    assert swarm.bus.present_ids(timeout_s=5.0) == frozenset(IDS)
    t = time.time()
    states, stats = swarm.wait_for(
        lambda st, s: all(i in st and st[i].stamp_s > t and i in s and s[i].stamp_s > t for i in IDS)
        and (st, s), 10, "fresh states and stats of every UAV")
    for i in IDS:
        assert states[i].id == i and stats[i].id == i
        assert stats[i].vehicle_link_up and stats[i].steps > 0
        # the complete graph: it hears the UAVs of its own process and of the other one
        assert set(states[i].neighbours) == set(IDS) - {i}, (i, states[i].neighbours)
        assert {link.peer_id for link in stats[i].links} == set(IDS) - {i}
    assert flying(states)


def test_a_dead_vehicle_is_contained_to_its_uav(swarm):
    victim = swarm.solo_id
    others = [i for i in IDS if i != victim]
    cohosted = [i for i in swarm.group_of(victim) if i != victim]
    assert cohosted == [4, 5]
    process = swarm.agents[victim]
    t0 = time.time()
    assert swarm.kill_vehicle() == -signal.SIGKILL
    swarm.wait_for(lambda _, s: s[victim].stamp_s > t0 and not s[victim].vehicle_link_up, 30,
                   f"agent {victim} reporting its vehicle link down")
    down = time.time()
    seq0 = {i: swarm.latest[i].seq for i in others}
    swarm.wait_for(lambda st, _: time.time() > down + wall_s(FLY_ON_SIM_S) and flying(st, others, since_s=down)
                   and all(st[i].seq > seq0[i] + 0.8 * FLY_ON_SIM_S / SIGMA_S for i in others),
                   wall_s(FLY_ON_SIM_S) + 30, f"the other five flying on for {FLY_ON_SIM_S:g} simulated s")
    assert process.poll() is None, "the co-hosted agents' process ended with one vehicle"
    assert swarm.bus.present_ids(timeout_s=5.0) == frozenset(IDS)  # agent 6 stays, retrying
    stats = swarm.wait_for(lambda _, s: all(s[i].stamp_s > down for i in IDS) and s, 10, "fresh stats")
    assert all(stats[i].vehicle_link_up for i in others) and not stats[victim].vehicle_link_up
    d = min_separation_since(swarm, t0, "UAV 6's vehicle dead")
    print(f"vehicle {victim} killed: UAVs {cohosted} (its process) and {others[:3]} flew on "
          f"{FLY_ON_SIM_S:g} simulated s in formation; min separation {d:.2f} m")
    swarm.start_vehicle()
    booted = time.time()
    swarm.wait_for(lambda st, s: s[victim].stamp_s > booted and s[victim].vehicle_link_up
                   and st[victim].stamp_s > booted and st[victim].healthy, 60,
                   f"agent {victim} reconnected to the rebooted vehicle")
