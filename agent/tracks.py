"""The newest track of each obstacle (intruder tracks from the bus, ADS-B traffic from the
vehicle), bounded in age and in number.

Tracks arrive from outside, keyed by a name or an ICAO address: without a bound, whoever may
send them could fill an agent's memory with names. Stale tracks are forgotten when asked for
the current ones; past ``max_tracks`` the stalest one goes (counted in ``evicted``).
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Generic, Protocol, TypeVar


class Stamped(Protocol):
    @property
    def stamp_s(self) -> float: ...


K = TypeVar("K", bound=Hashable)
T = TypeVar("T", bound=Stamped)


class RecentTracks(Generic[K, T]):
    def __init__(self, max_tracks: int) -> None:
        if max_tracks < 1:
            raise ValueError(f"max_tracks must be at least 1, got {max_tracks}")
        self.max_tracks = max_tracks
        self.evicted = 0
        self._tracks: dict[K, T] = {}

    def put(self, key: K, track: T) -> None:
        """Keep ``track`` as the newest of ``key``."""
        self._tracks[key] = track
        if len(self._tracks) > self.max_tracks:
            stalest = min(self._tracks, key=lambda k: self._tracks[k].stamp_s)
            del self._tracks[stalest]
            self.evicted += 1

    def pop(self, key: K) -> None:
        self._tracks.pop(key, None)

    def since(self, oldest_s: float) -> dict[K, T]:
        """The tracks stamped at or after ``oldest_s``; older ones are forgotten."""
        for key in [k for k, t in self._tracks.items() if t.stamp_s < oldest_s]:
            del self._tracks[key]
        return dict(self._tracks)

    def __len__(self) -> int:
        return len(self._tracks)
