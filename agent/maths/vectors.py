"""Row-wise vector helpers shared by the controllers (arrays of shape (..., dim)).

The dot products and lengths go through einsum: on the (N, 2) and (N, 3) arrays of a swarm
it is three times as fast as np.sum(a * b, axis=-1) or np.linalg.norm(a, axis=-1), which
build the products first (the lock-step simulator makes hundreds of such calls a step).
"""

from __future__ import annotations

import numpy as np


def row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The dot product of each row of a with the same row of b (shape (...,))."""
    return np.einsum("...i,...i->...", a, b)


def row_norm(vec: np.ndarray) -> np.ndarray:
    """The length of each row (shape (...,))."""
    return np.sqrt(np.einsum("...i,...i->...", vec, vec))


def unit(vec: np.ndarray) -> np.ndarray:
    """Each row scaled to length 1; rows shorter than 1e-12 become zero."""
    norm = row_norm(vec)[..., None]
    return np.divide(vec, norm, out=np.zeros_like(vec), where=norm > 1e-12)


def cap_length(vec: np.ndarray, cap: float) -> np.ndarray:
    """Each row shortened to at most ``cap`` (direction kept)."""
    norm = row_norm(vec)[..., None]
    return vec * np.minimum(1.0, cap / np.maximum(norm, 1e-300))


def sum_rows_by(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """The rows of values (K, dim) summed per ``index`` (K,) into (n, dim): np.add.at into
    zeros, in the same order, through np.bincount, which is many times faster."""
    values = np.asarray(values, dtype=float)
    index = np.asarray(index, dtype=np.intp)
    out = np.zeros((n, values.shape[1]))
    for d in range(values.shape[1]):  # (bincount of nothing is of ints)
        out[:, d] = np.bincount(index, weights=values[:, d], minlength=n)
    return out
