"""The agent's control step against the full-swarm step, the link model and the route leader."""

import dataclasses

import numpy as np
import pytest

from agent.bus.payloads import (
    AvoidanceSetting,
    FlightSetting,
    FormationSetting,
    GainsSetting,
    LinksSetting,
    OriginSetting,
    RouteSetting,
    TopologySetting,
    UavState,
)
from agent.loop import ControlStep, Obstacle
from agent.maths.algorithm1 import control_step
from agent.maths.avoidance import AvoidanceParams
from agent.maths.limits import clamp_velocity
from agent.maths.links import links_up
from agent.maths.shapes import paper_v
from agent.maths.shield import barrier_constraints
from agent.neighbours import NeighbourTable
from agent.settings import LEADER_WEIGHT, SettingsApplier

N = 11
NOW = 1_000.0  # t_K of the grid every test here runs on: no gains setting, epoch 0
K = 2_000  # NOW / sigma (0.5 s), the step's slot at speedup 1
AT = NOW + 0.2  # when step K is computed: t_K + delta (0.4 x 0.5 s)


def swarm_config(own_id, *extra):
    a = SettingsApplier(own_id)
    for s in (OriginSetting(revision=1, lat_deg=47.0, lon_deg=8.0, alt_m=400.0),
              FormationSetting(revision=2, offsets_ned_m=paper_v(), alt_m=10.0), *extra):
        assert a.offer(s), a.last_rejection
    return a.config


def random_swarm(seed=3):
    rng = np.random.default_rng(seed)
    x = paper_v() * 1.5 + rng.normal(0, 3, (N, 2))
    v = rng.normal(0, 1, (N, 2))
    return x, v


def at_rest(cfg, v_i):
    """With no route the leader is at rest: a pull on this UAV's velocity only."""
    return -cfg.gains.k2 * LEADER_WEIGHT * np.asarray(v_i)


def table_for(own_id, x, v, stamp_s=NOW, slot=K, skip=(), grounded=(), blind=(), table=None, seq=1):
    """Every other UAV flying formation, its state of ``slot`` stamped ``stamp_s``, except
    ``grounded`` ones (disarmed, idle); the agents of ``blind`` ones have lost their vehicle."""
    t = table or NeighbourTable(own_id)
    for j in range(1, N + 1):
        if j in skip or j == own_id:
            continue
        flying = j not in grounded
        t.offer(j, UavState(id=j, seq=seq, stamp_s=stamp_s, slot=slot, pos_ned_m=[*x[j - 1], -10.0],
                            vel_ned_mps=[*v[j - 1], 0.0], armed=flying,
                            mode="formation" if flying else "idle", healthy=j not in blind))
    return t


@pytest.mark.parametrize("own_id", [1, 4, 11])
def test_local_step_equals_row_of_full_swarm_step(own_id):
    cfg = swarm_config(own_id)
    x, v = random_swarm()
    full = control_step(x, v, cfg.offsets_m, cfg.w, None, None, cfg.gains, cfg.avoidance, None,
                        cfg.sigma_s, np.random.default_rng(0))
    step = ControlStep(own_id)
    out = step.step(cfg, K, AT, [*x[own_id - 1], -10.0], [*v[own_id - 1], 0.0],
                    table_for(own_id, x, v, stamp_s=NOW))
    assert np.allclose(out.u, full.u[own_id - 1] + at_rest(cfg, v[own_id - 1]))
    assert not out.avoid
    assert set(out.neighbours) == set(np.flatnonzero(cfg.w[own_id - 1]) + 1)
    assert out.alt_m == pytest.approx(410.0) and out.vel_ned_mps[2] == 0.0
    # the clamp: the step's change of velocity never exceeds a_max * sigma
    dv = out.vel_ned_mps[:2] - v[own_id - 1]
    assert np.linalg.norm(dv) <= cfg.limits.max_accel_mps2 * cfg.sigma_s + 1e-9


