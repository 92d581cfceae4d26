"""Reading a recording back (see :mod:`groundstation.record`) into plain arrays.

Tlogs are read record by record: the frame header gives the record's length, pymavlink's v2
parser decodes (and CRC-checks) the frames wanted, and a file cut short by a kill ends
cleanly at its last complete record. A damaged swarm-log line is skipped and counted.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.bus.payloads import UavState
from agent.maths.geodesy import global_to_ned
from groundstation.record import MANIFEST, SWARM_LOG, TLOG_STAMP, RecordingError


_V2_MAGIC, _V1_MAGIC = 0xFD, 0xFE
_MSG_IDS = {cls.msgname: msgid for msgid, cls in mavlink2.mavlink_map.items()}


def read_tlog(path: str | Path, types: set[str] | None = None) -> Iterator[tuple[float, object]]:
    """(timestamp_s, message) for every complete, valid frame of a tlog, in order.

    With ``types``, frames of other messages are stepped over by their header (length and
    message id) without being decoded: plots need two message types out of dozens.
    """
    wanted = None if types is None else {_MSG_IDS[t] for t in types}
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    with open(path, "rb") as f:
        while True:
            stamp = f.read(TLOG_STAMP.size + 1)
            if len(stamp) < TLOG_STAMP.size + 1:
                return
            t_s = TLOG_STAMP.unpack(stamp[:-1])[0] / 1e6
            magic = stamp[-1]
            if magic == _V2_MAGIC:
                header = f.read(9)
                if len(header) < 9:
                    return
                size = 12 + header[0] + (mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN
                                         if header[1] & mavlink2.MAVLINK_IFLAG_SIGNED else 0)
                msgid = header[6] | header[7] << 8 | header[8] << 16
            elif magic == _V1_MAGIC:
                header = f.read(5)
                if len(header) < 5:
                    return
                size, msgid = 8 + header[0], header[4]
            else:
                return  # not a frame where one must start: the rest cannot be trusted
            rest = size - 1 - len(header)
            if wanted is not None and msgid not in wanted:
                if len(f.read(rest)) < rest:
                    return
                continue
            body = f.read(rest)
            if len(body) < rest:
                return  # the last record was cut short
            msg = mav.parse_char(bytes([magic]) + header + body)
            if msg is not None and msg.get_type() != "BAD_DATA":
                yield t_s, msg


@dataclass(frozen=True)
class VehicleTrack:
    """One vehicle's GLOBAL_POSITION_INT samples in the swarm frame, and its mode changes.

    Times are when the recorder received them, not the vehicle's time_boot_ms: simulated
    vehicles are separate processes whose clocks slip behind wall time x speedup differently
    on a loaded machine (6 % over a compose demo on two cores), so only the wall clock puts
    two of them at the same moment.
    """

    sysid: int
    t_s: np.ndarray  # (K,) wall seconds
    pos_ned_m: np.ndarray  # (K, 3)
    vel_ned_mps: np.ndarray  # (K, 3)
    mode_t_s: np.ndarray  # (M,) times of HEARTBEATs
    custom_mode: np.ndarray  # (M,)


@dataclass(frozen=True)
class SwarmSeries:
    """What the swarm log holds: metrics over time and each UAV's controller mode over time."""

    t_s: np.ndarray
    formation_error_m: np.ndarray  # NaN where unknown
    aggregation_C: np.ndarray
    min_separation_m: np.ndarray
    modes: dict[int, tuple[np.ndarray, list[str]]] = field(default_factory=dict)  # id -> (t, mode)
    formations: list[tuple[float, np.ndarray]] = field(default_factory=list)  # (t, offsets (N, dim))
    bad_lines: int = 0


@dataclass(frozen=True)
class Recording:
    directory: Path
    origin: tuple[float, float, float]
    tracks: dict[int, VehicleTrack]
    swarm: SwarmSeries | None
    manifest: dict
    speedup: float  # simulated seconds per wall second of the run


def _track(sysid: int, path: Path, origin) -> VehicleTrack:
    t, lat, lon, alt, vel, mode_t, modes = [], [], [], [], [], [], []
    for t_s, msg in read_tlog(path, {"GLOBAL_POSITION_INT", "HEARTBEAT"}):
        if msg.get_srcSystem() != sysid:
            continue
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT":
            t.append(t_s)
            lat.append(msg.lat / 1e7)
            lon.append(msg.lon / 1e7)
            alt.append(msg.alt / 1000.0)
            vel.append((msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0))
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            mode_t.append(t_s)
            modes.append(msg.custom_mode)
    pos = global_to_ned(np.array(lat), np.array(lon), np.array(alt), origin) if t else np.zeros((0, 3))
    return VehicleTrack(sysid, np.array(t), pos.reshape(-1, 3), np.array(vel).reshape(-1, 3),
                        np.array(mode_t), np.array(modes, dtype=int))


def _first_position(path: Path, sysid: int) -> tuple[float, float, float] | None:
    for _t, msg in read_tlog(path, {"GLOBAL_POSITION_INT"}):
        if msg.get_type() == "GLOBAL_POSITION_INT" and msg.get_srcSystem() == sysid:
            return (msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0)
    return None


