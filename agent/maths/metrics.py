"""Swarm metrics over positions x, velocities v (N, dim) and offsets f.

- formation error: RMS spread of x_i - f_i about its mean (0 exactly when the UAVs hold the
  shape, wherever the formation is and whatever its common velocity): Definition 1.
- velocity disagreement: RMS spread of v_i about the mean velocity.
- aggregation coefficient (Section III-B): C = ||x - 1_N (x) xbar|| / N.
- minimum separation: the smallest UAV-UAV centre distance (inf for one UAV).
- minimum distance: the smallest UAV-to-point centre distance (inf without points).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from agent.maths.neighbours import NeighbourIndex


def _spread(y: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((y - y.mean(axis=0)) ** 2, axis=1))))


def formation_error(x, f) -> float:
    return _spread(np.asarray(x, dtype=float) - np.asarray(f, dtype=float))


def velocity_disagreement(v) -> float:
    return _spread(np.asarray(v, dtype=float))


def aggregation_coefficient(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.linalg.norm(x - x.mean(axis=0)) / len(x))


def min_separation(x, neighbours: NeighbourIndex | None = None) -> float:
    """``neighbours``: an index of x (agent.maths.neighbours) whose pairs already searched
    answer it when one lies within their radius (the simulator's step has one)."""
    x = np.asarray(x, dtype=float)
    if len(x) < 2:
        return float("inf")
    if neighbours is not None:
        dist = neighbours.searched_pairs()[2]
        if len(dist):  # the nearest pair is within the radius searched
            return float(dist.min())
    dist, _ = cKDTree(x).query(x, k=2)
    return float(dist[:, 1].min())


def min_distance(x, points) -> float:
    points = np.asarray(points, dtype=float)
    if points.size == 0:
        return float("inf")
    dist, _ = cKDTree(points.reshape(-1, np.shape(x)[-1])).query(np.asarray(x, dtype=float), k=1)
    return float(np.min(dist))


def close_pairs(x, distance_m: float, neighbours: NeighbourIndex | None = None) -> np.ndarray:
    """UAV index pairs (i < j) closer than ``distance_m``, as (P, 2); ``neighbours``: an
    index of x to take them from."""
    x = np.asarray(x, dtype=float)
    if neighbours is not None:
        i, j, d = neighbours.pairs(distance_m)
        close = d < distance_m
        return np.stack([i[close], j[close]], axis=1).reshape(-1, 2)
    pairs = cKDTree(x).query_pairs(distance_m, output_type="ndarray")
    if len(pairs):
        d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
        pairs = pairs[d < distance_m]
    return pairs.reshape(-1, 2)
