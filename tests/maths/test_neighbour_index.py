"""agent.maths.neighbours: the step's neighbour index against all pairs by brute force, and the
radii the controller and the shield search within against the pairs that can count."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from agent.maths.avoidance import AvoidanceParams, _threat_pairs, closest_approach, threat_horizon
from agent.maths.limits import VehicleLimits
from agent.maths.neighbours import LEAF_SIZE, NeighbourIndex, velocity_spread
from agent.maths.shield import ShieldParams, barrier_constraints, pair_search_radius_m

LIMITS = VehicleLimits(max_speed_mps=8.0, max_accel_mps2=3.0)


def swarm(seed, n=200, dim=2, speed=3.0, box_m=60.0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, box_m, size=(n, dim)), rng.normal(0, speed, size=(n, dim))


def brute(x, radius):
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    i, j = np.nonzero(np.triu(d <= radius, k=1))
    return {(int(a), int(b)) for a, b in zip(i, j)}, d


@pytest.mark.parametrize("dim", [2, 3])
def test_pairs_are_every_pair_within_the_radius_whichever_radius_is_asked_first(dim):
    x, _ = swarm(1, dim=dim)
    index = NeighbourIndex(x)
    for radius in (8.0, 3.0, 12.0, 0.5):  # a smaller one filters, a larger one searches again
        i, j, dist = index.pairs(radius)
        want, d = brute(x, radius)
        assert set(zip(i.tolist(), j.tolist())) == want
        np.testing.assert_allclose(dist, d[i, j], rtol=0, atol=1e-12)


def test_pairs_of_one_uav_and_of_an_unbounded_radius():
    assert len(NeighbourIndex(np.zeros((1, 2))).pairs(5.0)[0]) == 0
    x, _ = swarm(2, n=20)
    assert len(NeighbourIndex(x).pairs(np.inf)[0]) == 20 * 19 // 2


@pytest.mark.parametrize("dim", [2, 3])
def test_a_small_swarms_pairs_come_in_the_k_d_trees_order(dim):
    """Up to the leaf size the pairs are listed without a tree: the same pairs, in the order
    the tree's query_pairs gives (the controllers' sums run in that order), with ties on a grid."""
    for seed in range(200):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(1, LEAF_SIZE + 1))
        x = rng.normal(0, 5, (n, dim))
        if seed % 4 == 0:
            x = np.round(x)  # an exact grid: many pairs at the same distance
        radius = float(rng.uniform(0, 15)) if seed % 5 else float(np.sqrt(8.0))
        i, j, dist = NeighbourIndex(x).pairs(radius)
        tree = cKDTree(x).query_pairs(radius, output_type="ndarray").reshape(-1, 2)
        assert np.array_equal(np.stack([i, j], axis=1), tree)
        np.testing.assert_allclose(dist, np.linalg.norm(x[i] - x[j], axis=1), rtol=0, atol=1e-12)


@pytest.mark.parametrize("k", [1, 5, 24])
def test_kth_distance_is_the_kth_nearest_other_within_the_radius(k):
    x, _ = swarm(3)
    _, d = brute(x, 0)
    np.fill_diagonal(d, np.inf)
    kth = np.sort(d, axis=1)[:, k - 1]
    got = NeighbourIndex(x).kth_distance(10.0, k)
    np.testing.assert_allclose(got, np.where(kth <= 10.0, kth, np.inf), rtol=0, atol=1e-12)


def test_nearest_is_a_k_nearest_query_within_the_radius():
    x, _ = swarm(4)
    rows = np.array([5, 0, 77])
    focal, other, dist = NeighbourIndex(x).nearest(rows, 9.0, 6)
    _, d = brute(x, 0)
    for r in rows:
        others = other[focal == r]
        order = np.argsort(d[r])[1:7]
        assert others.tolist() == [o for o in order if d[r, o] < 9.0]


@pytest.mark.parametrize("seed", range(4))
def test_the_crowding_pairs_hold_every_sensed_pair_that_comes_inside_c0(seed):
    """The pairs a_i3 and the crowding check act on (inside c0 within the look-ahead), from
    the search out to the velocity spread's reach, equal those from all sensed pairs."""
    x, v = swarm(seed, n=300, speed=2.0 + seed)
    params = AvoidanceParams(max_sensed=8)
    focal, other = _threat_pairs(x, v, params, NeighbourIndex(x))
    every = NeighbourIndex(x).nearest(np.arange(len(x)), params.sense_radius_m, params.max_sensed)

    def close(f, o):
        rel_pos, rel_vel = x[f] - x[o], v[f] - v[o]
        _, dist, _ = closest_approach(rel_pos, rel_vel, threat_horizon(rel_pos, rel_vel, params))
        return {(int(a), int(b)) for a, b, c in zip(f, o, dist < params.c0_m) if c}

    want = close(*every[:2])
    assert want and close(focal, other) == want


def test_velocity_spread_bounds_every_relative_speed():
    _, v = swarm(5, speed=4.0)
    spread = velocity_spread(v + [30.0, -20.0])  # a fast common velocity does not widen it
    rel = np.linalg.norm(v[:, None] - v[None], axis=2)
    assert rel.max() <= spread <= 2 * rel.max()
    assert velocity_spread(np.zeros((0, 2))) == 0.0


@pytest.mark.parametrize("seed", range(3))
def test_the_shield_keeps_every_constraint_that_can_break(seed):
    """The search out to the velocity spread's reach, then each pair within its own, keeps
    the same constraints as a search over all pairs."""
    x, v = swarm(seed, n=300, speed=1.0, box_m=150.0)
    v = v + [2.0, 0.0]  # cruising north
    params = ShieldParams(safety_distance_m=1.0, latency_s=0.5)
    obstacles = (np.array([[75.0, 75.0]]), np.array([[0.0, -4.0]]), np.array([1.0]))
    cons = barrier_constraints(x, v, *obstacles, params, LIMITS, 0.5)

    class Everything(NeighbourIndex):  # every pair, whatever radius is asked
        def pairs(self, radius_m):
            return super().pairs(np.inf)

    everything = barrier_constraints(x, v, *obstacles, params, LIMITS, 0.5, neighbours=Everything(x))
    searched = NeighbourIndex(x).pairs(pair_search_radius_m(v, params, LIMITS, 0.5))[0]
    assert 0 < len(searched) < 0.2 * len(x) * (len(x) - 1) / 2  # the search leaves most pairs out
    kept = {(int(o), tuple(np.round(nrm, 12)), round(float(b), 12))
            for o, nrm, b in zip(cons.owner, cons.normal, cons.bound)}
    full = {(int(o), tuple(np.round(nrm, 12)), round(float(b), 12))
            for o, nrm, b in zip(everything.owner, everything.normal, everything.bound)}
    assert kept == full and len(kept) > 0
