"""Global (lat, lon, alt) <-> local NED metres about an origin.

The same flat-earth approximation ArduPilot uses for its location offsets (a sphere of the
WGS-84 equatorial radius, longitude scaled by cos(latitude)): exact enough within a few
kilometres of the origin, which is the size of any swarm this stack flies. Every package
converts through these two functions so that a vehicle, its agent and the ground station
agree to the millimetre on where a UAV is.
"""

from __future__ import annotations

import numpy as np

EARTH_RADIUS_M = 6378137.0
_M_PER_DEG = np.pi / 180.0 * EARTH_RADIUS_M


def global_to_ned(lat_deg, lon_deg, alt_m, origin) -> np.ndarray:
    """NED metres of global positions about ``origin = (lat_deg, lon_deg, alt_m)``.

    Inputs broadcast together; the result has a trailing axis of 3 (north, east, down).
    ``alt_m`` and the origin's altitude must share a datum (both AMSL).
    """
    lat0, lon0, alt0 = (float(c) for c in origin)
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    alt = np.asarray(alt_m, dtype=float)
    dlon = (lon - lon0 + 180.0) % 360.0 - 180.0  # shortest way across the antimeridian
    north = (lat - lat0) * _M_PER_DEG
    east = dlon * _M_PER_DEG * np.cos(np.radians(lat0))
    down = alt0 - alt
    return np.stack(np.broadcast_arrays(north, east, down), axis=-1)


def ned_to_global(ned_m, origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`global_to_ned`: (lat_deg, lon_deg, alt_m) of NED points (..., 3)."""
    lat0, lon0, alt0 = (float(c) for c in origin)
    ned = np.asarray(ned_m, dtype=float)
    lat = lat0 + ned[..., 0] / _M_PER_DEG
    lon = lon0 + ned[..., 1] / (_M_PER_DEG * np.cos(np.radians(lat0)))
    lon = (lon + 180.0) % 360.0 - 180.0
    alt = alt0 - ned[..., 2]
    return lat, lon, alt
