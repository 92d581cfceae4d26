"""Telemetry messages built from a vehicle's state, one function per message.

``SENDERS`` maps a MAVLink message id to the function that sends it; the stream scheduler,
REQUEST_MESSAGE and the protocol handlers all go through it. Units follow the MAVLink
definitions (degE7, mm, cm/s, cdeg).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from simvehicle.autopilots.base import FLAG_SAFETY_ARMED
from simvehicle.flight import MISSION_STATE_NO_MISSION

if TYPE_CHECKING:
    from simvehicle.vehicle import SimVehicle

M = mavlink2
MAV_TYPE_QUADROTOR = 2
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
# SYS_STATUS sensor bits: gyro, accel, mag, baro, GPS, angular rate, attitude, yaw,
# z/altitude, xy position, motor outputs, RC, AHRS, battery, pre-arm check.
SENSORS = (1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 8192 | 16384 | 32768 | 65536
           | 2097152 | 33554432)
SENSOR_PREARM = 0x10000000
SENSOR_GEOFENCE = M.MAV_SYS_STATUS_GEOFENCE
CELLS = 4
CELL_FULL_V, CELL_EMPTY_V = 4.2, 3.5
UINT16_MAX = 65535


def _time_boot_ms(v: SimVehicle) -> int:
    return int(v.flight.time_s * 1000.0) & 0xFFFFFFFF


def reported_position(v: SimVehicle) -> tuple[np.ndarray, float, float, float]:
    """Fleet-frame position and (lat, lon, alt) as the GPS reports them (SIM_GPS_NOISE)."""
    pos = v.fleet.pos[v.row]
    lat, lon, alt = v.fleet.global_position(v.row)
    sigma = min(v.params.si("gps_noise_m", 0.0), 100.0)
    if sigma > 0.0:
        noise = v.fleet.rng.normal(0.0, sigma, 3)
        pos = pos + noise
        lat += noise[0] / 111319.49
        lon += noise[1] / (111319.49 * max(math.cos(math.radians(lat)), 1e-6))
        alt -= noise[2]
    return pos, lat, lon, alt


def heartbeat(v: SimVehicle) -> None:
    f = v.flight
    base = f.mode.base_flags | (FLAG_SAFETY_ARMED if f.armed else 0)
    state = MAV_STATE_ACTIVE if f.armed else MAV_STATE_STANDBY
    v.mav.heartbeat_send(MAV_TYPE_QUADROTOR, v.flavour.mav_autopilot, base, f.mode.custom_mode, state)


def _geofence_bits(v: SimVehicle) -> tuple[int, int, int]:
    """MAV_SYS_STATUS_GEOFENCE in (present, enabled, health), as the firmware sets it.

    ArduPilot (GCS_MAVLINK::update_sensor_status_flags with AC_Fence::sys_status_*): present
    when a fence type is configured, which ArduCopter's default FENCE_TYPE 7 (altitude,
    circle, polygon) is; enabled when FENCE_ENABLE is set (and FENCE_ACTION, default RTL, is
    not report-only); healthy unless a fence is breached, whether enabled or not. simvehicle
    enforces no fence, so none is ever breached: the health bit stays set. It matters: MAVProxy
    says "fence breach" when that bit goes from set to clear. PX4's SYS_STATUS (filled from its
    health report) carries no geofence bits at all.
    """
    if not v.flavour.geofence_in_sys_status:
        return 0, 0, 0
    enabled = SENSOR_GEOFENCE if v.params.get("FENCE_ENABLE") else 0
    return SENSOR_GEOFENCE, enabled, SENSOR_GEOFENCE


def sys_status(v: SimVehicle) -> None:
    f = v.flight
    fence_present, fence_enabled, fence_health = _geofence_bits(v)
    health = (SENSORS if f.gps_fix else SENSORS & ~32) | fence_health
    present = SENSORS | SENSOR_PREARM | fence_present
    enabled = SENSORS | SENSOR_PREARM | fence_enabled
    if f.prearm_ok():
        health |= SENSOR_PREARM
    remaining = f.battery_remaining()
    v.mav.sys_status_send(present, enabled, health, 200, _battery_voltage_mv(remaining),
                          1200 if f.armed else 40, int(round(remaining * 100)), 0, 0, 0, 0, 0, 0)


def _battery_voltage_mv(remaining: float) -> int:
    return int(CELLS * 1000 * (CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * remaining))


def gps_raw_int(v: SimVehicle) -> None:
    f = v.flight
    _, lat, lon, alt = reported_position(v)
    vel = v.fleet.vel[v.row]
    speed = math.hypot(vel[0], vel[1])
    cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100)) if speed > 0.1 else UINT16_MAX
    fix = 3 if f.gps_fix else 1
    v.mav.gps_raw_int_send(int(f.time_s * 1e6), fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
                           int(round(alt * 1000)), 121 if f.gps_fix else UINT16_MAX,
                           200 if f.gps_fix else UINT16_MAX, int(round(speed * 100)), cog,
                           10 if f.gps_fix else 0, int(round(alt * 1000)), 300, 400, 50, 0, 0)


def global_position_int(v: SimVehicle) -> None:
    f = v.flight
    _, lat, lon, alt = reported_position(v)
    vel = v.fleet.vel[v.row]
    home_alt = f.home[2] if f.home else alt
    v.mav.global_position_int_send(
        _time_boot_ms(v), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
        int(round((alt - home_alt) * 1000)), int(round(vel[0] * 100)), int(round(vel[1] * 100)),
        int(round(vel[2] * 100)), int(round(math.degrees(f.yaw_rad) % 360.0 * 100)) % 36000)


def local_position_ned(v: SimVehicle) -> None:
    f = v.flight
    if f.ekf_origin is None:
        return  # no origin yet: real autopilots send nothing before the first fix
    pos, _, _, _ = reported_position(v)
    rel = pos - f.ekf_origin_ned
    vel = v.fleet.vel[v.row]
    v.mav.local_position_ned_send(_time_boot_ms(v), float(rel[0]), float(rel[1]), float(rel[2]),
                                  float(vel[0]), float(vel[1]), float(vel[2]))


def _attitude(v: SimVehicle) -> tuple[float, float, float]:
    """Roll and pitch a multirotor needs for its current acceleration, and its yaw."""
    acc = v.fleet.acc[v.row]
    yaw = v.flight.yaw_rad
    c, s = math.cos(yaw), math.sin(yaw)
    forward = c * acc[0] + s * acc[1]
    right = -s * acc[0] + c * acc[1]
    g = 9.80665 - acc[2]
    return math.atan2(right, g), -math.atan2(forward, g), yaw


def attitude(v: SimVehicle) -> None:
    roll, pitch, yaw = _attitude(v)
    v.mav.attitude_send(_time_boot_ms(v), roll, pitch, yaw, 0.0, 0.0, v.flight.yaw_rate_radps)


def attitude_quaternion(v: SimVehicle) -> None:
    roll, pitch, yaw = _attitude(v)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    v.mav.attitude_quaternion_send(_time_boot_ms(v), cr * cp * cy + sr * sp * sy,
                                   sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                                   cr * cp * sy - sr * sp * cy, 0.0, 0.0, v.flight.yaw_rate_radps)


def vfr_hud(v: SimVehicle) -> None:
    vel = v.fleet.vel[v.row]
    _, _, alt = v.fleet.global_position(v.row)
    speed = math.hypot(vel[0], vel[1])
    throttle = 50 if v.flight.armed and v.flight.flying else (10 if v.flight.armed else 0)
    v.mav.vfr_hud_send(speed, speed, int(math.degrees(v.flight.yaw_rad) % 360.0), throttle,
                       alt, -float(vel[2]))


def extended_sys_state(v: SimVehicle) -> None:
    v.mav.extended_sys_state_send(0, v.flight.landed_state)


def home_position(v: SimVehicle) -> None:
    f = v.flight
    if f.home is None:
        return
    lat, lon, alt = f.home
    rel = f.home_ned - f.ekf_origin_ned
    v.mav.home_position_send(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                             float(rel[0]), float(rel[1]), float(rel[2]), [1.0, 0.0, 0.0, 0.0],
                             0.0, 0.0, 0.0, int(f.time_s * 1e6))


def gps_global_origin(v: SimVehicle) -> None:
    f = v.flight
    if f.ekf_origin is None:
        return
    lat, lon, alt = f.ekf_origin
    v.mav.gps_global_origin_send(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                 int(round(alt * 1000)), int(f.time_s * 1e6))


def battery_status(v: SimVehicle) -> None:
    f = v.flight
    remaining = f.battery_remaining()
    cell_mv = _battery_voltage_mv(remaining) // CELLS
    voltages = [cell_mv] * CELLS + [UINT16_MAX] * (10 - CELLS)
    v.mav.battery_status_send(0, 1, 1, 32767, voltages, 1200 if f.armed else 40,
                              int(f.battery_consumed_mah), -1, int(round(remaining * 100)))


def position_target_local_ned(v: SimVehicle) -> None:
    f = v.flight
    fl, i = v.fleet, v.row
    target = fl.target[i] - f.ekf_origin_ned
    vel = fl.vel_ff[i]
    acc = fl.acc_ff[i]
    mask = 0 if fl.track_xy[i] else 0b011
    mask |= 0 if fl.track_z[i] else 0b100
    if not vel.any():
        mask |= 0b111000
    if not acc.any():
        mask |= 0b111000000
    v.mav.position_target_local_ned_send(_time_boot_ms(v), M.MAV_FRAME_LOCAL_NED, mask,
                                         float(target[0]), float(target[1]), float(target[2]),
                                         float(vel[0]), float(vel[1]), float(vel[2]),
                                         float(acc[0]), float(acc[1]), float(acc[2]), f.yaw_rad, 0.0)


def mission_current(v: SimVehicle) -> None:
    f = v.flight
    total = len(v.missions.items(0))
    state = f.mission_state if total else MISSION_STATE_NO_MISSION
    v.mav.mission_current_send(f.mission_seq, total, state, 0)


def system_time(v: SimVehicle) -> None:
    v.mav.system_time_send(int(time.time() * 1e6), _time_boot_ms(v))


def autopilot_version(v: SimVehicle) -> None:
    uid = (0x5157 << 48) | (v.sysid << 8) | v.instance
    v.mav.autopilot_version_send(
        v.flavour.capabilities, v.flavour.flight_sw_version, 0, 0, 0,
        [0x73, 0x69, 0x6D, 0x76, 0x65, 0x68, 0x31, 0x00], [0] * 8, [0] * 8,
        0x1209, 0x5741, uid & 0xFFFFFFFFFFFFFFFF, [0] * 18)


# EKF_STATUS_REPORT flags: attitude, velocity h/v, position h rel/abs, v abs/agl, predicted h rel/abs
EKF_GOOD = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 256 | 512


def ekf_status_report(v: SimVehicle) -> None:
    ok = v.flight.gps_fix
    v.mav.ekf_status_report_send(EKF_GOOD if ok else 1, 0.05, 0.1 if ok else 1.0, 0.1 if ok else 1.0,
                                 0.05, 0.0, 0.0)


def estimator_status(v: SimVehicle) -> None:
    """PX4's report of its estimator; its flags are laid out as EKF_STATUS_REPORT's."""
    ok = v.flight.gps_fix
    v.mav.estimator_status_send(int(v.flight.time_s * 1e6), EKF_GOOD if ok else 1, 0.05, 0.1 if ok else 1.0,
                                0.1 if ok else 1.0, 0.05, 0.0, 0.0, 0.5 if ok else 50.0, 0.8 if ok else 50.0)


def adsb_vehicles(v: SimVehicle) -> None:
    v.send_adsb_tracks()


SENDERS: dict[int, Callable[["SimVehicle"], None]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: gps_global_origin,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: position_target_local_ned,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
    M.MAVLINK_MSG_ID_ADSB_VEHICLE: adsb_vehicles,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: ekf_status_report,
    M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: estimator_status,
}
