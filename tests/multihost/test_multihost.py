"""One swarm over three hosts: nine UAVs, three per host, each host with its own Zenoh router,
the routers linked to each other over links with latency, and 10 % of the neighbour states
dropped by the agents' link model (the kernel here has no netem to lose packets: see
tests/multihost/hosts.py). The V forms across the hosts; then one host's links are cut: its
UAVs hold their places (they still hear each other through their own router) while the others
fly on without them; the links come back, the host's UAVs rejoin and the nine form the V
again. No two vehicles come within c0 at any time, by the vehicles' own positions.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from agent.bus.payloads import LinksSetting
from agent.maths.shapes import paper_v
from tests.faults.flight import (SLOT_M, SPEEDUP, fly_v, flying, min_separation_since, slot_error_of,
                                 wait_formed, wall_s)
from tests.multihost import hosts as hostlib
from tests.multihost.hosted_swarm import HostedSwarm

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(900)]

HOSTS = 3
PER_HOST = 3
N = HOSTS * PER_HOST
IDS = list(range(1, N + 1))
# neighbours 8 m apart: at 6 m (the fault tests' V) two UAVs came within 2.55 m of each other
# (c0 = 2.5 m) while the nine formed from their row on a loaded machine
V = 2.0 * paper_v()[:N]
DELAY_S = 0.02  # each way, on every router link: 40 ms round trip between hosts
LOSS_P = 0.1
CUT_HOST = 3
CUT_SIM_S = 20.0
# Holding: the cut-off UAVs keep their part of the V (each within SLOT_M of its slot about
# their mean, by their vehicles' positions) and stay near where they were: the V formed
# "still" (under 0.5 m/s) may creep as a whole, which consensus keeps on both sides of the
# cut (0.3 to 2.6 m over the cut in the runs so far), but they fly nowhere.
HOLD_M = 5.0


@pytest.fixture
def hosts():
    why = hostlib.unavailable()
    if why is not None:
        pytest.skip(f"no network namespaces, so no hosts to spread the swarm over: {why}")
    with hostlib.Hosts(HOSTS) as made:
        yield made


def test_a_swarm_over_three_hosts_forms_and_a_cut_off_host_holds_then_rejoins(hosts, tmp_path):
    swarm = HostedSwarm(hosts, tmp_path, per_host=PER_HOST, speedup=SPEEDUP, delay_s=DELAY_S,
                        offsets_ned_m=V)
    try:
        swarm.start()
        t0 = time.time()
        swarm.set_origin()
        took = fly_v(swarm, ids=IDS, offsets=V, spacing_m=2.0, settings=[LinksSetting(loss_p=LOSS_P, seed=7)])
        print(f"\n{N} UAVs on {HOSTS} hosts: V formed in {took * SPEEDUP:.0f} simulated s")
        # every agent used the states of every neighbour on the other hosts, through the routers' links
        stats = swarm.wait_for(lambda _, s: all(i in s and {link.peer_id for link in s[i].links if link.used}
                                                >= {j for j in IDS if swarm.host_of[j] != swarm.host_of[i]}
                                                for i in IDS) and s, 30, "every agent using its other-host neighbours")
        links = [link for i in IDS for link in stats[i].links]
        print(f"neighbour states so far: {sum(l.used for l in links)} used, {sum(l.stale for l in links)} "
              f"stale, {sum(l.dropped for l in links)} dropped by the link model")

        cut_host = hosts[CUT_HOST]
        cut_ids = swarm.ids_on(cut_host)
        others = [i for i in IDS if i not in cut_ids]
        at_cut = {i: swarm.watch.pos[i][1].copy() for i in cut_ids}
        swarm.cut(cut_host)
        cut = time.time()
        swarm.wait_for(lambda st, _: all(st[i].stamp_s > cut and not set(cut_ids) & set(st[i].neighbours)
                                         for i in others), 30, f"the other hosts losing host {CUT_HOST}'s UAVs")
        swarm.wait_for(lambda st, _: time.time() > cut + wall_s(CUT_SIM_S) and flying(st, others),
                       wall_s(CUT_SIM_S) + 30, f"{CUT_SIM_S} simulated s without host {CUT_HOST}")
        # the cut-off UAVs held their places, flown by their agents, their vehicles streaming
        now = np.array([swarm.watch.pos[i][1] for i in cut_ids])
        moved = {i: float(np.linalg.norm(p - at_cut[i])) for i, p in zip(cut_ids, now)}
        slot_error_m = slot_error_of(now, cut_ids, V)
        assert all(time.time() - swarm.watch.last_heard_s(i) < 1.0 for i in cut_ids)
        assert slot_error_m < SLOT_M and all(m < HOLD_M for m in moved.values()), (slot_error_m, moved)
        assert all(swarm.agents[i].poll() is None for i in cut_ids)
        swarm.restore(cut_host)
        restored = time.time()
        swarm.wait_for(lambda st, _: all(i in st and st[i].stamp_s > restored
                                         and set(cut_ids) <= set(st[i].neighbours) | {i} for i in IDS),
                       90, f"host {CUT_HOST}'s UAVs linked to the others again")
        took = wait_formed(swarm, "the V after the cut", since_s=restored, ids=IDS, offsets=V)
        print(f"host {CUT_HOST} cut off for {restored - cut:.1f} wall s (its UAVs moved at most "
              f"{max(moved.values()):.2f} m, their part of the V kept within {slot_error_m:.2f} m): "
              f"rejoined and V formed {took * SPEEDUP:.1f} simulated s after the restore")
        min_separation_since(swarm, t0, "three hosts, one cut off and restored")
        for name, proc in swarm.processes().items():
            assert proc.poll() is None, f"{name} exited with {proc.returncode}"
    finally:
        swarm.stop()
