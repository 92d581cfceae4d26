"""The avoidance controller (17): projection term, escape direction, scaling, parameters."""

import math

import numpy as np
import pytest

from agent.errors import AgentError
from agent.maths.avoidance import (AvoidanceParams, avoidance_input, escape_direction,
                                   projection_term_2d, projection_term_3d)
from agent.maths.vectors import cap_length, unit

ONE = np.array([0])


def proj2(points, body=0.5):
    x = np.vstack([[0.0, 0.0], points])
    n = len(x) - 1
    return projection_term_2d(x, np.zeros(n, int), np.arange(1, n + 1), body)[0]


def test_projection_one_neighbour_points_at_it_with_cos_of_the_half_angle():
    # a neighbour 10 m east (radius 0.5) shades [90 - a, 90 + a] degrees, a = asin(0.05)
    a = math.asin(0.05)
    assert np.allclose(proj2([[0.0, 10.0]]), [0.0, math.cos(a)])


def test_projection_two_overlapping_shadows_use_only_the_outer_edges():
    # shadows [-30, 30] and [0, 53.13] degrees (from north): union edges at -30 and 53.13
    got = proj2([[1.0, 0.0], [1.0, 0.5]])
    edges = np.radians([-30.0, math.degrees(math.atan2(0.5, 1.0)) * 2])
    expected = np.mean([[math.cos(e), math.sin(e)] for e in edges], axis=0)
    assert np.allclose(got, expected)


def test_projection_symmetric_neighbours_cancel_and_full_surround_is_zero():
    assert np.allclose(proj2([[0.0, 5.0], [0.0, -5.0]]), 0.0, atol=1e-12)
    ring = [[math.cos(t), math.sin(t)] for t in np.linspace(0, 2 * math.pi, 12, endpoint=False)]
    assert np.allclose(proj2(ring, body=0.5), 0.0)  # 12 shadows of 60 degrees cover the circle
    assert np.allclose(proj2(np.zeros((0, 2))), 0.0)


def test_projection_across_the_seam_behind():
    # two shadows straddling south (+-180 degrees) merge into one interval
    got = proj2([[-2.0, 0.3], [-2.0, -0.3]], body=0.5)
    half = math.asin(0.5 / math.hypot(2.0, 0.3))
    centre = math.atan2(0.3, -2.0)
    edges = [centre - half, -(centre - half)]  # the outer edges, 157 and 203 degrees
    expected = np.mean([[math.cos(e), math.sin(e)] for e in edges], axis=0)
    assert np.allclose(got, expected)
    assert got[0] < 0  # points at the group behind


def brute_force_3d(points, body, samples=20000):
    """Sample each cap's boundary circle, keep the points outside every other cap."""
    c = np.asarray(points, float)
    d = np.linalg.norm(c, axis=1)
    axis = c / d[:, None]
    alpha = np.arcsin(np.minimum(1.0, body / d))
    total, length = np.zeros(3), 0.0
    phi = np.linspace(0, 2 * math.pi, samples, endpoint=False)
    for k in range(len(c)):
        helper = np.array([0.0, 0.0, 1.0]) if abs(axis[k, 2]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = unit(np.cross(axis[k], helper))
        e2 = np.cross(axis[k], e1)
        pts = math.cos(alpha[k]) * axis[k] + math.sin(alpha[k]) * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
        inside = np.zeros(samples, bool)
        for m in range(len(c)):
            if m != k:
                inside |= pts @ axis[m] > math.cos(alpha[m])
        dl = math.sin(alpha[k]) * 2 * math.pi / samples
        total += pts[~inside].sum(axis=0) * dl
        length += (~inside).sum() * dl
    return total / length if length else total


def proj3(points, body):
    x = np.vstack([[0.0, 0.0, 0.0], points])
    n = len(x) - 1
    return projection_term_3d(x, np.zeros(n, int), np.arange(1, n + 1), body)[0]


def test_projection_3d_single_cap_is_exact():
    a = math.asin(0.1)
    assert np.allclose(proj3([[0.0, 0.0, 5.0]], 0.5), [0.0, 0.0, math.cos(a)], atol=1e-12)


def test_projection_3d_is_exact_to_sampling_accuracy():
    """The closed-form 3-D term agrees with brute-force sampling of the shadow boundaries
    (20000 points per cap) to 2e-4, the sampling's own resolution: it is exact to rounding."""
    rng = np.random.default_rng(4)
    for trial in range(4):
        pts = rng.uniform(-2, 2, size=(6, 3))
        got = proj3(pts, 0.8)
        ref = brute_force_3d(pts, 0.8)
        assert np.linalg.norm(got - ref) < 2e-4, (trial, got, ref)


def test_projection_3d_fully_surrounded_is_zero():
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    assert np.allclose(proj3(dirs * 1.0, 0.99), 0.0)


def fly_one_uav(direction_rule, steps=40, sigma=0.25, accel=4.0, c_m=12.0, max_speed=3.0):
    """One UAV hovering on an obstacle's path 15 m ahead of it; the obstacle does 5 m/s, the
    UAV at most 3 m/s. The rule steers it while the obstacle is within c. Returns the closest
    approach, between samples included (the motion is linear over a step)."""
    x = np.array([[0.0, 0.0]])
    v = np.zeros((1, 2))
    obs, obs_v = np.array([-15.0, 0.0]), np.array([5.0, 0.0])
    closest = np.inf
    for t in range(steps):
        o = obs + obs_v * t * sigma
        rel, rel_v = x[0] - o, v[0] - obs_v
        s = float(np.clip(-(rel @ rel_v) / max(rel_v @ rel_v, 1e-12), 0.0, sigma))
        closest = min(closest, float(np.linalg.norm(rel + rel_v * s)))
        u = accel * direction_rule(x, v, o, obs_v) if np.linalg.norm(rel) < c_m else np.zeros((1, 2))
        x, v = x + sigma * v, cap_length(v + sigma * u, max_speed)
    return closest


def test_escape_direction_keeps_a_uav_clear_where_the_literal_reading_does_not():
    # the literal "-a v_obs" pushes the UAV back along the obstacle's heading, into it; even
    # the opposite sign only flees ahead, which a slower vehicle cannot; the chosen direction
    # leaves the obstacle's path sideways
    literal = fly_one_uav(lambda x, v, o, ov: -unit(ov)[None, :])
    flee_ahead = fly_one_uav(lambda x, v, o, ov: unit(ov)[None, :])
    ours = fly_one_uav(lambda x, v, o, ov: escape_direction(x, o[None], ov[None], 0.0, 12.0, v))
    assert literal < 0.5 and flee_ahead < 0.5
    assert ours > 3.0


def test_escape_direction_never_points_towards_the_obstacle():
    rng = np.random.default_rng(1)
    x = rng.uniform(-10, 10, size=(500, 2))
    v = rng.uniform(-3, 3, size=(500, 2))
    obs, obs_v = np.array([[0.5, -0.2]]), np.array([[3.0, 1.0]])
    d = escape_direction(x, obs, obs_v, 1.0, 20.0, v)
    assert np.all(np.sum(d * (x - obs), axis=1) >= -1e-9)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)


