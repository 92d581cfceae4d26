"""The paper's formation controller (3)/(12) and the double-integrator model (1)/(2).

With K = [k1, k2] acting on each axis' (position, velocity) pair, (3) reads, for every UAV i,

    u_i = k1 sum_j w_ij ((x_j - x_i) - (f_j - f_i)) + k2 sum_j w_ij (v_j - v_i)

(the formation's velocity entries of f are zero), i.e. u = -k1 L (x - f) - k2 L v with the
Laplacian L = D - W. W may change each slot (12): pass W(t).
"""

from __future__ import annotations

import numpy as np
from scipy import sparse


def as_adjacency(w):
    """W as a float array, or unchanged if it is a scipy.sparse matrix (large swarms: a dense
    1000 x 1000 product costs 200 times a sparse one with a few links per UAV)."""
    return w if sparse.issparse(w) else np.asarray(w, dtype=float)


def degrees(w) -> np.ndarray:
    """Row sums d_i of W (dense or sparse; a sparse W's as a product with ones, which costs a
    tenth of its .sum(axis=1))."""
    if sparse.issparse(w):
        return np.asarray(w @ np.ones(w.shape[1]), dtype=float).reshape(-1)
    return np.asarray(w.sum(axis=1), dtype=float).reshape(-1)


def formation_input(x, v, f, w, k1: float, k2: float) -> np.ndarray:
    """Control inputs u (N, dim) of (3)/(12) for positions x, velocities v, offsets f (N, dim)
    and adjacency W (N, N), dense or scipy.sparse."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    w = as_adjacency(w)
    # L y = D y - W y without forming L (W may be a fresh W(t) every slot)
    deg = degrees(w)[:, None]
    e = x - np.asarray(f, dtype=float)
    return -k1 * (deg * e - w @ e) - k2 * (deg * v - w @ v)


def double_integrator_step(x, v, u, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """(1): x(t+1) = x(t) + sigma v(t), v(t+1) = v(t) + sigma u(t)."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    return x + sigma * v, v + sigma * np.asarray(u, dtype=float)
