"""RecentTracks: the newest track per key, bounded in age and number."""

from dataclasses import dataclass

import pytest

from agent.tracks import RecentTracks


@dataclass(frozen=True)
class Track:
    stamp_s: float
    tag: str = ""


def test_newest_per_key_and_stale_ones_forgotten():
    tracks: RecentTracks[str, Track] = RecentTracks(8)
    tracks.put("hawk", Track(10.0, "first"))
    tracks.put("hawk", Track(11.0, "second"))
    tracks.put("crow", Track(5.0))
    assert tracks.since(0.0) == {"hawk": Track(11.0, "second"), "crow": Track(5.0)}
    assert tracks.since(6.0) == {"hawk": Track(11.0, "second")}
    assert len(tracks) == 1  # crow is gone for good, not just left out
    tracks.pop("hawk")
    tracks.pop("never-seen")
    assert tracks.since(0.0) == {}


def test_a_flood_of_names_keeps_the_newest_max_tracks():
    tracks: RecentTracks[str, Track] = RecentTracks(16)
    for k in range(10_000):
        tracks.put(f"name-{k}", Track(float(k)))
    kept = tracks.since(0.0)
    assert len(kept) == 16 and set(kept) == {f"name-{k}" for k in range(10_000 - 16, 10_000)}
    assert tracks.evicted == 10_000 - 16
    # a track stamped far in the future stays the newest; the cap still holds
    tracks.put("forever", Track(1e12))
    assert len(tracks) == 16 and "forever" in tracks.since(0.0)


def test_at_least_one_track():
    with pytest.raises(ValueError):
        RecentTracks(0)
