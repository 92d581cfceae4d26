"""Algorithm 1: switching with hysteresis, and one step that agents and the simulator share."""

import numpy as np
import pytest

from agent.maths.algorithm1 import Gains, Obstacles, control_step, select_avoid
from agent.maths.avoidance import AvoidanceParams
from agent.maths.formation import formation_input
from agent.maths.limits import VehicleLimits
from agent.maths.shapes import make_shape
from agent.maths.topology import make_topology


def test_hysteresis_enters_below_c_and_leaves_beyond_c_plus_h():
    dist = np.array([12.0, 9.9, 10.5, 11.9, 12.1, 10.5])
    avoid = np.zeros(1, bool)
    seen = []
    for d in dist:
        avoid = select_avoid(avoid, np.array([d]), 10.0, 2.0)
        seen.append(bool(avoid[0]))
    assert seen == [False, True, True, True, False, False]


def test_hysteresis_stops_chatter_at_distance_c():
    # an obstacle hovering around c with 0.5 m of jitter
    d = 10.0 + 0.5 * np.sin(np.arange(200) * 1.3)
    def switches(h):
        avoid, prev, n = np.zeros(1, bool), False, 0
        for dist in d:
            avoid = select_avoid(avoid, np.array([dist]), 10.0, h)
            n += bool(avoid[0]) != prev
            prev = bool(avoid[0])
        return n
    assert switches(0.0) > 50
    assert switches(2.0) == 1


def swarm(n=40, seed=0):
    rng = np.random.default_rng(seed)
    f = make_shape("grid", n, 4.0)
    x = f + rng.normal(0, 1.5, size=f.shape)
    v = rng.uniform(-2, 2, size=f.shape)
    w = make_topology("knn", n, positions=f, k=4)
    obstacles = Obstacles(np.array([[0.0, 3.0]]), np.array([[0.0, -4.0]]), np.array([1.0]))
    return rng, f, x, v, w, obstacles


def test_row_zero_of_a_local_call_equals_the_full_swarm_call():
    rng, f, x, v, w, obstacles = swarm()
    params = AvoidanceParams(c_m=8.0, c0_m=2.5, sense_radius_m=9.0)
    limits = VehicleLimits(max_speed_mps=5.0, max_accel_mps2=3.0)
    noise = rng.standard_normal(x.shape)
    prev = rng.uniform(size=len(x)) < 0.2
    full = control_step(x, v, f, w, prev, obstacles, Gains(0.3, 0.4), params, limits, 0.5, None, noise=noise)
    assert full.avoid.any() and not full.avoid.all()
    for i in range(len(x)):
        # what agent i knows: its neighbours, and every UAV within its sensing radius
        near = np.flatnonzero(np.linalg.norm(x - x[i], axis=1) <= params.sense_radius_m)
        others = np.union1d(np.flatnonzero(w[i]), near)
        rows = np.concatenate([[i], others[others != i]])
        star = np.zeros((len(rows), len(rows)))
        star[0, 1:] = w[i, rows[1:]]
        star[1:, 0] = w[rows[1:], i]
        local = control_step(x[rows], v[rows], f[rows], star, prev[rows], obstacles, Gains(0.3, 0.4),
                             params, limits, 0.5, None, noise=noise[rows])
        assert local.avoid[0] == full.avoid[i]
        assert np.allclose(local.v_cmd[0], full.v_cmd[i], atol=1e-12), i


def test_formation_only_where_no_obstacle_is_near_and_limits_apply():
    rng, f, x, v, w, obstacles = swarm(seed=3)
    params = AvoidanceParams(c_m=6.0, c0_m=0.5, lookahead_s=0.0)
    res = control_step(x, v, f, w, None, obstacles, Gains(0.3, 0.4), params, None, 0.5, rng)
    formation = formation_input(x, v, f, w, 0.3, 0.4)
    calm = ~res.avoid
    assert calm.any() and res.avoid.any()
    assert np.allclose(res.u[calm], formation[calm])
    assert np.all(res.obstacle_dist_m[res.avoid & ~res.crowded] < 6.0)
    assert np.all(np.linalg.norm(res.u[res.avoid], axis=1) <= params.accel_mps2 + 1e-9)
    limited = control_step(x, v, f, w, None, obstacles, Gains(0.3, 0.4), params,
                           VehicleLimits(max_speed_mps=2.0, max_accel_mps2=1.0), 0.5, rng)
    assert np.all(np.linalg.norm(limited.v_cmd, axis=1) <= 2.0 + 1e-9)
    assert np.all(np.linalg.norm(limited.v_cmd - v, axis=1) <= 0.5 * 1.0 + 1e-9 + np.maximum(
        np.linalg.norm(v, axis=1) - 2.0, 0))


def test_uavs_about_to_collide_switch_to_avoidance_and_are_pushed_apart():
    f = np.array([[0.0, 0.0], [0.0, 10.0]])
    w = make_topology("complete", 2)
    # their slots are 10 m apart, but they fly at each other at 3 m/s each, 6 m apart
    x = np.array([[0.0, 2.0], [0.0, 8.0]])
    v = np.array([[0.0, 3.0], [0.0, -3.0]])
    params = AvoidanceParams(c0_m=2.5, lookahead_s=2.0, phi_a=1.0, phi_p=0.0, phi_n=0.0)
    res = control_step(x, v, f, w, None, None, Gains(0.2, 0.5), params, None, 0.5, None)
    assert res.crowded.all() and res.avoid.all()
    assert res.u[0, 1] < 0 < res.u[1, 1]  # both brake
    # without avoidance the formation controller alone would not separate them at once
    plain = control_step(x, v, f, w, None, None, Gains(0.2, 0.5), None, None, 0.5, None)
    assert not plain.avoid.any()


def test_gains_must_be_numbers():
    with pytest.raises(ValueError):
        Gains(float("inf"), 0.3)
