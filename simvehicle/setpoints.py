"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT -> :class:`~simvehicle.flight.Setpoint`.

Pure functions of the message and the vehicle's frame references. The type_mask decides which
of position, velocity and acceleration are used: per axis on PX4, per group on ArduCopter.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from simvehicle import mission as mi
from simvehicle.flight import FlightController, Setpoint

M = mavlink2
_POS_IGNORE = (1, 2, 4)
_VEL_IGNORE = (8, 16, 32)
_ACC_IGNORE = (64, 128, 256)
_YAW_IGNORE = 1024
_YAW_RATE_IGNORE = 2048


def _vector(values, mask: int, bits: tuple[int, int, int], per_axis: bool) -> np.ndarray | None:
    """The components of a setpoint group that its type_mask keeps, or None when all three
    bits are set. Per axis (PX4) an ignored axis becomes NaN; per group (ArduCopter) a
    partly set mask uses all three, as ArduCopter does. Non-finite used values: None."""
    ignored = [bool(mask & b) for b in bits]
    if all(ignored):
        return None
    arr = np.array(values, dtype=float)
    if not np.all(np.isfinite(arr[[not i for i in ignored]])):
        return None
    if per_axis:
        arr[ignored] = math.nan
    return arr


def _decode_common(msg, per_axis: bool, flight: FlightController, pos_fleet: np.ndarray | None,
                   rotate_yaw: float | None) -> Setpoint | None:
    mask = int(msg.type_mask)
    vel = _vector((msg.vx, msg.vy, msg.vz), mask, _VEL_IGNORE, per_axis)
    acc = _vector((msg.afx, msg.afy, msg.afz), mask, _ACC_IGNORE, per_axis)
    if rotate_yaw is not None:
        c, s = math.cos(rotate_yaw), math.sin(rotate_yaw)
        for v in (vel, acc):
            if v is not None:
                v[0], v[1] = c * v[0] - s * v[1], s * v[0] + c * v[1]
    yaw = None if mask & _YAW_IGNORE or not math.isfinite(msg.yaw) else float(msg.yaw)
    yaw_rate = None if mask & _YAW_RATE_IGNORE or not math.isfinite(msg.yaw_rate) else float(msg.yaw_rate)
    if pos_fleet is None and vel is None and acc is None and yaw is None and yaw_rate is None:
        return None
    return Setpoint(pos_fleet, vel, acc, yaw, yaw_rate, mask)


def decode_local_setpoint(msg, flight: FlightController, per_axis: bool) -> Setpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED -> Setpoint in the fleet frame, or None if unusable."""
    frame = int(msg.coordinate_frame)
    if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                     M.MAV_FRAME_BODY_OFFSET_NED):
        return None
    body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
    yaw = flight.yaw_rad if body else None
    pos = _vector((msg.x, msg.y, msg.z), int(msg.type_mask), _POS_IGNORE, per_axis)
    if pos is not None:
        if body:
            c, s = math.cos(yaw), math.sin(yaw)
            pos[0], pos[1] = c * pos[0] - s * pos[1], s * pos[0] + c * pos[1]
        origin = flight.ekf_origin_ned if frame == M.MAV_FRAME_LOCAL_NED else flight.pos
        pos = pos + origin
    return _decode_common(msg, per_axis, flight, pos, yaw)


def decode_global_setpoint(msg, flight: FlightController, per_axis: bool) -> Setpoint | None:
    """SET_POSITION_TARGET_GLOBAL_INT -> Setpoint in the fleet frame, or None if unusable."""
    frame = int(msg.coordinate_frame)
    if frame not in mi.GLOBAL_FRAMES:
        return None
    mask = int(msg.type_mask)
    pos = None
    keep = _vector((msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt), mask, _POS_IGNORE, per_axis)
    if keep is not None:
        lat, lon, alt = keep
        if frame in mi.RELATIVE_FRAMES and math.isfinite(alt):
            alt += flight.home[2] if flight.home else flight.fleet.global_position(flight.row)[2]
        here = flight.pos
        ned = flight.fleet.to_ned(lat if math.isfinite(lat) else 0.0, lon if math.isfinite(lon) else 0.0,
                                  alt if math.isfinite(alt) else 0.0)
        pos = np.where(np.isfinite([lat, lon, alt]), ned, math.nan if per_axis else here)
    return _decode_common(msg, per_axis, flight, pos, None)
