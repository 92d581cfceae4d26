"""Communication topologies: symmetric adjacency matrices W (N, N) with w_ii = 0.

Row/column i is UAV id i+1 (formation offset i). Weights are 0/1 from the builders; a file may
carry positive weights.

The paper's graph (Fig. 4) is not given as data. What it does give pins it down: Section IV-B
evaluates lambda_m = 4 from Lemma III.2, i.e. max_i (d_i + sqrt(d_i m_i)) = 4. Since
m_i >= 1, a node of degree 3 or more would give at least 3 + sqrt(3) > 4, and a node of degree
1 reaches 4 only next to a node of degree 9; so every degree is at most 2 and the connected
graph is a path or a cycle over the 11 UAVs. We take the path along the arms of the V
(f_10 - f_8 - ... - f_2 - f_1 - f_3 - ... - f_11): each UAV talks to the UAV ahead of and behind
it on its arm, which is what a drawing of a V with its links shows; the cycle would add a
20 m link across the mouth of the V. With it lambda_N = 2 + 2 cos(pi/11) = 3.92 and the
paper's gains (sigma = 0.5, k1 = 0.4, k2 = 0.39) meet Theorem III.1 (k2 < 4 k1 / lambda_N
= 0.408), as the paper says they do. For other N the same rule applies to ``make_shape("v")``'s
order: row 0 links rows 1 and 2, and row i links row i+2.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from agent.maths.errors import TopologyError

TOPOLOGIES = ("paper", "chain", "ring", "complete", "knn", "disk")


def _from_edges(n: int, edges) -> np.ndarray:
    w = np.zeros((n, n))
    e = np.asarray(edges, dtype=int).reshape(-1, 2)
    if len(e):
        w[e[:, 0], e[:, 1]] = 1.0
        w[e[:, 1], e[:, 0]] = 1.0
    np.fill_diagonal(w, 0.0)
    return w


def paper_topology() -> np.ndarray:
    """The 11-UAV path along the arms of the paper's V (see the module docstring)."""
    return make_topology("paper", 11)


def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise TopologyError(f"a topology needs at least one UAV, got N={n!r}")
    return int(n)


def _positions(positions, n: int, name: str) -> np.ndarray:
    if positions is None:
        raise TopologyError(f"topology {name!r} needs UAV positions")
    pos = np.asarray(positions, dtype=float)
    if pos.ndim != 2 or pos.shape[0] != n:
        raise TopologyError(f"positions must be ({n}, dim), got {pos.shape}")
    return pos


def make_topology(name: str, n: int, positions=None, k: int | None = None,
                  radius_m: float | None = None) -> np.ndarray:
    """Adjacency W of a named topology over ``n`` UAVs.

    ``knn`` links each UAV to its ``k`` nearest (by ``positions``; a link is kept if either end
    chose it, so W is symmetric); ``disk`` links every pair within ``radius_m``.
    """
    n = _check_n(n)
    key = str(name).lower()
    idx = np.arange(n)
    if key == "paper":
        edges = [(0, j) for j in (1, 2) if j < n] + [(i, i + 2) for i in range(1, n - 2)]
        return _from_edges(n, edges)
    if key == "chain":
        return _from_edges(n, np.stack([idx[:-1], idx[1:]], axis=1))
    if key == "ring":
        if n < 3:
            return make_topology("chain", n)
        return _from_edges(n, np.stack([idx, np.roll(idx, -1)], axis=1))
    if key == "complete":
        w = np.ones((n, n))
        np.fill_diagonal(w, 0.0)
        return w
    if key == "knn":
        if k is None or k < 1:
            raise TopologyError("topology 'knn' needs k >= 1")
        pos = _positions(positions, n, key)
        kk = min(int(k), n - 1)
        if kk == 0:
            return np.zeros((n, n))
        _, nbr = cKDTree(pos).query(pos, k=kk + 1)
        rows = np.repeat(idx, kk)
        return _from_edges(n, np.stack([rows, nbr[:, 1:].ravel()], axis=1))
    if key == "disk":
        if radius_m is None or not radius_m > 0:
            raise TopologyError("topology 'disk' needs radius_m > 0")
        pos = _positions(positions, n, key)
        return _from_edges(n, cKDTree(pos).query_pairs(float(radius_m), output_type="ndarray"))
    raise TopologyError(f"unknown topology {name!r}; known: {', '.join(TOPOLOGIES)} or a .json/.csv file")


