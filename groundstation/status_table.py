"""The swarm status table: a pure function of the UAV states last heard on the bus.

``render_status(states, now_s, offsets)`` returns the text ``groundstation up`` shows (and a
``status`` command can show): one row per UAV, then the swarm's figures. No I/O, no clock:
the caller passes ``now_s`` (``time.time()`` on the clock ``UavState.stamp_s`` uses).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from agent.bus.payloads import UavState
from agent.maths import metrics

COLUMNS = ("id", "autopilot", "flight mode", "armed", "control", "north m", "east m", "alt m",
           "speed m/s", "nbrs", "health", "age s")


@dataclass(frozen=True)
class SwarmFigures:
    """What the whole swarm looks like now (NaN where it cannot be computed)."""

    reporting: int
    armed: int
    avoiding: int
    formation_error_m: float
    aggregation_m: float
    min_separation_m: float


def swarm_figures(states: Mapping[int, UavState],
                  offsets_ned_m: Sequence[Sequence[float]] | None = None) -> SwarmFigures:
    """Formation error (over the UAVs that have an offset), aggregation coefficient C and
    minimum separation of the UAVs in ``states``."""
    ids = sorted(states)
    nan = float("nan")
    if not ids:
        return SwarmFigures(0, 0, 0, nan, nan, nan)
    pos = np.array([states[i].pos_ned_m for i in ids])
    err = nan
    if offsets_ned_m is not None:
        f = np.asarray(offsets_ned_m, dtype=float)
        have = [k for k, i in enumerate(ids) if i <= len(f)]
        if have:
            dim = f.shape[1]
            err = metrics.formation_error(pos[have, :dim], f[[ids[k] - 1 for k in have]])
    sep = metrics.min_separation(pos) if len(ids) > 1 else nan
    return SwarmFigures(
        reporting=len(ids), armed=sum(states[i].armed for i in ids),
        avoiding=sum(states[i].mode == "avoid" for i in ids), formation_error_m=err,
        aggregation_m=metrics.aggregation_coefficient(pos), min_separation_m=sep)


def _num(value: float, digits: int = 1) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def render_status(states: Mapping[int, UavState], now_s: float,
                  offsets_ned_m: Sequence[Sequence[float]] | None = None,
                  expected: int | None = None) -> str:
    """The table as text: a header, one row per UAV (by id), and a line of swarm figures.

    ``expected``: how many UAVs the swarm should have, so missing ones show as a count.
    """
    rows = [COLUMNS]
    for uav_id in sorted(states):
        s = states[uav_id]
        north, east, down = s.pos_ned_m
        rows.append((
            str(uav_id), s.autopilot, s.flight_mode or "-", "yes" if s.armed else "no", s.mode,
            _num(north), _num(east), _num(0.0 - down), _num(float(np.linalg.norm(s.vel_ned_mps))),
            str(len(s.neighbours)), "ok" if s.healthy else "UNHEALTHY",
            _num(max(0.0, now_s - s.stamp_s)),
        ))
    widths = [max(len(r[c]) for r in rows) for c in range(len(COLUMNS))]
    lines = ["  ".join(cell.rjust(w) for cell, w in zip(r, widths)).rstrip() for r in rows]
    fig = swarm_figures(states, offsets_ned_m)
    missing = "" if expected is None or fig.reporting >= expected else \
        f" ({expected - fig.reporting} missing)"
    lines.append(
        f"{fig.reporting} reporting{missing}, {fig.armed} armed, {fig.avoiding} avoiding; "
        f"formation error {_num(fig.formation_error_m, 2)} m, C {_num(fig.aggregation_m, 2)} m, "
        f"min separation {_num(fig.min_separation_m, 2)} m")
    return "\n".join(lines)
