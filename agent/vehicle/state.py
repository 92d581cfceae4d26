"""What the agent knows about its vehicle: frozen snapshots built from MAVLink telemetry."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

NAN = math.nan


class LandedState(IntEnum):
    """MAV_LANDED_STATE, from EXTENDED_SYS_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class Home:
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL


@dataclass(frozen=True)
class VehicleState:
    """The latest state of one vehicle. Ages are measured when the snapshot is taken.

    Positions are NaN until the first GLOBAL_POSITION_INT. ``alt_m`` is AMSL (the swarm
    origin's datum); ``relative_alt_m`` is above home. Velocities are NED m/s.
    """

    sysid: int
    autopilot: str
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    vel_ned_mps: tuple[float, float, float]
    heading_deg: float
    armed: bool
    mode: str
    landed_state: LandedState
    system_status: int  # MAV_STATE from HEARTBEAT
    home: Home | None
    ready_to_arm: bool | None  # SYS_STATUS pre-arm check bit; None if the vehicle does not report it
    position_stamp_s: float  # time.time() when the position arrived (NaN before any)
    heartbeat_age_s: float  # wall seconds since the last HEARTBEAT
    link_alive: bool
    gps_fix_type: int | None = None  # GPS_RAW_INT's GPS_FIX_TYPE; None before the first
    ekf_ready: bool | None = None  # estimator_position_ok(); None before the first report

    @property
    def has_position(self) -> bool:
        return math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg) and math.isfinite(self.alt_m)

    @property
    def in_air(self) -> bool:
        """Armed and off the ground by the autopilot's landed state; by its height above home
        (over 0.5 m) when it does not report one."""
        if not self.armed:
            return False
        if self.landed_state == LandedState.UNDEFINED:
            return self.relative_alt_m > 0.5  # NaN (no position) -> False
        return self.landed_state in (LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING)


def takeoff_tolerance_m(alt_m: float) -> float:
    """How near its takeoff altitude (above home) a vehicle counts as arrived: max(0.5 m, 10 %)."""
    return max(0.5, 0.1 * alt_m)


@dataclass(frozen=True)
class Position:
    """One GLOBAL_POSITION_INT, decoded to SI units."""

    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    vel_ned_mps: tuple[float, float, float]
    heading_deg: float


def position_from_global_position_int(msg) -> Position | None:
    """Decode GLOBAL_POSITION_INT; None for a fix-less (0, 0) or out-of-range position."""
    lat_deg, lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
    if (msg.lat == 0 and msg.lon == 0) or abs(lat_deg) > 90.0 or abs(lon_deg) > 180.0:
        return None
    heading_deg = NAN if msg.hdg == 65535 else msg.hdg * 0.01
    return Position(
        time_boot_ms=int(msg.time_boot_ms),
        lat_deg=lat_deg,
        lon_deg=lon_deg,
        alt_m=msg.alt * 1e-3,
        relative_alt_m=msg.relative_alt * 1e-3,
        vel_ned_mps=(msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01),
        heading_deg=heading_deg,
    )


# Flags EKF_STATUS_REPORT (ArduPilot) and ESTIMATOR_STATUS (PX4) share: an absolute horizontal
# position (16), constant-position mode (128, no GPS use yet), EKF uninitialised (1024) /
# GPS glitch (1024).
_POS_HORIZ_ABS = 16
_NOT_READY = 128 | 1024


def estimator_position_ok(flags: int) -> bool:
    """Whether the autopilot's estimator reports a usable global horizontal position: what
    both autopilots wait for before they arm in a position mode."""
    return bool(flags & _POS_HORIZ_ABS) and not flags & _NOT_READY


def home_from_home_position(msg) -> Home | None:
    if msg.latitude == 0 and msg.longitude == 0:
        return None
    return Home(lat_deg=msg.latitude * 1e-7, lon_deg=msg.longitude * 1e-7, alt_m=msg.altitude * 1e-3)