def validate_adjacency(w, n: int | None = None) -> np.ndarray:
    """W as a float array after checking it is square, finite, non-negative, symmetric and has
    no self-loops (and has n rows when n is given)."""
    try:
        arr = np.array(w, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TopologyError(f"adjacency must be a square matrix of numbers: {exc}") from None
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or arr.shape[0] < 1:
        raise TopologyError(f"adjacency must be a non-empty square matrix, got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise TopologyError(f"adjacency is {arr.shape[0]}x{arr.shape[0]}, need {n}x{n}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise TopologyError("adjacency entries must be finite and non-negative")
    if not np.allclose(arr, arr.T):
        raise TopologyError("adjacency must be symmetric (links are bidirectional)")
    if np.any(np.diag(arr) != 0):
        raise TopologyError("adjacency must have a zero diagonal (no self-loops)")
    return arr


def _edges_to_w(edges, n: int | None) -> np.ndarray:
    try:
        e = np.array(edges, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TopologyError(f"edges must be pairs of node indices: {exc}") from None
    if e.size == 0:
        e = e.reshape(0, 2)
    if e.ndim != 2 or e.shape[1] != 2 or np.any(e != np.round(e)) or np.any(e < 0):
        raise TopologyError("edges must be pairs of non-negative integer node indices (0-based)")
    e = e.astype(int)
    if n is None:
        if len(e) == 0:
            raise TopologyError("an edge list without 'n' needs at least one edge")
        n = int(e.max()) + 1
    if len(e) and e.max() >= n:
        raise TopologyError(f"edge index {int(e.max())} out of range for N={n}")
    if np.any(e[:, 0] == e[:, 1]):
        raise TopologyError("edges must not be self-loops")
    return _from_edges(n, e)


def load_topology(path, n: int | None = None) -> np.ndarray:
    """W from a file.

    JSON: ``{"n": N, "edges": [[i, j], ...]}`` (0-based node indices; node i is UAV id i+1),
    ``{"adjacency": [[...], ...]}``, or a bare square matrix. CSV: a square 0/1 (or weight)
    matrix, or two columns ``i,j`` of 0-based edges; an optional header line.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise TopologyError(f"cannot read topology file {p}: {exc}") from None
    suffix = p.suffix.lower()
    if suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise TopologyError(f"topology file {p} is not valid JSON: {exc}") from None
        if isinstance(data, dict) and "edges" in data:
            file_n = data.get("n", n)
            if file_n is not None and (not isinstance(file_n, int) or isinstance(file_n, bool) or file_n < 1):
                raise TopologyError(f"topology file {p}: 'n' must be a positive integer")
            w = _edges_to_w(data["edges"], file_n)
        elif isinstance(data, dict) and "adjacency" in data:
            w = data["adjacency"]
        elif isinstance(data, list):
            w = data
        else:
            raise TopologyError(f"topology file {p} needs 'edges' or 'adjacency'")
        return validate_adjacency(w, n)
    if suffix == ".csv":
        rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
        if rows:
            try:
                [float(c) for c in rows[0]]
            except ValueError:
                rows = rows[1:]
        try:
            table = [[float(c) for c in r] for r in rows]
        except ValueError as exc:
            raise TopologyError(f"topology file {p}: {exc}") from None
        if not table:
            raise TopologyError(f"topology file {p} is empty")
        if len({len(r) for r in table}) != 1:
            raise TopologyError(f"topology file {p}: rows have different lengths")
        if len(table[0]) == 2 and len(table) != 2:
            return validate_adjacency(_edges_to_w(table, n), n)
        return validate_adjacency(table, n)
    raise TopologyError(f"topology file {p} must end in .json or .csv")


def resolve_topology(name_or_path: str, n: int, positions=None, k: int | None = None,
                     radius_m: float | None = None) -> np.ndarray:
    """A named topology, or one from a .json/.csv file (which must have n nodes)."""
    if str(name_or_path).lower().endswith((".json", ".csv")):
        return load_topology(name_or_path, n)
    return make_topology(name_or_path, n, positions=positions, k=k, radius_m=radius_m)


def laplacian(w) -> np.ndarray:
    """L = D - W."""
    arr = np.asarray(w, dtype=float)
    return np.diag(arr.sum(axis=1)) - arr


def connected_components(w) -> np.ndarray:
    """Component label (0..q-1) of each node."""
    _, labels = csgraph.connected_components(np.asarray(w) > 0, directed=False)
    return labels


def is_connected(w) -> bool:
    """True when every UAV can reach every other over the links of W."""
    return bool(np.asarray(w).shape[0] <= 1 or connected_components(w).max() == 0)


def edges(w) -> np.ndarray:
    """The links of W as (E, 2) index pairs with i < j."""
    i, j = np.nonzero(np.triu(np.asarray(w), k=1))
    return np.stack([i, j], axis=1)
