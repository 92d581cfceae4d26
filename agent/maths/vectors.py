"""Row-wise vector helpers shared by the controllers (arrays of shape (..., dim))."""

from __future__ import annotations

import numpy as np


def unit(vec: np.ndarray) -> np.ndarray:
    """Each row scaled to length 1; rows shorter than 1e-12 become zero."""
    norm = np.linalg.norm(vec, axis=-1, keepdims=True)
    return np.divide(vec, norm, out=np.zeros_like(vec), where=norm > 1e-12)


def cap_length(vec: np.ndarray, cap: float) -> np.ndarray:
    """Each row shortened to at most ``cap`` (direction kept)."""
    norm = np.linalg.norm(vec, axis=-1, keepdims=True)
    return vec * np.minimum(1.0, cap / np.maximum(norm, 1e-300))
