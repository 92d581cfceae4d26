"""Vehicle state -> swarm frame (NED metres about the swarm origin).

Always from the global position: LOCAL_POSITION_NED's origin is wherever each autopilot
first got a fix, so two real vehicles' local frames do not agree.
"""

from __future__ import annotations

import numpy as np

from agent.maths.geodesy import global_to_ned, ned_to_global
from agent.vehicle.state import VehicleState


def swarm_position_ned(state: VehicleState, origin) -> np.ndarray:
    """(north, east, down) metres of the vehicle about ``origin = (lat_deg, lon_deg, alt_m AMSL)``."""
    return global_to_ned(state.lat_deg, state.lon_deg, state.alt_m, origin)


def swarm_velocity_ned(state: VehicleState) -> np.ndarray:
    """NED velocity; the swarm frame is parallel to every vehicle's NED frame (flat earth)."""
    return np.asarray(state.vel_ned_mps, dtype=float)


def swarm_down_to_alt_m(down_m: float, origin) -> float:
    """AMSL altitude of a swarm-frame down coordinate (for ``set_velocity_ned(alt_m=...)``)."""
    return float(ned_to_global(np.array([0.0, 0.0, down_m]), origin)[2])