def test_only_the_slots_own_states_go_into_the_consensus():
    # The paper's step k uses x_j(k): a neighbour whose slot-K state is not in by t_K + delta
    # is absent (late), never stood in for by its state of slot K-1 moved on.
    cfg = swarm_config(4)
    x, v = random_swarm()
    table = table_for(4, x, v, stamp_s=NOW - 0.5, slot=K - 1)
    table_for(4, x, v, skip=(6,), table=table, seq=2)  # UAV 6's slot-K state is late
    step = ControlStep(4)
    out = step.step(cfg, K, AT, [*x[3], -10.0], [*v[3], 0.0], table)
    linked = set(np.flatnonzero(cfg.w[3]) + 1)
    assert 6 in linked and set(out.neighbours) == linked - {6}
    assert step.counters.link(6).late == 1 and step.counters.link(6).used == 0
    w = cfg.w.copy()
    w[3, 5] = w[5, 3] = 0.0  # the same step over the topology without the 4-6 link
    full = control_step(x, v, cfg.offsets_m, w, None, None, cfg.gains, cfg.avoidance, None,
                        cfg.sigma_s, np.random.default_rng(0))
    assert np.allclose(out.u, full.u[3] + at_rest(cfg, v[3]))
    assert all(age == pytest.approx(AT - NOW) for age in step.neighbour_age_s._values)


def test_a_sensed_uav_of_another_slot_is_moved_on_to_t_k_and_counted():
    cfg = swarm_config(1)
    x, v = random_swarm()
    v[:] = 0.0
    x[4] = x[0] + [3.0, 0.0]  # UAV 5, no link to UAV 1, 3 m north, coming at 4 m/s...
    v[4] = [-4.0, 0.0]
    table = table_for(1, x, v, stamp_s=NOW - 0.5, slot=K - 1)  # ...as of slot K-1
    table_for(1, x, v, skip=(5,), table=table, seq=2)
    step = ControlStep(1)
    out = step.step(cfg, K, AT, [*x[0], -10.0], [0.0, 0.0, 0.0], table)
    assert out.avoid  # sensed at 3 - 4 x 0.5 = 1 m, inside c0
    assert step.counters.other_slot_states == 1


def test_stale_neighbour_counts_as_broken_link():
    cfg = swarm_config(1)
    x, v = random_swarm()
    step = ControlStep(1, speedup=2.0)
    period = cfg.sigma_s / 2.0
    k = 4_000  # t_k = NOW at speedup 2
    table = table_for(1, x, v, stamp_s=NOW - 4 * period, slot=k - 4)  # older than 3 periods
    out = step.step(cfg, k, NOW + 0.4 * period, [*x[0], -10.0], [*v[0], 0.0], table)
    assert out.neighbours == ()
    assert step.counters.link(2).stale == 1 and step.counters.link(3).stale == 1
    assert step.counters.link(2).late == 0
    assert np.allclose(out.u, at_rest(cfg, v[0]))  # no neighbour: only the leader at rest


def test_a_grounded_neighbour_is_left_out_of_the_consensus():
    # A rebooted vehicle on the ground (disarmed, idle) must not pull the swarm down to it.
    cfg = swarm_config(1)
    x, v = random_swarm()
    flying = ControlStep(1).step(cfg, K, AT, [*x[0], -10.0], [*v[0], 0.0], table_for(1, x, v))
    assert set(flying.neighbours) == {2, 3}
    out = ControlStep(1).step(cfg, K, AT, [*x[0], -10.0], [*v[0], 0.0], table_for(1, x, v, grounded=(2,)))
    assert out.neighbours == (3,)
    assert not np.allclose(out.u, flying.u)


def test_a_neighbour_whose_agent_lost_its_vehicle_is_left_out_of_the_consensus():
    # Its position is the last one before the link went, or a rebooted vehicle's on the ground.
    cfg = swarm_config(1)
    x, v = random_swarm()
    out = ControlStep(1).step(cfg, K, AT, [*x[0], -10.0], [*v[0], 0.0], table_for(1, x, v, blind=(2,)))
    assert out.neighbours == (3,)
    without = ControlStep(1).step(cfg, K, AT, [*x[0], -10.0], [*v[0], 0.0], table_for(1, x, v, skip=(2,)))
    assert np.allclose(out.u, without.u)


