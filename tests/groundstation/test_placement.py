"""Placing intruders and routes where the swarm is: the centre, the formation's reference
point, an aimed track, moved tracks and missions (groundstation.placement)."""

from __future__ import annotations

import numpy as np
import pytest

from agent.bus.payloads import UavState
from groundstation.errors import GroundStationError
from groundstation.intruders import ScriptedTrack, TrackError
from groundstation.missions import load_mission, route_ned
from groundstation.placement import (
    formation_reference_ned, mission_from, moved, swarm_centre_ned, track_toward,
)
from tests.docker.readme_commands import REPO

ORIGIN = (47.397742, 8.545594, 488.0)


def state(uav_id, pos, armed=True):
    return UavState(id=uav_id, seq=1, stamp_s=1.0, pos_ned_m=tuple(pos), vel_ned_mps=(0.0, 0.0, 0.0),
                    armed=armed)


def test_the_centre_is_the_armed_uavs_mean_position():
    states = [state(1, (70, 0, -10)), state(2, (80, 10, -10)), state(3, (0, 0, 0), armed=False)]
    assert swarm_centre_ned(states) == pytest.approx([75, 5, -10])
    # none armed: all of them
    assert swarm_centre_ned([state(3, (0, 0, 0), armed=False), state(4, (2, 2, 0), armed=False)]) == \
        pytest.approx([1, 1, 0])
    with pytest.raises(GroundStationError, match="centre"):
        swarm_centre_ned([])


def test_the_reference_point_is_where_the_offsets_place_the_uavs():
    offsets = np.array([[0.0, 0.0], [-2.0, -2.0], [-2.0, 2.0]])
    ref = np.array([60.0, 5.0, -10.0])
    states = [state(i + 1, ref + np.append(o, 0.0)) for i, o in enumerate(offsets)]
    assert formation_reference_ned(states, offsets) == pytest.approx(ref)


def test_a_track_toward_the_swarm_passes_through_its_centre():
    centre = np.array([75.0, 5.0, -10.0])
    track = moved(track_toward(distance_m=60, speed_mps=4, bearing_deg=270), centre)
    start, vel = track.at(0.0)
    assert start == pytest.approx(centre + [0, -60, 0], abs=1e-9)  # from the west, level
    assert vel == pytest.approx([0, 4, 0], abs=1e-9)
    assert track.at(15.0)[0] == pytest.approx(centre, abs=1e-9)
    assert track.duration_s == pytest.approx(30.0)  # as far beyond
    with pytest.raises(TrackError, match="--speed"):
        track_toward(distance_m=60, speed_mps=0, bearing_deg=0)
    with pytest.raises(TrackError, match="--from-distance"):
        track_toward(distance_m=float("nan"), speed_mps=4, bearing_deg=0)


def test_a_scripted_track_moves_by_the_centre():
    track = ScriptedTrack(np.array([0.0, 10.0]), np.array([[0.0, -40.0, 0.0], [0.0, 40.0, 0.0]]))
    there = moved(track, [80.0, 0.0, -10.0])
    assert there.at(5.0)[0] == pytest.approx([80.0, 0.0, -10.0])
    assert there.at(5.0)[1] == pytest.approx(track.at(5.0)[1])


@pytest.mark.parametrize("name", ["route.plan", "route.waypoints"])
def test_the_example_route_starts_where_the_swarm_is(name):
    mission = load_mission(REPO / "examples" / name)
    here = route_ned(mission, ORIGIN)
    there = route_ned(mission_from(mission, [80.0, -3.0, -10.0], ORIGIN), ORIGIN)
    assert there[0, :2] == pytest.approx([80.0, -3.0], abs=0.02)
    # the same shape, the altitudes as written
    assert there[:, :2] - there[0, :2] == pytest.approx(here[:, :2] - here[0, :2], abs=0.02)
    assert there[:, 2] == pytest.approx(here[:, 2])
