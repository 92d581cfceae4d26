"""Faults during formation flight of six UAVs (real router, simvehicles and agents).

Each fault is applied to the flying V; afterwards the V must re-form, no two vehicles may
have come within c0 of each other at any time (measured from the vehicles' own position
streams, so also while the bus is down), and every process must be left healthy. Each test
prints its figures (re-form time in simulated seconds, minimum separation).
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from agent.bus.payloads import FormationSetting
from tests.faults.flight import (ALT_M, C0_M, CUT_ID, IDS, SIGMA_S, SLOT_M, SPEEDUP, V, assert_healthy,
                                 flying, gs, min_separation_since, recover, settle, wait_formed, wall_s)

pytestmark = pytest.mark.e2e

WIDER_V = V * (2.0 / 1.5)  # the formation commanded while links are lossy
LOSS_WALL_S = 10.0
CUT_SIM_S = 20.0  # 40 slots of sigma: twenty times what Assumption 1 allows
GROUNDED_SIM_S = 10.0
AT_REST_MPS = 0.05  # at most 0.5 m in GROUNDED_SIM_S, half of SLOT_M


def test_each_agent_killed_and_restarted_in_turn(swarm):
    t0 = time.time()
    reform_sim_s = []
    for group in swarm.groups:  # each agent process: one UAV's, or co-hosted UAVs'
        assert swarm.kill_agent(group[0], signal.SIGKILL) == -signal.SIGKILL
        killed = time.time()
        swarm.start_agent(group[0])
        wait_formed(swarm, f"the V with agent(s) {group} restarted", since_s=killed)
        reform_sim_s.append((time.time() - killed) * SPEEDUP)
    print("V flying again with every UAV", ", ".join(f"{s:.1f}" for s in reform_sim_s),
          f"simulated s after each agent process's SIGKILL (restart included; {swarm.groups})")
    min_separation_since(swarm, t0, "agents killed in turn")
    assert_healthy(swarm)


def test_the_router_restarted_on_the_same_endpoint(swarm):
    t0 = time.time()
    assert swarm.restart_router() == 0  # the old one closed cleanly ("router closed")
    restarted = time.time()
    # States flow again (the test's own bus reconnected too) and every agent hears every other.
    swarm.wait_for(lambda st, _: all(i in st and st[i].stamp_s > restarted
                                     and set(st[i].neighbours) == set(IDS) - {i} for i in IDS),
                   60, "every agent hearing every other through the new router")
    back_s = time.time() - restarted
    took = wait_formed(swarm, "the V after the router restart", since_s=restarted)
    print(f"router restarted: down for {restarted - t0:.1f} wall s; states flowing between all agents "
          f"{back_s:.1f} wall s after it was ready, "
          f"V formed {took * SPEEDUP:.1f} simulated s later")
    min_separation_since(swarm, t0, "router restarted")
    assert_healthy(swarm)


def test_half_the_links_lost_for_ten_seconds_while_the_v_changes(swarm):
    t0 = time.time()
    r = gs(swarm, "links", "set", "--loss", "0.5", "--seed", "11")
    assert r.returncode == 0, r.stderr
    lossy = time.time()
    dropped0 = {i: sum(link.dropped for link in swarm.stats[i].links) for i in IDS}
    used0 = sum(link.used for i in IDS for link in swarm.stats[i].links)
    swarm.publish(FormationSetting(offsets_ned_m=WIDER_V, shape="v", spacing_m=2.0, alt_m=ALT_M))
    # Ten wall seconds under loss, watched: the agents keep flying and count the drops.
    swarm.wait_for(lambda st, s: time.time() > lossy + LOSS_WALL_S and flying(st)
                   and all(sum(link.dropped for link in s[i].links) > dropped0[i] + 10 for i in IDS),
                   LOSS_WALL_S + 30, "ten seconds of 50 % loss")
    stats = dict(swarm.stats)
    dropped = sum(sum(link.dropped for link in stats[i].links) - dropped0[i] for i in IDS)
    used = sum(link.used for i in IDS for link in stats[i].links) - used0
    r = gs(swarm, "links", "clear")
    assert r.returncode == 0, r.stderr
    cleared = time.time()
    print(f"50 % loss: {dropped} of {used + dropped} neighbour states dropped by the link model")
    assert 0.4 < dropped / (used + dropped) < 0.6
    took = wait_formed(swarm, "the wider V after the loss", since_s=cleared, offsets=WIDER_V)
    print(f"50 % loss for {cleared - lossy:.0f} wall s: wider V formed {took * SPEEDUP:.1f} simulated s "
          "after the loss was cleared")
    swarm.publish(FormationSetting(offsets_ned_m=V, shape="v", spacing_m=1.5, alt_m=ALT_M))
    wait_formed(swarm, "the V back")
    min_separation_since(swarm, t0, "50 % loss")
    assert_healthy(swarm)


def test_one_uav_cut_off_from_all_its_neighbours_then_restored(swarm):
    victim, others = CUT_ID, [i for i in IDS if i != CUT_ID]
    t0 = time.time()
    stale0 = sum(link.stale for link in swarm.stats[victim].links)
    swarm.cutter.cut()
    cut = time.time()
    swarm.wait_for(lambda st, _: all(st[i].stamp_s > cut and victim not in st[i].neighbours for i in others), 30, f"every neighbour losing UAV {victim}")
    # Assumption 1 lets a link fail for at most T/2 = 2 slots (1 simulated s) of every
    # interval; this cut lasts CUT_SIM_S. The rest fly on, and so does the cut UAV's agent:
    # its vehicle keeps streaming and keeps its place (no neighbours pull it anywhere).
    swarm.wait_for(lambda st, _: time.time() > cut + wall_s(CUT_SIM_S) and flying(st, others), wall_s(CUT_SIM_S) + 30,
                   f"{CUT_SIM_S} simulated s without UAV {victim}")
    assert time.time() - swarm.watch.last_heard_s(victim) < 1.0
    assert swarm.agents[victim].poll() is None
    swarm.cutter.restore()
    restored = time.time()
    swarm.wait_for(lambda st, _: all(i in st and st[i].stamp_s > restored
                                     and set(st[i].neighbours) == set(IDS) - {i} for i in IDS),
                   60, f"UAV {victim} linked to every neighbour again")
    took = wait_formed(swarm, "the V after the cut", since_s=restored)
    # The cut UAV's own agent saw every neighbour go stale, step after step.
    stats = swarm.wait_for(lambda _, s: s[victim].stamp_s > restored and s, 10, f"stats of UAV {victim}")
    stale = sum(link.stale for link in stats[victim].links) - stale0
    print(f"UAV {victim} counted {stale} stale neighbour states during the cut")
    assert stale > 0.5 * (CUT_SIM_S / SIGMA_S) * (len(IDS) - 1)
    print(f"UAV {victim} cut off for {restored - cut:.1f} wall s ({(restored - cut) * SPEEDUP / SIGMA_S:.0f} slots): "
          f"relinked and V formed {took * SPEEDUP:.1f} simulated s after the restore "
          f"({swarm.cutter.refused} reconnects refused during the cut)")
    min_separation_since(swarm, t0, "one UAV cut off")
    assert_healthy(swarm)


class Collided(AssertionError):
    """Two vehicles came within c0 of each other."""


def test_a_uav_whose_agent_died_is_still_kept_clear_of(swarm):
    victim, mover = 5, 3  # the new formation puts UAV 3 where UAV 5 hovers without its agent
    alive = [i for i in IDS if i != victim]
    moved = V.copy()
    moved[mover - 1] = V[victim - 1]  # back to V later, UAV 3 crosses no one's path
    assert swarm.kill_agent(victim, signal.SIGKILL) == -signal.SIGKILL
    killed = time.time()
    try:
        swarm.publish(FormationSetting(offsets_ned_m=moved, shape="custom", alt_m=ALT_M))
        wait_formed(swarm, f"the others flying the new formation without agent {victim}", since_s=killed,
                    ids=alive, offsets=moved)
        d, a, b, _t, samples = swarm.watch.min_separation_since(killed)
        print(f"agent {victim} dead, formation changed: min separation {d:.2f} m (UAVs {a}, {b}; "
              f"{samples} vehicle samples)")
        if d <= C0_M:
            raise Collided(f"UAVs {a} and {b} came within {d:.2f} m (c0 = {C0_M} m)")
    finally:
        swarm.start_agent(victim)
        swarm.publish(FormationSetting(offsets_ned_m=V, shape="v", spacing_m=1.5, alt_m=ALT_M))
        settle(swarm)


class Dragged(AssertionError):
    """The V moved toward a UAV that stands on the ground."""


def test_a_restarted_vehicle_is_found_again_and_its_uav_rejoins(swarm):
    victim = swarm.solo_id
    others = [i for i in IDS if i != victim]
    # A V formed after large moves can keep a common drift under STILL_MPS for a while (the
    # leader at rest's pull damps it in some 17 simulated s): measured, 0.3 m/s after the
    # test before, which alone moved the V 2.5 m in the watch below. The V must be at rest.
    swarm.wait_for(lambda *_: float(np.linalg.norm(swarm.velocities(IDS), axis=1).max()) < AT_REST_MPS,
                   wall_s(60), f"every UAV slower than {AT_REST_MPS} m/s")
    t0 = time.time()
    try:
        assert swarm.kill_vehicle() == -signal.SIGKILL
        swarm.wait_for(lambda _, s: s[victim].stamp_s > t0 and not s[victim].vehicle_link_up, 30,
                       f"agent {victim} reporting its vehicle link down")
        swarm.start_vehicle()
        booted = time.time()
        # The vehicle boots on the ground, disarmed: the agent finds it again by itself.
        back = swarm.wait_for(lambda st, s: s[victim].stamp_s > booted and s[victim].vehicle_link_up
                              and st[victim].stamp_s > booted and st[victim].healthy
                              and not st[victim].armed and st[victim].pos_ned_m[2] > -1.0 and st,
                              60, f"agent {victim} reconnected to the rebooted vehicle")
        # While it stands there the others keep their V where it was: a UAV on the ground is
        # no formation neighbour. Watched for GROUNDED_SIM_S of the grounded agent's states.
        centre0 = swarm.positions(others).mean(axis=0)
        drift0 = swarm.velocities(others).mean(axis=0)[:2]
        seq0 = back[victim].seq
        swarm.wait_for(lambda st, _: st[victim].seq > seq0 + GROUNDED_SIM_S / SIGMA_S, wall_s(GROUNDED_SIM_S) + 30,
                       f"{GROUNDED_SIM_S} simulated s of UAV {victim} on the ground")
        # Toward it, that is: the V re-balancing without one of its UAVs moves it a little too.
        shift = (swarm.positions(others).mean(axis=0) - centre0)[:2]
        to_ground = np.asarray(swarm.latest[victim].pos_ned_m[:2]) - centre0[:2]
        toward = float(np.dot(shift, to_ground) / np.linalg.norm(to_ground))
        print(f"vehicle {victim} rebooted: the others' centre moved {np.linalg.norm(shift):.1f} m, "
              f"{toward:.1f} m of it toward UAV {victim} while it stood on the ground "
              f"(agent {victim} in mode {swarm.latest[victim].mode!r}); their mean velocity "
              f"{np.round(drift0, 2).tolist()} m/s at the start of it, "
              f"{np.round(swarm.velocities(others).mean(axis=0)[:2], 2).tolist()} m/s at its end")
        if toward >= SLOT_M:
            raise Dragged(f"the V moved {toward:.1f} m toward a UAV standing on the ground")
        # The operator flies it back into the V.
        r = gs(swarm, "takeoff", "--ids", str(victim), "--alt", str(ALT_M))
        assert r.returncode == 0, r.stderr
        swarm.wait_for(lambda st, _: st[victim].armed and abs(st[victim].pos_ned_m[2] + ALT_M) < 0.5
                       and st[victim].mode == "hold", wall_s(60), f"UAV {victim} back at altitude")
        r = gs(swarm, "start", "--ids", str(victim))
        assert r.returncode == 0, r.stderr
        took = wait_formed(swarm, f"the V with UAV {victim} back", since_s=booted)
        print(f"vehicle {victim} restarted: V re-formed {took * SPEEDUP:.1f} simulated s after the start command")
        min_separation_since(swarm, t0, "vehicle restarted")
        assert_healthy(swarm)
    except BaseException:
        recover(swarm, grounded=[victim])  # leave a still V to the tests after this one
        raise
