"""The swarm status table: a pure function of the UAV states last heard on the bus.

``render_status(states, now_s, offsets)`` returns the text ``groundstation up`` shows (and a
``status`` command can show): one row per UAV, then the swarm's figures. No I/O, no clock:
the caller passes ``now_s`` (``time.time()`` on the clock ``UavState.stamp_s`` uses).

A UAV reports before the swarm has an origin (or while its vehicle has no position): its
row shows what is known (global position, fix, modes) with "-" for the swarm frame, and a
line under the table says why (:func:`unplaced_reason`). Swarm figures are over the UAVs
that have a swarm-frame position.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from agent.bus.payloads import UavState
from agent.maths import metrics

COLUMNS = ("id", "autopilot", "flight mode", "armed", "control", "north m", "east m", "alt m",
           "speed m/s", "lat deg", "lon deg", "amsl m", "gps/ekf", "nbrs", "health", "age s")
#: GPS_FIX_TYPE names, as ground stations show them
FIX_NAMES = ("nogps", "nofix", "2D", "3D", "DGPS", "RTKfloat", "RTK", "static", "PPP")
NO_ORIGIN = "no swarm origin yet"
NO_POSITION = "its vehicle reports no position (GPS fix?)"
ORIGIN_HINT = ("set one with `groundstation origin set LAT,LON,ALT|--from-uav I`, or let the "
               "first start/formation set take the lowest-id UAV's home")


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
    nan = float("nan")
    if not states:
        return SwarmFigures(0, 0, 0, nan, nan, nan)
    reporting = len(states)
    armed = sum(s.armed for s in states.values())
    avoiding = sum(s.mode == "avoid" for s in states.values())
    ids = sorted(i for i, s in states.items() if s.pos_ned_m is not None)
    if not ids:
        return SwarmFigures(reporting, armed, avoiding, nan, nan, nan)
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
        reporting=reporting, armed=armed, avoiding=avoiding, formation_error_m=err,
        aggregation_m=metrics.aggregation_coefficient(pos), min_separation_m=sep)


def unplaced_reason(s: UavState) -> str | None:
    """Why ``s`` has no swarm-frame position (None when it has one)."""
    if s.pos_ned_m is not None:
        return None
    if "origin" not in s.revisions:
        return NO_ORIGIN
    return NO_POSITION


def gps_text(s: UavState) -> str:
    """Fix type and estimator readiness, e.g. "3D/ok", "nofix/wait" ("-" where unreported)."""
    fix = "-" if s.gps_fix_type is None else FIX_NAMES[s.gps_fix_type]
    ekf = "-" if s.ekf_ready is None else ("ok" if s.ekf_ready else "wait")
    return f"{fix}/{ekf}"


def _num(value: float, digits: int = 1) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def render_status(states: Mapping[int, UavState], now_s: float,
                  offsets_ned_m: Sequence[Sequence[float]] | None = None,
                  expected: int | None = None) -> str:
    """The table as text: a header, one row per UAV (by id), and a line of swarm figures.

    ``expected``: how many UAVs the swarm should have, so missing ones show as a count.
    """
    rows = [COLUMNS]
    unplaced: dict[str, list[int]] = {}
    for uav_id in sorted(states):
        s = states[uav_id]
        north, east, down = s.pos_ned_m if s.pos_ned_m is not None else (None, None, None)
        geo = s.global_position
        reason = unplaced_reason(s)
        if reason is not None:
            unplaced.setdefault(reason, []).append(uav_id)
        rows.append((
            str(uav_id), s.autopilot, s.flight_mode or "-", "yes" if s.armed else "no",
            s.mode + ("+shield" if s.shielded else ""),
            _num(north), _num(east), _num(None if down is None else 0.0 - down),
            _num(float(np.linalg.norm(s.vel_ned_mps))),
            _num(geo and geo.lat_deg, 7), _num(geo and geo.lon_deg, 7), _num(geo and geo.alt_amsl_m),
            gps_text(s), str(len(s.neighbours)), "ok" if s.healthy else "UNHEALTHY",
            _num(max(0.0, now_s - s.stamp_s)),
        ))
    widths = [max(len(r[c]) for r in rows) for c in range(len(COLUMNS))]
    lines = ["  ".join(cell.rjust(w) for cell, w in zip(r, widths)).rstrip() for r in rows]
    for reason, ids in unplaced.items():
        hint = f"; {ORIGIN_HINT}" if reason == NO_ORIGIN else ""
        lines.append(f"UAV(s) {', '.join(map(str, ids))}: no swarm-frame position: {reason}{hint}")
    fig = swarm_figures(states, offsets_ned_m)
    missing = "" if expected is None or fig.reporting >= expected else \
        f" ({expected - fig.reporting} missing)"
    lines.append(
        f"{fig.reporting} reporting{missing}, {fig.armed} armed, {fig.avoiding} avoiding; "
        f"formation error {_num(fig.formation_error_m, 2)} m, C {_num(fig.aggregation_m, 2)} m, "
        f"min separation {_num(fig.min_separation_m, 2)} m")
    return "\n".join(lines)