def test_a_disarmed_uav_on_the_ground_is_not_sensed():
    # Right under a 2-D V it would look like a UAV in the way (inside c0) and push its neighbours.
    cfg = swarm_config(1)
    x, v = random_swarm()
    v[:] = 0.0
    x[4] = x[0] + [0.5, 0.0]  # UAV 5, no link to UAV 1, under it on the ground
    crowded = ControlStep(1).step(cfg, K, AT, [*x[0], -10.0], [*v[0], 0.0], table_for(1, x, v))
    assert crowded.avoid
    grounded = ControlStep(1).step(cfg, K, AT, [*x[0], -10.0], [*v[0], 0.0],
                                   table_for(1, x, v, grounded=(5,)))
    assert not grounded.avoid


def test_without_a_route_the_swarm_does_not_drift():
    # (12) alone keeps a common velocity for ever; the leader at rest brakes it.
    cfg = swarm_config(1)
    x = cfg.offsets_m + [20.0, -5.0]
    v = np.tile([1.0, 0.5], (N, 1))  # formed, all drifting together
    out = ControlStep(1).step(cfg, K, AT, [*x[0], -10.0], [*v[0], 0.0], table_for(1, x, v, stamp_s=NOW))
    assert np.dot(out.u, v[0]) < 0 and np.allclose(out.u, at_rest(cfg, v[0]))


def test_link_loss_follows_the_shared_link_model_at_both_ends():
    links = LinksSetting(revision=500 * 10**9, loss_p=0.3, seed=11)
    complete = TopologySetting(revision=3, n=N, edges=[(a, b) for a in range(1, N + 1)
                                                      for b in range(a + 1, N + 1)])
    cfgs = {i: swarm_config(i, complete, links) for i in (2, 7)}
    x, v = random_swarm()
    steps = {i: ControlStep(i, speedup=4.0) for i in cfgs}
    agree = 0
    period = cfgs[2].sigma_s / 4.0
    for k in range(8_000, 8_200):  # t_k = NOW + ... at speedup 4
        t_k = k * period
        outs = {i: steps[i].step(cfgs[i], k, t_k + 0.4 * period, [*x[i - 1], -10.0], [*v[i - 1], 0.0],
                                 table_for(i, x, v, stamp_s=t_k, slot=k)) for i in cfgs}
        slot = steps[2].link_slot(cfgs[2], t_k + 0.5 * period)
        expect = bool(links_up(cfgs[2].links, [2], [7], slot)[0])
        assert (7 in outs[2].neighbours) == expect
        assert (2 in outs[7].neighbours) == expect  # the other end agrees: W(t) symmetric
        agree += expect
    c = steps[2].counters.link_totals()
    assert c.total == 200 * (N - 1) and c.stale == 0
    assert 0.25 < c.dropped / c.total < 0.35  # seeded: about the configured 30 %
    assert 0.6 < agree / 200 < 0.8


def test_range_limit_counts_out_of_range():
    cfg = swarm_config(1, LinksSetting(revision=5, range_m=3.0))
    x, v = random_swarm()
    x[1] = x[0] + [1.0, 1.0]    # UAV 2 within range
    x[2] = x[0] + [30.0, 0.0]   # UAV 3 far away
    step = ControlStep(1)
    out = step.step(cfg, K, AT, [*x[0], -10.0], [*v[0], 0.0], table_for(1, x, v))
    assert out.neighbours == (2,)
    assert step.counters.link(3).out_of_range == 1