def test_avoidance_input_never_exceeds_the_acceleration_limit_and_repels_close_uavs():
    rng = np.random.default_rng(0)
    params = AvoidanceParams(c_m=10.0, c0_m=3.0, accel_mps2=2.5)
    x = rng.uniform(-8, 8, size=(30, 2))
    v = rng.uniform(-2, 2, size=(30, 2))
    w = (rng.uniform(size=(30, 30)) < 0.2).astype(float)
    w = np.triu(w, 1) + np.triu(w, 1).T
    u = avoidance_input(x, v, w, np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]]), 1.0, params, rng)
    assert np.all(np.linalg.norm(u, axis=1) <= 2.5 + 1e-9)
    # two UAVs alone, 1 m apart and at rest: each is pushed straight away from the other
    pair = np.array([[0.0, 0.0], [1.0, 0.0]])
    u = avoidance_input(pair, np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((0, 2)), np.zeros((0, 2)),
                        np.zeros(0), AvoidanceParams(phi_a=0.5, phi_p=0.5, phi_n=0.0), None)
    assert u[0, 0] < 0 and u[1, 0] > 0 and np.allclose(u[:, 1], 0.0)


@pytest.mark.parametrize("kwargs", [
    {"phi_a": 0.5, "phi_p": 0.3, "phi_n": 0.1},
    {"phi_a": 1.2, "phi_p": -0.3, "phi_n": 0.1},
    {"c_m": 0.0}, {"c0_m": -1.0}, {"accel_mps2": float("nan")}, {"hysteresis_m": -1.0},
    {"lookahead_s": -0.5}, {"c_m": "ten"}, {"max_sensed": 0},
])
def test_bad_avoidance_parameters_give_a_clear_error(kwargs):
    with pytest.raises(AgentError) as info:
        AvoidanceParams(**kwargs)
    assert isinstance(info.value, ValueError)
    assert "phi" in str(info.value) or next(iter(kwargs)) in str(info.value)


def random_rotation(rng, dim):
    q, r = np.linalg.qr(rng.normal(size=(dim, dim)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


@pytest.mark.parametrize("dim", [2, 3])
def test_projection_turns_with_the_scene_and_ignores_scale(dim):
    """Rotating every neighbour about the focal UAV rotates the term with it; scaling distances
    and body size together leaves it unchanged (shadows depend only on angles)."""
    rng = np.random.default_rng(dim)
    term = proj2 if dim == 2 else (lambda pts, body=0.5: proj3(pts, body))
    for _ in range(20):
        pts = rng.uniform(-3, 3, size=(rng.integers(1, 7), dim))
        rot = random_rotation(rng, dim)
        base = term(pts, 0.7)
        assert np.allclose(term(pts @ rot.T, 0.7), rot @ base, atol=1e-9)
        assert np.allclose(term(pts * 2.5, 0.7 * 2.5), base, atol=1e-9)
        assert np.linalg.norm(base) <= 1 + 1e-12