def _swarm_series(path: Path) -> SwarmSeries:
    t, fe, c, sep = [], [], [], []
    modes: dict[int, tuple[list[float], list[str]]] = {}
    formations: list[tuple[float, np.ndarray]] = []
    bad = 0
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            try:
                rec = json.loads(line)
                if "metrics" in rec:
                    m = rec["metrics"]
                    t.append(float(rec["t"]))
                    fe.append(np.nan if m.get("formation_error_m") is None else float(m["formation_error_m"]))
                    c.append(float(m["aggregation_C"]))
                    sep.append(np.nan if m.get("min_separation_m") is None else float(m["min_separation_m"]))
                elif rec.get("payload", {}).get("type") == "state":
                    p = rec["payload"]
                    times, names = modes.setdefault(int(p["sender"]), ([], []))
                    times.append(float(rec["t"]))
                    names.append(str(p.get("mode", UavState.mode)))  # a sender may leave the default out
                elif rec.get("payload", {}).get("type") == "formation":
                    formations.append((float(rec["t"]), np.array(rec["payload"]["offsets_ned_m"], dtype=float)))
            except (ValueError, KeyError, TypeError, AttributeError):
                bad += 1  # a line cut by a kill, or one that is not ours
    formations.sort(key=lambda tf: tf[0])
    return SwarmSeries(np.array(t), np.array(fe), np.array(c), np.array(sep),
                       {i: (np.array(ts), ns) for i, (ts, ns) in modes.items()}, formations, bad)


def load_recording(directory: str | Path, origin=None, speedup: float | None = None) -> Recording:
    """Everything in a recording directory; the origin defaults to the manifest's, else the
    first position of the lowest UAV id; the speedup to the manifest's, else 1."""
    d = Path(directory)
    try:
        manifest = json.loads((d / MANIFEST).read_text())
    except FileNotFoundError:
        raise RecordingError(f"{d} is not a recording: no {MANIFEST}") from None
    except (OSError, ValueError) as exc:
        raise RecordingError(f"{d / MANIFEST}: {exc}") from exc
    vehicles = {int(v["sysid"]): d / v["tlog"] for v in manifest.get("vehicles", [])}
    vehicles = {i: p for i, p in vehicles.items() if p.exists()}
    if origin is None and manifest.get("origin"):
        origin = tuple(manifest["origin"])
    if origin is None:
        origin = next((o for i in sorted(vehicles) if (o := _first_position(vehicles[i], i))), None)
    if origin is None:
        raise RecordingError(f"{d}: no vehicle position recorded, and no origin given")
    if speedup is None:
        speedup = manifest.get("speedup", 1.0)
    if isinstance(speedup, bool) or not isinstance(speedup, (int, float)) or not speedup > 0:
        raise RecordingError(f"{d}: speedup must be a positive number, got {speedup!r}")
    tracks = {i: _track(i, p, origin) for i, p in sorted(vehicles.items())}
    swarm = _swarm_series(d / SWARM_LOG) if (d / SWARM_LOG).exists() else None
    return Recording(d, tuple(origin), tracks, swarm, manifest, float(speedup))


@dataclass(frozen=True)
class Gridded:
    """Every tracked vehicle on one time grid (only where all have samples: no extrapolation)."""

    ids: list[int]
    t_s: np.ndarray  # (T,) Unix seconds
    pos_ned_m: np.ndarray  # (T, N, 3)
    vel_ned_mps: np.ndarray  # (T, N, 3)


def on_grid(rec: Recording, period_s: float = 0.2) -> Gridded:
    tracks = [tr for _i, tr in sorted(rec.tracks.items()) if len(tr.t_s) > 1]
    if not tracks:
        raise RecordingError(f"{rec.directory}: no vehicle has two positions recorded")
    start = max(tr.t_s[0] for tr in tracks)
    stop = min(tr.t_s[-1] for tr in tracks)
    if stop - start < period_s:
        raise RecordingError(f"{rec.directory}: the vehicles' recordings do not overlap in time")
    grid = np.arange(start, stop, period_s)

    def interp(arrays) -> np.ndarray:
        return np.stack([np.stack([np.interp(grid, tr.t_s, a[:, k]) for k in range(3)], axis=1)
                         for tr, a in zip(tracks, arrays)], axis=1)

    return Gridded([tr.sysid for tr in tracks], grid, interp([tr.pos_ned_m for tr in tracks]),
                   interp([tr.vel_ned_mps for tr in tracks]))


def latest_at(times: np.ndarray, values: list, grid: np.ndarray, before=None) -> list:
    """For each grid time the last value logged at or before it (``before`` until the first)."""
    idx = np.searchsorted(np.asarray(times), grid, side="right") - 1
    return [values[k] if k >= 0 else before for k in idx]


def modes_on_grid(swarm: SwarmSeries, ids: list[int], grid: np.ndarray) -> np.ndarray:
    """(T, N) controller mode names ("" where a UAV had reported none yet)."""
    cols = []
    for uav_id in ids:
        times, names = swarm.modes.get(uav_id, (np.zeros(0), []))
        cols.append(latest_at(times, names, grid, before=""))
    return np.array(cols, dtype=object).T.reshape(len(grid), len(ids))


def offsets_on_grid(swarm: SwarmSeries | None, grid: np.ndarray):
    """The formation offsets in force at each grid time (the first known before any), or None."""
    if swarm is None or not swarm.formations:
        return None
    times = np.array([t for t, _ in swarm.formations])
    values = [f for _, f in swarm.formations]
    return latest_at(times, values, grid, before=values[0])
