"""PX4 1.16 (multicopter) as seen over MAVLink.

custom_mode packs main mode in bits 16-23 and sub mode in bits 24-31 (px4_custom_mode.h).
With no RC the manual modes are refused and the vehicle boots in Hold (AUTO.LOITER). PX4
streams its telemetry without being asked, sends integer parameters bytewise, takes NaN
takeoff altitudes as MIS_TAKEOFF_ALT and returns to its previous mode after a disarm.
"""

from __future__ import annotations

from simvehicle.autopilots.base import (
    CAP_PARAM_ENCODE_BYTEWISE, CAPS_COMMON, FLAG_AUTO, FLAG_CUSTOM, FLAG_GUIDED,
    FLAG_MANUAL_INPUT, FLAG_STABILIZE, PARAM_INT32, RESULT_TEMPORARILY_REJECTED,
    SIM_PARAMS, Behaviour, Flavour, Mode, ParamSpec,
)

MAV_AUTOPILOT_PX4 = 12
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 6, 7
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 2, 3, 4, 5, 6


def custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT custom_mode of a PX4 (main mode, sub mode)."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def _from_command(main: int, sub: int) -> int:
    # Only AUTO has sub modes; PX4 ignores param3 for the others.
    return custom_mode(main, sub if main == MAIN_AUTO else 0)


_AUTO = FLAG_CUSTOM | FLAG_STABILIZE | FLAG_GUIDED | FLAG_AUTO
_MANUAL = FLAG_CUSTOM | FLAG_MANUAL_INPUT | FLAG_STABILIZE

MODES = (
    Mode("MANUAL", custom_mode(MAIN_MANUAL), Behaviour.MANUAL, True, FLAG_CUSTOM | FLAG_MANUAL_INPUT),
    Mode("ALTCTL", custom_mode(MAIN_ALTCTL), Behaviour.MANUAL, True, _MANUAL),
    Mode("POSCTL", custom_mode(MAIN_POSCTL), Behaviour.MANUAL, True, _MANUAL | FLAG_GUIDED),
    Mode("STABILIZED", custom_mode(MAIN_STABILIZED), Behaviour.MANUAL, True, _MANUAL),
    Mode("AUTO.TAKEOFF", custom_mode(MAIN_AUTO, SUB_TAKEOFF), Behaviour.TAKEOFF, True, _AUTO),
    Mode("AUTO.LOITER", custom_mode(MAIN_AUTO, SUB_LOITER), Behaviour.HOLD, True, _AUTO),
    Mode("AUTO.MISSION", custom_mode(MAIN_AUTO, SUB_MISSION), Behaviour.AUTO, True, _AUTO),
    Mode("AUTO.RTL", custom_mode(MAIN_AUTO, SUB_RTL), Behaviour.RTL, False, _AUTO),
    Mode("AUTO.LAND", custom_mode(MAIN_AUTO, SUB_LAND), Behaviour.LAND, False, _AUTO),
    Mode("OFFBOARD", custom_mode(MAIN_OFFBOARD), Behaviour.GUIDED, True, _AUTO),
)

PARAMS = (
    ParamSpec("MAV_SYS_ID", 1, PARAM_INT32, role="sysid"),
    ParamSpec("MPC_XY_CRUISE", 5.0, role="wp_speed_mps"),
    ParamSpec("MPC_XY_VEL_MAX", 12.0, role="max_speed_xy_mps"),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, role="speed_up_mps"),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, role="speed_down_mps"),
    ParamSpec("MPC_ACC_HOR", 3.0, role="accel_xy_mps2"),
    ParamSpec("MPC_ACC_UP_MAX", 4.0, role="accel_z_mps2"),
    ParamSpec("MPC_LAND_SPEED", 0.7, role="land_speed_mps"),
    ParamSpec("NAV_ACC_RAD", 10.0, role="wp_radius_m"),
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, role="takeoff_alt_m"),
    ParamSpec("RTL_RETURN_ALT", 60.0, role="rtl_alt_m"),
    ParamSpec("COM_OF_LOSS_T", 1.0, role="setpoint_timeout_s"),
    ParamSpec("COM_DISARM_LAND", 2.0, role="land_disarm_s"),
    ParamSpec("COM_DISARM_PRFLT", 10.0, role="disarm_delay_s"),
    ParamSpec("NAV_DLL_ACT", 0, PARAM_INT32, role="gcs_failsafe"),
    ParamSpec("COM_DL_LOSS_T", 10, PARAM_INT32, role="gcs_failsafe_timeout_s"),
    ParamSpec("BAT1_CAPACITY", 5000.0, role="battery_capacity_mah"),
    ParamSpec("COM_RC_IN_MODE", 4, PARAM_INT32),
    ParamSpec("SYS_AUTOSTART", 10040, PARAM_INT32),
) + SIM_PARAMS

PX4 = Flavour(
    name="px4",
    mav_autopilot=MAV_AUTOPILOT_PX4,
    modes=MODES,
    boot_mode="AUTO.LOITER",
    params=PARAMS,
    flight_sw_version=(1 << 24) | (16 << 16) | (0 << 8) | 255,  # 1.16.0 official
    capabilities=CAPS_COMMON | CAP_PARAM_ENCODE_BYTEWISE,
    param_bytewise=True,
    mission_home_at_zero=False,
    default_rates_hz={1: 1.0, 24: 1.0, 33: 5.0, 32: 5.0, 30: 10.0, 74: 4.0,
                      245: 1.0, 147: 0.5, 242: 0.5, 42: 1.0, 85: 5.0},
    mode_refused_result=RESULT_TEMPORARILY_REJECTED,
    disarm_restores_mode=True,
    takeoff_alt_amsl=True,
    offboard_min_rate_hz=2.0,
    mission_implicit_takeoff=True,
    # NAV_DLL_ACT
    gcs_failsafe_actions={1: Behaviour.HOLD, 2: Behaviour.RTL, 3: Behaviour.LAND},
    manual_needs_rc=True,
    setpoint_per_axis=True,
    yaw_follows_course=False,
    needs_takeoff_command=False,
    reposition_holds=True,
    wp_radius_from_item=True,
    gps_fix_text="",
    geofence_in_sys_status=False,
    custom_from_command=_from_command,
)