def test_intruder_switches_to_avoidance_and_back_with_hysteresis():
    av = AvoidanceSetting(revision=4, c_m=8.0, c0_m=1.5, accel_mps2=3.0, phi_a=0.6, phi_p=0.3,
                          phi_n=0.1, hysteresis_m=2.0, sense_radius_m=20.0, body_radius_m=0.5,
                          sensing_range_m=30.0)
    cfg = swarm_config(1, av)
    x, v = random_swarm()
    step = ControlStep(1)
    pos = np.array([*x[0], -10.0])
    table = table_for(1, x, v)

    def at(dist, stamp=NOW):
        return [Obstacle(pos + [dist, 0.0, 0.0], np.zeros(3), 0.0, stamp)]

    assert not step.step(cfg, K, AT, pos, [*v[0], 0], table, at(40.0)).avoid   # beyond sensing
    out = step.step(cfg, K, AT, pos, [*v[0], 0], table, at(7.0))
    assert out.avoid and out.u[0] < 0.0  # pushed away from an obstacle to its north
    assert step.step(cfg, K, AT, pos, [*v[0], 0], table, at(9.0)).avoid       # inside c + hysteresis
    assert not step.step(cfg, K, AT, pos, [*v[0], 0], table, at(10.5)).avoid  # out of it
    # an old track is extrapolated along its velocity: it moved 5 m/s x 2 s away
    moving = [Obstacle(pos + [7.0, 0, 0], np.array([5.0, 0, 0]), 0.0, NOW - 2.0)]
    assert not step.step(cfg, K, AT, pos, [*v[0], 0], table, moving).avoid


def test_route_leader_pulls_the_formation_and_pause_freezes_it():
    route = RouteSetting(revision=int(NOW * 1e9), waypoints_ned_m=[[0, 0], [1000, 0]], speed_mps=4.0)
    cfg = swarm_config(1, route)
    x = paper_v().copy()  # exactly in formation, at rest, leader at the origin at t=route start
    v = np.zeros((N, 2))
    step = ControlStep(1, speedup=2.0)
    k = 4_040  # t_k = NOW + 10 s at speedup 2 (T = 0.25 s)
    table = table_for(1, x, v, stamp_s=NOW + 10.0, slot=k)
    out = step.step(cfg, k, NOW + 10.1, [*x[0], -10.0], [0, 0, 0], table)
    # leader 10 s x 2 (speedup) x 4 m/s = 80 m north: the UAV accelerates north
    lp, lv = step.leader(cfg, NOW + 10.0)
    assert np.allclose(lp, [80.0, 0.0]) and np.allclose(lv, [4.0, 0.0])
    assert out.vel_ned_mps[0] > 0.0 and abs(out.vel_ned_mps[1]) < 1e-9
    paused = swarm_config(1, route, FlightSetting(revision=int((NOW + 5.0) * 1e9), action="pause"))
    lp, lv = step.leader(paused, NOW + 10.0)
    assert np.allclose(lp, [40.0, 0.0]) and np.allclose(lv, 0.0)


def test_gains_and_period():
    cfg = swarm_config(1, GainsSetting(revision=9, k1=0.4, k2=0.39, sigma_s=0.25))
    assert ControlStep(1, speedup=2.5).period_s(cfg) == pytest.approx(0.1)


def test_a_uav_gone_silent_is_kept_clear_of_where_it_was():
    # Its agent died: its autopilot holds where it was, and the others must still see it there.
    cfg = swarm_config(1)
    x, v = random_swarm()
    v[:] = 0.0
    x[4] = x[0] + [1.0, 0.0]  # UAV 5, no link to UAV 1
    table = table_for(1, x, v, stamp_s=NOW - 10.0, slot=K - 20)
    table_for(1, x, v, skip=(5,), table=table, seq=2)  # everyone else speaks, UAV 5 does not
    out = ControlStep(1).step(cfg, K, AT, [*x[0], -10.0], [0.0, 0.0, 0.0], table)
    assert out.avoid and out.u[0] < 0.0  # pushed away from UAV 5, to its north


