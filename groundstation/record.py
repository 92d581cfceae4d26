"""Recording a flight: one .tlog per vehicle, a JSON-lines log of the swarm bus, a manifest.

A recording directory holds

- ``uav-<id>.tlog``: every MAVLink frame the vehicle sent us, in the standard telemetry-log
  layout (an 8-byte big-endian microsecond Unix timestamp before each raw frame) that
  pymavlink's ``mavutil.mavlink_connection(path)``, ``mavlogdump.py`` and MAVExplorer read;
- ``swarm.jsonl`` (with a bus): one JSON object per line, ``{"t": receive time, "key": ...,
  "payload": {...}}`` for every valid payload on the swarm's keys, and once a second
  ``{"t": ..., "metrics": {...}}`` computed from the freshest UAV states. The payload is the
  JSON its sender put on the bus, once the bus has checked it (SwarmBus.on_published): this
  stack's encoder writes compact JSON with every field, so a payload reads as
  ``agent.bus.payloads.encode`` writes it; one with a line break or non-ASCII text in it is
  written in that form instead;
- ``manifest.json``: which file belongs to which vehicle, the swarm and its origin.

Each record reaches the file in one ``write(2)`` on an O_APPEND descriptor, as it arrives:
a recorder that is killed leaves files that end with their last complete record.
"""

from __future__ import annotations

import asyncio
import json
import os
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.errors import GroundStationError
from groundstation.vehicle_link import VehicleLink, VehicleLinkError

TLOG_STAMP = struct.Struct(">Q")
MANIFEST = "manifest.json"
SWARM_LOG = "swarm.jsonl"
METRICS_PERIOD_S = 1.0
STATE_FRESH_S = 2.0
MAX_PENDING_FRAMES = 1000
STREAMING_WAIT_S = 2.0  # how long to look for positions before asking a vehicle to stream


class RecordingError(GroundStationError):
    """A recording that cannot be made or read."""


def tlog_name(sysid: int) -> str:
    return f"uav-{sysid}.tlog"


