"""Intruder tracks a vehicle has heard as ADSB_VEHICLE, as an ADS-B receiver keeps them.

A track is fresh for ``TRACK_TIMEOUT_S`` wall seconds after its last report (ArduPilot's
AP_ADSB drops a vehicle after 5 s); fresh tracks are streamed, stale ones forgotten.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

TRACK_TIMEOUT_S = 5.0
MAX_TRACKS = 50  # AP_ADSB's default list size


@dataclass
class Track:
    msg: Any          # the last ADSB_VEHICLE heard for this ICAO address
    heard_s: float
    source: tuple[str, int]


class TrackTable:
    def __init__(self, timeout_s: float = TRACK_TIMEOUT_S) -> None:
        self.timeout_s = timeout_s
        self._tracks: dict[int, Track] = {}

    def __len__(self) -> int:
        return len(self._tracks)

    def update(self, msg, now_s: float, source: tuple[str, int]) -> Track | None:
        """Record a report; None if it is unusable (no position) or the table is full."""
        if not (-900_000_000 <= msg.lat <= 900_000_000 and -1_800_000_000 <= msg.lon <= 1_800_000_000):
            return None
        if not math.isfinite(msg.ICAO_address):
            return None
        if msg.ICAO_address not in self._tracks and len(self._tracks) >= MAX_TRACKS:
            self.expire(now_s)
            if len(self._tracks) >= MAX_TRACKS:
                return None
        track = Track(msg, now_s, source)
        self._tracks[msg.ICAO_address] = track
        return track

    def fresh(self, now_s: float) -> list[Track]:
        return [t for t in self._tracks.values() if now_s - t.heard_s <= self.timeout_s]

    def expire(self, now_s: float) -> None:
        for icao in [i for i, t in self._tracks.items() if now_s - t.heard_s > self.timeout_s]:
            del self._tracks[icao]
