"""ADS-B traffic reported by the vehicle (ADSB_VEHICLE), as obstacle tracks."""

from __future__ import annotations

import math
from dataclasses import dataclass

ADSB_FLAGS_VALID_COORDS = 1
ADSB_FLAGS_VALID_ALTITUDE = 2
ADSB_FLAGS_VALID_HEADING = 4
ADSB_FLAGS_VALID_VELOCITY = 8


@dataclass(frozen=True)
class AdsbTrack:
    """One aircraft. ``alt_m`` is NaN when the report has no valid altitude;
    ``vel_ned_mps`` is zero when it has no valid heading and velocity."""

    icao_address: int
    callsign: str
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned_mps: tuple[float, float, float]
    stamp_s: float  # time.time() of receipt, minus the report's own age (tslc)


def track_from_adsb_vehicle(msg, now_s: float) -> AdsbTrack | None:
    """Decode ADSB_VEHICLE; None without valid coordinates."""
    if not msg.flags & ADSB_FLAGS_VALID_COORDS:
        return None
    lat_deg, lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
    if abs(lat_deg) > 90.0 or abs(lon_deg) > 180.0:
        return None
    alt_m = msg.altitude * 1e-3 if msg.flags & ADSB_FLAGS_VALID_ALTITUDE else math.nan
    vel = (0.0, 0.0, 0.0)
    if msg.flags & ADSB_FLAGS_VALID_VELOCITY and msg.flags & ADSB_FLAGS_VALID_HEADING:
        speed_mps = msg.hor_velocity * 0.01
        heading = math.radians(msg.heading * 0.01)
        vel = (speed_mps * math.cos(heading), speed_mps * math.sin(heading), -msg.ver_velocity * 0.01)
    callsign = msg.callsign.decode("ascii", "replace") if isinstance(msg.callsign, bytes) else str(msg.callsign)
    return AdsbTrack(
        icao_address=int(msg.ICAO_address),
        callsign=callsign.strip("\x00 "),
        lat_deg=lat_deg,
        lon_deg=lon_deg,
        alt_m=alt_m,
        vel_ned_mps=vel,
        stamp_s=now_s - float(msg.tslc),
    )