class AppendFile:
    """A file that takes whole records, each in one write(2), straight to the kernel."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._lock = threading.Lock()  # bus callbacks run on Zenoh threads
        self.records = 0

    def write(self, record: bytes) -> None:
        with self._lock:
            if self._fd < 0:
                return  # a late bus callback after the recording stopped
            view = memoryview(record)
            while view:  # a regular file takes it all at once unless the disk is full
                view = view[os.write(self._fd, view):]
            self.records += 1

    def close(self) -> None:
        with self._lock:
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1


class TlogWriter(AppendFile):
    def write_frame(self, frame: bytes, t_s: float) -> None:
        self.write(TLOG_STAMP.pack(int(t_s * 1e6)) + frame)


@dataclass
class _VehicleTap:
    """Frames of one vehicle, held back until its sysid names the file."""

    out_dir: Path
    link: VehicleLink | None = None
    writer: TlogWriter | None = None
    pending: list[tuple[float, bytes]] = field(default_factory=list)

    def on_frame(self, frame: bytes) -> None:
        now = time.time()
        if self.writer is None:
            if self.link.sysid is None:
                if len(self.pending) < MAX_PENDING_FRAMES:
                    self.pending.append((now, frame))
                return
            self.writer = TlogWriter(self.out_dir / tlog_name(self.link.sysid))
            for t_s, old in self.pending:
                self.writer.write_frame(old, t_s)
            self.pending.clear()
        self.writer.write_frame(frame, now)


def _write_manifest(out_dir: Path, manifest: dict) -> None:
    tmp = out_dir / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, out_dir / MANIFEST)  # a reader sees the old or the new one, never half


def prepare_out_dir(out: str | Path) -> Path:
    out_dir = Path(out)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise RecordingError(f"{out_dir} is not empty: record into a new directory")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(f"cannot create {out_dir}: {exc}") from exc
    return out_dir


class SwarmLog:
    """The bus side: every valid payload as a JSON line, and metrics once a second."""

    def __init__(self, path: Path, formation_offsets: np.ndarray | None = None) -> None:
        self.file = AppendFile(path)
        self._states: dict[int, tuple[float, object]] = {}
        self._offsets = formation_offsets
        self._lock = threading.Lock()

    def _line(self, obj: dict) -> None:
        self.file.write((json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n").encode())

    def on_payload(self, key: str, payload, data: bytes, recv_s: float) -> None:
        """Log ``payload``, received on ``key`` as ``data`` (its wire bytes, checked)."""
        from agent.bus.payloads import FormationSetting, UavState, encode

        if not data.isascii() or b"\n" in data or b"\r" in data:
            # a line break would cut the line (text-mode readers break at \r too, str.splitlines
            # at some non-ASCII characters); our own encoder never writes either
            data = encode(payload)
        # what json.dumps of {"t", "key", "payload"} writes, the payload's JSON spliced in as
        # it came: encode + json.loads + json.dumps again cost 126 of the 270 us a UavState
        # took here (measured)
        self.file.write(b'{"t":%s,"key":%s,"payload":%s}\n' % (
            repr(recv_s).encode(), json.dumps(key).encode(), data))
        with self._lock:
            if isinstance(payload, UavState):
                self._states[payload.id] = (recv_s, payload)
            elif isinstance(payload, FormationSetting):
                self._offsets = np.array(payload.offsets_ned_m, dtype=float)

    def on_intruder_clear(self, key: str, recv_s: float) -> None:
        self._line({"t": recv_s, "key": key, "deleted": True})

    def write_metrics(self, now_s: float) -> dict | None:
        from agent.maths.metrics import aggregation_coefficient, formation_error, min_separation

        with self._lock:
            fresh = {i: s for i, (t, s) in self._states.items()
                     if now_s - t <= STATE_FRESH_S and s.pos_ned_m is not None}  # in the swarm frame
            offsets = self._offsets
        if not fresh:
            return None
        ids = sorted(fresh)
        x = np.array([fresh[i].pos_ned_m for i in ids], dtype=float)
        metrics = {
            "ids": ids,
            # the paper's C is planar: north, east
            "aggregation_C": aggregation_coefficient(x[:, :2]),
            "min_separation_m": min_separation(x) if len(ids) > 1 else None,
            "modes": [fresh[i].mode for i in ids],
        }
        if offsets is not None and max(ids) <= len(offsets):
            f = offsets[np.array(ids) - 1]
            metrics["formation_error_m"] = formation_error(x[:, : f.shape[1]], f)
        self._line({"t": now_s, "metrics": metrics})
        return metrics


async def record(
    urls: list[str],
    out_dir: Path,
    *,
    stop: asyncio.Event,
    bus=None,
    origin: tuple[float, float, float] | None = None,
    stream_rate_hz: float = 10.0,
    connect_timeout_s: float = 10.0,
    say: Callable[[str], None] = print,
    status_period_s: float = 5.0,
    signing_keys: list[bytes | None] | None = None,
    speedup: float = 1.0,
    duration_s: float | None = None,
) -> dict:
    """Record until ``stop`` is set (or for ``duration_s`` once recording); returns the manifest.

    Times in the files are wall-clock; ``speedup`` (simulated seconds per wall second) goes
    into the manifest so that plots can show simulated time.
    """
    manifest: dict = {"version": 1, "started_s": time.time(), "swarm": getattr(bus, "swarm", None),
                      "origin": list(origin) if origin else None, "speedup": float(speedup), "vehicles": []}
    taps = []
    for url, key in zip(urls, signing_keys or [None] * len(urls)):
        tap = _VehicleTap(out_dir)
        tap.link = VehicleLink(url, on_frame=tap.on_frame, signing_key=key)
        taps.append(tap)
    swarm_log = None
    if bus is not None:
        from agent.bus.payloads import encode, key_for

        current = await asyncio.to_thread(bus.fetch_settings)
        formation = current.get("formation")
        swarm_log = SwarmLog(out_dir / SWARM_LOG,
                             np.array(formation.offsets_ned_m, dtype=float) if formation else None)
        for setting in current.values():  # what the swarm ran when the recording began
            swarm_log.on_payload(key_for(bus.swarm, setting), setting, encode(setting), time.time())
        if manifest["origin"] is None and "origin" in current:
            o = current["origin"]
            manifest["origin"] = [o.lat_deg, o.lon_deg, o.alt_m]
        bus.on_published(swarm_log.on_payload, swarm_log.on_intruder_clear)
    _write_manifest(out_dir, manifest)
    try:
        await asyncio.gather(*(tap.link.open() for tap in taps))
        if duration_s is not None:
            asyncio.get_running_loop().call_later(duration_s, stop.set)
        # the launcher waits for this line: from here on nothing is missed
        say(f"recording {len(urls)} vehicle(s) into {out_dir}" + ("" if duration_s else "; Ctrl-C to stop"))

        async def connect(tap: _VehicleTap) -> None:
            try:
                await tap.link.wait_heartbeat(connect_timeout_s)
            except VehicleLinkError as exc:
                say(f"{exc}; still listening")
                while tap.link.sysid is None and not stop.is_set():
                    await tap.link.recv(lambda m: tap.link.sysid is not None, 1.0)
                if tap.link.sysid is None:
                    return
            link = tap.link
            if link.is_ardupilot and stream_rate_hz > 0 and await link.recv(
                    lambda m: m.get_type() == "GLOBAL_POSITION_INT", STREAMING_WAIT_S) is None:
                # ArduPilot streams next to nothing until asked; but a vehicle that streams
                # already (its agent asked) is left alone, as a group request would reset the
                # rates the agent chose on the link they share
                link.send(mavlink2.MAVLink_request_data_stream_message(
                    link.sysid, link.compid, mavlink2.MAV_DATA_STREAM_ALL, int(round(stream_rate_hz)), 1))
            manifest["vehicles"].append({"url": str(link.url), "sysid": link.sysid, "tlog": tlog_name(link.sysid)})
            _write_manifest(out_dir, manifest)
            say(f"recording vehicle {link.sysid} ({link.url}) to {out_dir / tlog_name(link.sysid)}")
            link.stop_keeping()  # the tap writes every frame; no message is wanted from here on

        async def status() -> None:
            while not stop.is_set():
                try:
                    await asyncio.wait_for(stop.wait(), status_period_s)
                except asyncio.TimeoutError:
                    counts = ", ".join(f"{t.link.sysid}: {t.writer.records if t.writer else 0}" for t in taps)
                    say(f"frames so far: {counts}")

        async def metrics() -> None:
            while not stop.is_set():
                try:
                    await asyncio.wait_for(stop.wait(), METRICS_PERIOD_S)
                except asyncio.TimeoutError:
                    swarm_log.write_metrics(time.time())

        jobs = [connect(t) for t in taps] + [status()] + ([metrics()] if swarm_log else [])
        await asyncio.gather(*jobs)
    finally:
        await asyncio.gather(*(tap.link.close() for tap in taps), return_exceptions=True)
        for tap in taps:
            if tap.writer is not None:
                tap.writer.close()
        if swarm_log is not None:
            swarm_log.file.close()
    manifest["stopped_s"] = time.time()
    _write_manifest(out_dir, manifest)
    return manifest
