"""Formation shapes: the offsets f_i of each UAV from the formation's reference point.

Offsets are ``(N, dim)`` arrays in the swarm frame (north, east[, down]) in metres; row i is
UAV id i+1. ``spacing_m`` is always the distance between neighbouring UAVs of the shape:

- ``v``: two arms trailing back at 30 degrees either side of north from a leader (row 0),
  UAVs ``spacing_m`` apart along each arm and between the first pair (the paper's V, Section
  IV-A: with spacing 4 m, f_1 = (2*sqrt(3), 0), f_2 = (0, 2), f_3 = (0, -2), ...). Like the
  paper, the first pair sits on north = 0 and the leader ahead of it.
- ``line``: abreast along east, centred, ``spacing_m`` apart.
- ``circle``: on a circle whose chord between neighbours is ``spacing_m``, centred.
- ``grid``: rows of ceil(sqrt(N)) UAVs (in 3-D a cubic lattice of ceil(N^(1/3)) per side),
  lattice step ``spacing_m``, centred.
- ``wedge``: a filled arrowhead, row r holding r+1 UAVs; every UAV is ``spacing_m`` from its
  neighbours (a triangular lattice pointing north), leader at the origin.

Planar shapes in 3-D sit at down = 0.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from agent.maths.errors import ShapeError

SHAPES = ("v", "line", "circle", "grid", "wedge")
_COS30 = math.sqrt(3.0) / 2.0


def paper_v() -> np.ndarray:
    """The paper's f_1 .. f_11 (Section IV-A) as an (11, 2) array of (north, east) metres."""
    r3 = math.sqrt(3.0)
    return np.array(
        [
            [2 * r3, 0.0],
            [0.0, 2.0], [0.0, -2.0],
            [-2 * r3, 4.0], [-2 * r3, -4.0],
            [-4 * r3, 6.0], [-4 * r3, -6.0],
            [-6 * r3, 8.0], [-6 * r3, -8.0],
            [-8 * r3, 10.0], [-8 * r3, -10.0],
        ]
    )


def _check_n_dim(n: int, dim: int) -> None:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ShapeError(f"a formation needs at least one UAV, got N={n!r}")
    if dim not in (2, 3):
        raise ShapeError(f"dim must be 2 or 3, got {dim!r}")


def _v(n: int, s: float) -> np.ndarray:
    i = np.arange(n)
    rank = (i + 1) // 2  # 0 for the leader, then 1, 1, 2, 2, ...
    side = np.where(i % 2 == 1, 1.0, -1.0)
    side[0] = 0.0
    return np.stack([(1 - rank) * s * _COS30, side * rank * s * 0.5], axis=1)


def _line(n: int, s: float) -> np.ndarray:
    east = (np.arange(n) - (n - 1) / 2.0) * s
    return np.stack([np.zeros(n), east], axis=1)


def _circle(n: int, s: float) -> np.ndarray:
    if n == 1:
        return np.zeros((1, 2))
    radius = s / (2.0 * math.sin(math.pi / n))
    ang = 2.0 * math.pi * np.arange(n) / n
    return np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)


def _grid(n: int, s: float, dim: int) -> np.ndarray:
    side = math.ceil(round(n ** (1.0 / dim), 9))
    idx = np.stack(np.unravel_index(np.arange(n), (side,) * dim), axis=1).astype(float)
    pts = idx * s
    return pts - pts.mean(axis=0)


def _wedge(n: int, s: float) -> np.ndarray:
    rows = np.floor((np.sqrt(8 * np.arange(n) + 1) - 1) / 2).astype(int)  # row r holds r+1
    pos_in_row = np.arange(n) - rows * (rows + 1) // 2
    north = -rows * s * _COS30
    east = (pos_in_row - rows / 2.0) * s
    return np.stack([north, east], axis=1)


def make_shape(name: str, n: int, spacing_m: float, dim: int = 2) -> np.ndarray:
    """Offsets (n, dim) of the named shape (see the module docstring for ``spacing_m``)."""
    _check_n_dim(n, dim)
    if not (isinstance(spacing_m, (int, float, np.floating)) and math.isfinite(spacing_m)
            and spacing_m > 0):
        raise ShapeError(f"spacing must be a positive number of metres, got {spacing_m!r}")
    key = str(name).lower()
    if key == "grid":
        return _grid(int(n), float(spacing_m), dim)
    builders = {"v": _v, "line": _line, "circle": _circle, "wedge": _wedge}
    if key not in builders:
        raise ShapeError(f"unknown shape {name!r}; known: {', '.join(SHAPES)} or a .json/.csv file")
    planar = builders[key](int(n), float(spacing_m))
    if dim == 3:
        planar = np.hstack([planar, np.zeros((len(planar), 1))])
    return planar


def parse_offsets(data) -> np.ndarray:
    """Validate a list of [north, east(, down)] rows (or {"offsets": rows}) into an array."""
    if isinstance(data, dict):
        data = data.get("offsets")
    try:
        arr = np.array(data, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"offsets must be rows of 2 or 3 numbers: {exc}") from None
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] not in (2, 3):
        raise ShapeError(f"offsets must be a non-empty list of rows of 2 or 3 numbers, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError("offsets must be finite numbers")
    return arr


def csv_rows(text: str) -> list[list[str]]:
    """The rows of a CSV file of numbers, cells stripped, without blank lines or a first line
    that is not all numbers (a header)."""
    rows = [[c.strip() for c in r] for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if rows:
        try:
            [float(c) for c in rows[0]]
        except ValueError:
            rows = rows[1:]
    return rows


def load_shape(path) -> np.ndarray:
    """Offsets from a file: JSON (a list of rows, or {"offsets": rows}) or CSV (one row per UAV,
    2 or 3 numeric columns, an optional header line)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ShapeError(f"cannot read shape file {p}: {exc}") from None
    if p.suffix.lower() == ".json":
        try:
            return parse_offsets(json.loads(text))
        except json.JSONDecodeError as exc:
            raise ShapeError(f"shape file {p} is not valid JSON: {exc}") from None
    if p.suffix.lower() == ".csv":
        try:
            return parse_offsets([[float(c) for c in r] for r in csv_rows(text)])
        except ValueError as exc:
            raise ShapeError(f"shape file {p}: {exc}") from None
    raise ShapeError(f"shape file {p} must end in .json or .csv")


def resolve_shape(name_or_path: str, n: int, spacing_m: float, dim: int = 2) -> np.ndarray:
    """A shape by name, or from a file when ``name_or_path`` ends in .json/.csv; a file's
    offsets must have n rows and dim columns."""
    if str(name_or_path).lower().endswith((".json", ".csv")):
        _check_n_dim(n, dim)
        offsets = load_shape(name_or_path)
        if offsets.shape != (n, dim):
            raise ShapeError(f"shape file has {offsets.shape[0]} rows of {offsets.shape[1]}, need {n} of {dim}")
        return offsets
    return make_shape(name_or_path, n, spacing_m, dim)


def rotate_heading(offsets, heading_deg: float) -> np.ndarray:
    """Offsets turned so that the shape's north points at ``heading_deg`` (clockwise from north,
    as a compass heading); the down axis, if any, is unchanged."""
    arr = np.asarray(offsets, dtype=float)
    h = math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    out = arr.copy()
    out[..., 0] = c * arr[..., 0] - s * arr[..., 1]
    out[..., 1] = s * arr[..., 0] + c * arr[..., 1]
    return out
