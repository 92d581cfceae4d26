"""Placing an intruder or a route relative to where the swarm is now.

An operator who says "send an intruder at the swarm" or "fly this route from here" means where
the swarm is, not the swarm origin: a scenario or an earlier route may have left the swarm far
from it. Both come from the UAVs' newest states on the bus (the armed ones when any are: a UAV
left on the ground elsewhere is not where the swarm is): the centre is their mean position, the
formation's reference point (what a route's waypoints place) their mean position less their
formation offsets.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import replace

import numpy as np

from groundstation.errors import GroundStationError
from groundstation.intruders import ScriptedTrack, StraightTrack, TrackError

STATES_WAIT_S = 5.0  # a state comes every control period (0.5 s): this is many of them


def swarm_centre_ned(states: Iterable) -> np.ndarray:
    """(3,) NED metres: the mean position of the armed UAVs' states, else of all of them."""
    states = list(states)
    armed = [s for s in states if s.armed]
    chosen = armed or states
    if not chosen:
        raise GroundStationError("no UAV reports a position on the bus, so the swarm's centre "
                                 "is unknown (is the swarm running, with an origin set?)")
    return np.mean(np.array([s.pos_ned_m for s in chosen], dtype=float), axis=0)


def current_centre(swarm, wait_s: float = STATES_WAIT_S) -> np.ndarray:
    """The centre of the swarm seen by ``swarm`` (a SwarmControl), after waiting up to
    ``wait_s`` for every member's state."""
    swarm.require_members()
    swarm.wait_states(wait_s)
    return swarm_centre_ned(swarm.states.values())


def formation_reference_ned(states: Iterable, offsets_ned_m) -> np.ndarray:
    """(3,) NED metres: where the formation's reference point is now, the point a route's
    waypoints place (UAV I flies at it plus offset I-1): the mean over the armed UAVs (else
    all) of their position less their offset."""
    offsets = np.asarray(offsets_ned_m, dtype=float)
    offsets = np.pad(offsets, ((0, 0), (0, 3 - offsets.shape[1])))
    states = [s for s in states if 1 <= s.id <= len(offsets)]
    chosen = [s for s in states if s.armed] or states
    if not chosen:
        raise GroundStationError("no UAV of the formation reports a position on the bus")
    pos = np.array([s.pos_ned_m for s in chosen], dtype=float)
    return np.mean(pos - offsets[[s.id - 1 for s in chosen]], axis=0)


def current_reference(swarm, offsets_ned_m, wait_s: float = STATES_WAIT_S) -> np.ndarray:
    """formation_reference_ned of the states ``swarm`` (a SwarmControl) sees."""
    swarm.require_members()
    swarm.wait_states(wait_s)
    return formation_reference_ned(swarm.states.values(), offsets_ned_m)


def track_toward(*, distance_m: float, speed_mps: float, bearing_deg: float,
                 duration_s: float | None = None) -> StraightTrack:
    """A straight track through the point 0 (``moved`` puts it at the swarm's centre): it
    starts ``distance_m`` away on the compass bearing ``bearing_deg`` seen from there, level,
    and flies through it at ``speed_mps``; by default for as long again beyond it."""
    if not (math.isfinite(distance_m) and distance_m > 0):
        raise TrackError(f"--from-distance must be a positive number of metres, got {distance_m}")
    if not (math.isfinite(speed_mps) and speed_mps > 0):
        raise TrackError(f"--speed must be a positive number of m/s, got {speed_mps}")
    if not math.isfinite(bearing_deg):
        raise TrackError(f"--bearing must be a number of degrees, got {bearing_deg}")
    if duration_s is None:
        duration_s = 2.0 * distance_m / speed_mps
    if not duration_s > 0:
        raise TrackError("--duration must be positive")
    b = math.radians(bearing_deg)
    outward = np.array([math.cos(b), math.sin(b), 0.0])
    return StraightTrack(distance_m * outward, -speed_mps * outward, float(duration_s))


def moved(track: StraightTrack | ScriptedTrack, offset_ned_m) -> StraightTrack | ScriptedTrack:
    """``track`` with every position moved by ``offset_ned_m`` (e.g. from the origin to the
    swarm's centre)."""
    offset = np.asarray(offset_ned_m, dtype=float)
    if isinstance(track, StraightTrack):
        return replace(track, start_ned_m=track.start_ned_m + offset)
    return replace(track, points_ned_m=track.points_ned_m + offset)


def mission_from(mission, start_ned_m, origin):
    """``mission`` moved (north and east only: altitudes stay as written) so that its first
    waypoint is at ``start_ned_m``; the rest keep their places relative to the first."""
    from groundstation.missions import offset_copy, route_ned

    route = route_ned(mission, origin)
    if not len(route):
        raise GroundStationError(f"{mission.source}: no waypoint with a position to move to the swarm")
    shift = np.asarray(start_ned_m, dtype=float)[:2] - route[0, :2]
    return offset_copy(mission, shift, origin)
