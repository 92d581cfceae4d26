"""One neighbour index per control step: the UAV pairs within a distance, from one k-d tree
(up to LEAF_SIZE UAVs, from all pairs, in the order the tree gives).

The avoidance controller's crowding check and a_i3, its projection term and the safety
shield's pair constraints each need the UAVs near each UAV, each within its own radius. A
:class:`NeighbourIndex` builds the k-d tree of the positions once and keeps the pair list of
the largest radius asked so far, so the smaller radii filter it instead of searching again.
The lock-step simulator builds one per step and hands it to control_step and the shield; a
caller that passes none gets one built on the spot (the same numbers).

Why pairs within a radius and not the k nearest: the radii that matter (where a pair can
come inside c0 within the look-ahead, or where a shield constraint can bind at the speeds
flown) are mostly a few metres, and a k-d tree lists the pairs within a few metres of 1000
UAVs ten times faster than it finds each UAV's 25 nearest within the sensing radius.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.spatial import cKDTree

#: cKDTree's default leaf size. A tree of at most this many points is a single leaf, whose
#: pairs query_pairs lists in index order (i, then j > i): for an agent's step (a dozen UAVs)
#: listing them from all pairs gives the same pairs in the same order without building the
#: tree, which cost more than the rest of the search (tests/maths/test_neighbour_index.py
#: holds the two to the same order).
LEAF_SIZE = 16


@functools.lru_cache(maxsize=LEAF_SIZE + 1)
def _all_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) of every pair i < j of n rows in index order (np.triu_indices, read-only)."""
    i, j = np.triu_indices(n, k=1)
    i.flags.writeable = j.flags.writeable = False
    return i, j


def velocity_spread(v) -> float:
    """A bound on ||v_i - v_j|| over all pairs (N, dim): twice the largest distance from the
    centre of the velocities' bounding box, or twice the fastest speed if that is smaller.
    A swarm cruising together has a small spread however fast it flies."""
    v = np.asarray(v, dtype=float)
    if len(v) == 0:
        return 0.0
    # array methods and math.sqrt: the np.max / np.sqrt wrappers cost more than the work
    # on a dozen rows (the sqrt of the largest square is the largest sqrt, rounded alike)
    mid = 0.5 * (v.max(axis=0) + v.min(axis=0))
    off = v - mid
    spread = 2.0 * math.sqrt(np.einsum("ij,ij->i", off, off).max())
    fastest = 2.0 * math.sqrt(np.einsum("ij,ij->i", v, v).max())
    return min(spread, fastest)


class NeighbourIndex:
    """The pairs of rows of x (N, dim) within a radius, and the nearest rows of chosen rows."""

    def __init__(self, x) -> None:
        self.x = np.asarray(x, dtype=float)
        self._tree: cKDTree | None = None
        self._radius = -np.inf
        self._pairs = (np.zeros(0, int), np.zeros(0, int), np.zeros(0))
        self._kth: dict[tuple[float, int], np.ndarray] = {}
        self.memo: dict = {}  # what the step's users derive from the index and ask for twice

    @property
    def tree(self) -> cKDTree:
        # the default (balanced) tree: a k-nearest query breaks ties by the tree's order, and
        # this one's is the order the controllers had before the index (an exact grid, as the
        # intruder scenario starts in, is all ties); a faster-built tree flew differently
        if self._tree is None:
            self._tree = cKDTree(self.x)
        return self._tree

    def pairs(self, radius_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(i, j, distance) of every pair i < j at most ``radius_m`` apart (in the k-d tree's
        order, the same for the same positions)."""
        if radius_m > self._radius:
            every = len(self.x) <= LEAF_SIZE or not math.isfinite(radius_m)
            if every:  # all pairs, then those within the radius
                i, j = _all_pairs(len(self.x))
            else:
                found = self.tree.query_pairs(radius_m, output_type="ndarray").reshape(-1, 2)
                i, j = found[:, 0], found[:, 1]
            d = self.x[i] - self.x[j]
            dist = np.sqrt(np.einsum("ij,ij->i", d, d))
            if every and math.isfinite(radius_m):
                keep = dist <= radius_m
                i, j, dist = i[keep], j[keep], dist[keep]
            self._pairs = (i, j, dist)
            self._radius = radius_m
        i, j, dist = self._pairs
        if radius_m < self._radius:
            keep = dist <= radius_m
            return i[keep], j[keep], dist[keep]
        return i, j, dist

    def velocity_spread(self, v) -> float:
        """:func:`velocity_spread` of v, once per step for the controller and the shield."""
        v = np.asarray(v, dtype=float)
        key = ("velocity spread", v.tobytes())
        if key not in self.memo:
            self.memo[key] = velocity_spread(v)
        return self.memo[key]

    def searched_pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pairs of the largest radius searched so far (none before a search)."""
        return self._pairs

    def kth_distance(self, radius_m: float, k: int) -> np.ndarray:
        """(N,): each row's distance to its k-th nearest other row if that is within
        ``radius_m``, else inf. A pair (i, j) within the radius is among i's k nearest
        others exactly when its distance is at most i's k-th distance (where several are
        tied at the k-th distance, as on an exact grid, all of them are)."""
        key = (float(radius_m), int(k))
        if key not in self._kth:
            n = len(self.x)
            if n - 1 < k:  # no row has k others (an agent's dozen UAVs, max_sensed 24)
                self._kth[key] = np.full(n, np.inf)
                return self._kth[key]
            i, j, d = self.pairs(radius_m)
            focal = np.concatenate([i, j])
            dist = np.concatenate([d, d])
            counts = np.bincount(focal, minlength=n)
            out = np.full(n, np.inf)
            rows = np.flatnonzero(counts >= k)  # only these have a k-th within the radius
            if len(rows):
                sel = (counts >= k)[focal]
                focal, dist = focal[sel], dist[sel]
                # group by row (a radix sort when the row numbers fit 16 bits), pad, partition
                order = np.argsort(focal.astype(np.int16) if n < 2 ** 15 else focal, kind="stable")
                focal, dist = focal[order], dist[order]
                slot = np.full(n, -1)
                slot[rows] = np.arange(len(rows))
                per_row = counts[rows]
                pos = np.arange(len(focal)) - np.repeat(np.cumsum(per_row) - per_row, per_row)
                pad = np.full((len(rows), int(per_row.max())), np.inf)
                pad[slot[focal], pos] = dist
                out[rows] = np.partition(pad, k - 1, axis=1)[:, k - 1]
            self._kth[key] = out
        return self._kth[key]

    def nearest(self, rows, radius_m: float, max_sensed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(focal, other, distance): the ``max_sensed`` nearest other rows within ``radius_m`` of
        each of ``rows``, ordered by the rows given, then by distance."""
        rows = np.asarray(rows, dtype=int).reshape(-1)
        k = min(max_sensed + 1, len(self.x))
        dist, idx = self.tree.query(self.x[rows], k=k, distance_upper_bound=radius_m)
        dist, idx = dist.reshape(len(rows), k), idx.reshape(len(rows), k)
        focal = np.repeat(rows, k)
        other, dist = idx.ravel(), dist.ravel()
        keep = np.isfinite(dist) & (other != focal)  # misses come back as inf / len(x)
        return focal[keep], other[keep], dist[keep]
