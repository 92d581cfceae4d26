"""Intruder tracks the ground station plays to the swarm: on the bus and as ADS-B to vehicles.

A track is a function of simulated time since it started: a straight line (``StraightTrack``)
or a scripted list of timed points (``ScriptedTrack``, from a JSON or CSV file), linear between
points. ``adsb_vehicle`` turns a position in the swarm frame into the fields of MAVLink's
ADSB_VEHICLE, the message an ADS-B receiver on a vehicle reports traffic with.
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.maths.geodesy import ned_to_global
from agent.maths.shapes import csv_rows
from groundstation.errors import GroundStationError

MAX_TRACK_POINTS = 10_000


class TrackError(GroundStationError, ValueError):
    """A track that cannot be flown: bad numbers, a malformed file."""


def _vec3(values, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float).ravel()
    if arr.size == 2:
        arr = np.append(arr, 0.0)  # a 2-D track flies at the origin's level
    if arr.size != 3 or not np.all(np.isfinite(arr)):
        raise TrackError(f"{what}: expected 2 or 3 finite numbers (north, east[, down])")
    return arr


def parse_vector(text: str, what: str) -> np.ndarray:
    """``N,E[,D]`` from the command line."""
    try:
        return _vec3([float(v) for v in text.split(",")], what)
    except ValueError:
        raise TrackError(f"{what} {text!r}: expected N,E[,D] in metres (or metres per second)") from None


@dataclass(frozen=True)
class StraightTrack:
    start_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    duration_s: float

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) ``t_s`` simulated seconds after the start."""
        return self.start_ned_m + t_s * self.vel_ned_mps, self.vel_ned_mps


@dataclass(frozen=True)
class ScriptedTrack:
    times_s: np.ndarray  # strictly increasing, from 0
    points_ned_m: np.ndarray  # (K, 3)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        t = min(max(t_s, 0.0), self.duration_s)
        k = int(np.clip(np.searchsorted(self.times_s, t, side="right") - 1, 0, len(self.times_s) - 2))
        t0, t1 = self.times_s[k], self.times_s[k + 1]
        vel = (self.points_ned_m[k + 1] - self.points_ned_m[k]) / (t1 - t0)
        return self.points_ned_m[k] + (t - t0) * vel, vel


def scripted_track(rows, source: str) -> ScriptedTrack:
    """A track from rows ``[t_s, north, east(, down)]``; the first row's time is its start."""
    if not isinstance(rows, list) or not 2 <= len(rows) <= MAX_TRACK_POINTS:
        raise TrackError(f"{source}: a track needs 2..{MAX_TRACK_POINTS} points [t_s, north, east(, down)]")
    times, points = [], []
    for k, row in enumerate(rows, start=1):
        try:
            if not isinstance(row, (list, tuple)) or len(row) not in (3, 4):
                raise ValueError
            t = float(row[0])
            p = _vec3([float(v) for v in row[1:]], f"{source}: point {k}")
        except (TypeError, ValueError):
            raise TrackError(f"{source}: point {k} must be [t_s, north, east(, down)] numbers, got {row!r}") from None
        if not math.isfinite(t) or (times and t <= times[-1]):
            raise TrackError(f"{source}: point {k}: times must be finite and increasing")
        times.append(t)
        points.append(p)
    return ScriptedTrack(np.array(times) - times[0], np.array(points))


def load_track(path: str | Path) -> tuple[ScriptedTrack, dict]:
    """A scripted track file and its optional fields (name, radius_m).

    JSON: ``{"name": ..., "radius_m": ..., "points": [[t_s, n, e, d], ...]}`` or a bare list of
    points. CSV: rows ``t_s,north,east[,down]`` with an optional header line.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise TrackError(f"cannot read track file {p}: {exc}") from None
    meta: dict = {}
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise TrackError(f"track file {p} is not valid JSON: line {exc.lineno}: {exc.msg}") from None
        if isinstance(data, dict):
            meta = {k: data[k] for k in ("name", "radius_m") if k in data}
            data = data.get("points")
        return scripted_track(data, str(p)), meta
    if p.suffix.lower() == ".csv":
        return scripted_track(csv_rows(text), str(p)), meta
    raise TrackError(f"track file {p} must end in .json or .csv")


ADSB_FLAGS = 1 | 2 | 4 | 8 | 16  # valid coords, altitude, heading, velocity, callsign
ADSB_ALTITUDE_GEOMETRIC = 1
ADSB_EMITTER_UAV = 14


def icao_address(name: str) -> int:
    """A stable 24-bit address per intruder name (real ICAO addresses are 24-bit)."""
    return zlib.crc32(name.encode()) & 0xFFFFFF


def adsb_vehicle(name: str, pos_ned_m, vel_ned_mps, origin) -> dict:
    """Keyword arguments of ``MAVLink.adsb_vehicle_send`` for a track in the swarm frame."""
    lat, lon, alt = ned_to_global(np.asarray(pos_ned_m, dtype=float), origin)
    vn, ve, vd = (float(c) for c in vel_ned_mps)
    return dict(
        ICAO_address=icao_address(name),
        lat=int(round(float(lat) * 1e7)),
        lon=int(round(float(lon) * 1e7)),
        altitude_type=ADSB_ALTITUDE_GEOMETRIC,
        altitude=int(round(float(alt) * 1000)),
        heading=int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100)) % 36000,
        hor_velocity=min(int(round(math.hypot(vn, ve) * 100)), 65535),
        ver_velocity=max(-32768, min(32767, int(round(-vd * 100)))),
        callsign=name[:8].encode("ascii", "replace"),
        emitter_type=ADSB_EMITTER_UAV,
        tslc=0,
        flags=ADSB_FLAGS,
        squawk=0,
    )