def test_a_uav_that_hears_none_of_its_neighbours_brakes_to_a_hold():
    # A link cut (every neighbour's state stale), no route: it stops rather than coast on.
    cfg = swarm_config(1)
    x, v = random_swarm()
    v[0] = [1.0, 0.0]
    table = table_for(1, x, v, stamp_s=NOW - 10.0, slot=K - 20)
    out = ControlStep(1).step(cfg, K, AT, [*x[0], -10.0], [*v[0], 0.0], table)
    braked = v[0] - out.vel_ned_mps[:2]
    assert np.allclose(out.vel_ned_mps[:2], [max(0.0, 1.0 - cfg.limits.max_accel_mps2 * cfg.sigma_s), 0.0])
    assert braked[0] > 0


def avoidance_setting(**changes):
    """The default avoidance setting (AvoidanceParams' values), with ``changes``."""
    defaults = dataclasses.asdict(AvoidanceParams())
    body = {f.name: defaults[f.name] for f in dataclasses.fields(AvoidanceSetting) if f.name in defaults}
    return AvoidanceSetting(revision=4, **{**body, **changes})


def test_the_shield_holds_off_a_uav_closing_fast_and_off_flies_17_as_it_is():
    x, v = random_swarm()
    v[:] = 0.0
    v[0] = [1.0, 0.0]  # UAV 1 north at 1 m/s...
    x[4] = x[0] + [2.0, 0.0]  # ...at UAV 5 (no link to it), 2 m north, coming south at 3 m/s
    v[4] = [-3.0, 0.0]
    cfgs = {"on": swarm_config(1), "off": swarm_config(1, avoidance_setting(shield=False))}
    assert cfgs["on"].shield is not None and cfgs["off"].shield is None
    steps = {k: ControlStep(1) for k in cfgs}
    outs = {k: steps[k].step(cfgs[k], K, AT, [*x[0], -10.0], [*v[0], 0.0], table_for(1, x, v))
            for k in cfgs}
    off, on = outs["off"], outs["on"]
    assert off.avoid and on.avoid
    # off: (17)'s command as it is, within the limits
    cfg = cfgs["off"]
    expect = clamp_velocity(v[:1], v[:1] + cfg.sigma_s * off.u, cfg.sigma_s, cfg.limits, x[:1])[0]
    assert np.allclose(off.vel_ned_mps[:2], expect) and not off.shielded
    assert steps["off"].counters.shield_interventions == 0
    # on: changed, and UAV 1's share of the barrier (predicted delta ahead) holds
    assert on.shielded and steps["on"].counters.shield_interventions == 1
    cfg = cfgs["on"]
    params = dataclasses.replace(cfg.shield, latency_s=cfg.step_delay_fraction * cfg.sigma_s)
    none = np.zeros((0, 2))
    cons = barrier_constraints(x, v, none, none, np.zeros(0), params, cfg.limits, cfg.sigma_s,
                               step_mps=cfg.limits.max_accel_mps2 * cfg.sigma_s)
    w = np.tile(on.vel_ned_mps[:2], (N, 1))
    own = cons.owner == 0
    assert own.any()
    slack = np.sum(cons.normal[own] * w[0], axis=1) - cons.bound[own]
    assert on.shield_infeasible or (slack >= -1e-9).all()
    assert on.vel_ned_mps[0] < off.vel_ned_mps[0]  # it brakes harder than (17) alone


def test_an_added_link_delay_serves_the_states_of_that_many_slots_back():
    # delay 0.5 s = one period of sigma 0.5 s: step K uses the neighbours' states of slot K-1
    cfg = swarm_config(1, LinksSetting(revision=5, delay_s=0.5))
    x, v = random_swarm()
    table = table_for(1, x, v, stamp_s=NOW - 0.5, slot=K - 1)
    step = ControlStep(1)
    out = step.step(cfg, K, AT, [*x[0], -10.0], [*v[0], 0.0], table)
    assert step.delay_slots(cfg) == 1 and set(out.neighbours) == {2, 3}
    later = table_for(1, x, v, table=NeighbourTable(1))  # only slot K's states: not yet due
    step = ControlStep(1)
    assert step.step(cfg, K, AT, [*x[0], -10.0], [*v[0], 0.0], later).neighbours == ()
    assert step.counters.link(2).late == 1
