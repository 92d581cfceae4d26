"""ArduCopter 4.7 as seen over MAVLink.

Mode numbers are ArduCopter's; base_mode follows GCS_MAVLINK_Copter::base_mode (stabilize and
manual-input always, guided for the position-controlled modes, never AUTO_ENABLED). 4.7
renamed SYSID_THISMAV to MAV_SYSID and SYSID_MYGCS to MAV_GCS_SYSID: the old names are
unknown here, as on a real 4.7, so a PARAM_SET of them goes unanswered.
"""

from __future__ import annotations

from simvehicle.autopilots.base import (
    CAP_PARAM_ENCODE_C_CAST, CAPS_COMMON, FLAG_CUSTOM, FLAG_GUIDED, FLAG_MANUAL_INPUT,
    FLAG_STABILIZE, PARAM_INT8, PARAM_INT16, PARAM_INT32, PARAM_REAL32, RESULT_FAILED,
    SIM_PARAMS, Behaviour, Flavour, Mode, ParamSpec,
)

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
_BASE = FLAG_CUSTOM | FLAG_STABILIZE | FLAG_MANUAL_INPUT
_POS = _BASE | FLAG_GUIDED
CM = 0.01

MODES = (
    Mode("STABILIZE", 0, Behaviour.MANUAL, armable=True, base_flags=_BASE),
    Mode("AUTO", 3, Behaviour.AUTO, armable=False, base_flags=_POS),
    Mode("GUIDED", 4, Behaviour.GUIDED, armable=True, base_flags=_POS),
    Mode("LOITER", 5, Behaviour.HOLD, armable=True, base_flags=_POS),
    Mode("RTL", 6, Behaviour.RTL, armable=False, base_flags=_POS),
    Mode("LAND", 9, Behaviour.LAND, armable=False, base_flags=_BASE),
    Mode("BRAKE", 17, Behaviour.HOLD, armable=False, base_flags=_POS),
)

PARAMS = (
    ParamSpec("MAV_SYSID", 1, PARAM_INT16, role="sysid"),
    ParamSpec("MAV_GCS_SYSID", 255, PARAM_INT16),
    ParamSpec("FRAME_CLASS", 1, PARAM_INT8),
    ParamSpec("FRAME_TYPE", 1, PARAM_INT8),
    ParamSpec("ARMING_CHECK", 1, PARAM_INT32),
    ParamSpec("AUTO_OPTIONS", 0, PARAM_INT32, role="auto_options"),
    ParamSpec("WPNAV_SPEED", 1000, PARAM_REAL32, role="wp_speed_mps", si_per_unit=CM),
    ParamSpec("WPNAV_SPEED_UP", 250, PARAM_REAL32, role="speed_up_mps", si_per_unit=CM),
    ParamSpec("WPNAV_SPEED_DN", 150, PARAM_REAL32, role="speed_down_mps", si_per_unit=CM),
    ParamSpec("WPNAV_ACCEL", 250, PARAM_REAL32, role="accel_xy_mps2", si_per_unit=CM),
    ParamSpec("WPNAV_ACCEL_Z", 100, PARAM_REAL32, role="accel_z_mps2", si_per_unit=CM),
    ParamSpec("WPNAV_RADIUS", 200, PARAM_REAL32, role="wp_radius_m", si_per_unit=CM),
    ParamSpec("LOIT_SPEED", 1250, PARAM_REAL32, role="max_speed_xy_mps", si_per_unit=CM),
    ParamSpec("ANGLE_MAX", 3000, PARAM_INT16),
    ParamSpec("GUID_TIMEOUT", 3.0, PARAM_REAL32, role="setpoint_timeout_s"),
    ParamSpec("LAND_SPEED", 50, PARAM_INT16, role="land_speed_mps", si_per_unit=CM),
    ParamSpec("RTL_ALT", 1500, PARAM_INT32, role="rtl_alt_m", si_per_unit=CM),
    ParamSpec("DISARM_DELAY", 10, PARAM_INT8, role="disarm_delay_s"),
    ParamSpec("FS_GCS_ENABLE", 0, PARAM_INT8, role="gcs_failsafe"),
    ParamSpec("FS_GCS_TIMEOUT", 5.0, PARAM_REAL32, role="gcs_failsafe_timeout_s"),
    ParamSpec("BATT_CAPACITY", 3300, PARAM_INT32, role="battery_capacity_mah"),
    ParamSpec("FENCE_ENABLE", 0, PARAM_INT8),
) + SIM_PARAMS

ARDUCOPTER = Flavour(
    name="ardupilot",
    mav_autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=MODES,
    boot_mode="STABILIZE",
    params=PARAMS,
    flight_sw_version=(4 << 24) | (7 << 16) | (0 << 8) | 0,  # 4.7.0-dev
    capabilities=CAPS_COMMON | CAP_PARAM_ENCODE_C_CAST,
    param_bytewise=False,
    mission_home_at_zero=True,
    default_rates_hz={},
    mode_refused_result=RESULT_FAILED,
    disarm_restores_mode=False,
    takeoff_alt_amsl=False,
    offboard_min_rate_hz=None,
    mission_implicit_takeoff=False,
    # FS_GCS_ENABLE: 4 (SmartRTL or land) and 5 land, the others return.
    gcs_failsafe_actions={1: Behaviour.RTL, 2: Behaviour.RTL, 3: Behaviour.RTL,
                          4: Behaviour.LAND, 5: Behaviour.LAND},
    manual_needs_rc=False,
    setpoint_per_axis=False,
    yaw_follows_course=True,
    needs_takeoff_command=True,
    reposition_holds=False,
    wp_radius_from_item=False,
    gps_fix_text="EKF3 IMU0 is using GPS",
    geofence_in_sys_status=True,
    custom_from_command=lambda main, sub: main,
)
