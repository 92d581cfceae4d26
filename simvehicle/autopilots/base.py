"""What a firmware flavour is made of: modes, parameters and the rules that differ."""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as _mav

# MAV_MODE_FLAG bits used in HEARTBEAT.base_mode
FLAG_CUSTOM = 1
FLAG_AUTO = 4
FLAG_GUIDED = 8
FLAG_STABILIZE = 16
FLAG_MANUAL_INPUT = 64
FLAG_SAFETY_ARMED = 128

# MAV_PARAM_TYPE
PARAM_INT8 = 2
PARAM_INT16 = 4
PARAM_INT32 = 6
PARAM_REAL32 = 9

# MAV_PROTOCOL_CAPABILITY bits, from the dialect (hand-typed values went wrong once)
_C = "MAV_PROTOCOL_CAPABILITY_"
CAP_MISSION_FLOAT = getattr(_mav, _C + "MISSION_FLOAT")
CAP_PARAM_FLOAT = getattr(_mav, _C + "PARAM_FLOAT")
CAP_MISSION_INT = getattr(_mav, _C + "MISSION_INT")
CAP_COMMAND_INT = getattr(_mav, _C + "COMMAND_INT")
CAP_PARAM_ENCODE_BYTEWISE = getattr(_mav, _C + "PARAM_ENCODE_BYTEWISE")
CAP_SET_POSITION_TARGET_LOCAL_NED = getattr(_mav, _C + "SET_POSITION_TARGET_LOCAL_NED")
CAP_SET_POSITION_TARGET_GLOBAL_INT = getattr(_mav, _C + "SET_POSITION_TARGET_GLOBAL_INT")
CAP_MAVLINK2 = getattr(_mav, _C + "MAVLINK2")
CAP_MISSION_FENCE = getattr(_mav, _C + "MISSION_FENCE")
CAP_MISSION_RALLY = getattr(_mav, _C + "MISSION_RALLY")
CAP_PARAM_ENCODE_C_CAST = getattr(_mav, _C + "PARAM_ENCODE_C_CAST")
CAPS_COMMON = (CAP_MISSION_FLOAT | CAP_PARAM_FLOAT | CAP_MISSION_INT | CAP_COMMAND_INT
               | CAP_SET_POSITION_TARGET_LOCAL_NED | CAP_SET_POSITION_TARGET_GLOBAL_INT
               | CAP_MAVLINK2 | CAP_MISSION_FENCE | CAP_MISSION_RALLY)

# MAV_RESULT
RESULT_ACCEPTED = 0
RESULT_TEMPORARILY_REJECTED = 1
RESULT_DENIED = 2
RESULT_UNSUPPORTED = 3
RESULT_FAILED = 4


class Behaviour(enum.Enum):
    """What the vehicle does in a mode; each flavour maps its modes onto these."""

    MANUAL = "manual"    # pilot modes: no RC here, so it holds when flying and cannot take off
    HOLD = "hold"        # hold the position where the mode began (LOITER, BRAKE, Hold)
    GUIDED = "guided"    # follow external setpoints (GUIDED, OFFBOARD)
    AUTO = "auto"        # fly the uploaded mission
    TAKEOFF = "takeoff"  # PX4's AUTO.TAKEOFF (ArduCopter takes off inside GUIDED)
    LAND = "land"
    RTL = "rtl"


@dataclass(frozen=True)
class Mode:
    """One flight mode: its name, HEARTBEAT custom_mode, behaviour and whether it can be armed in."""

    name: str
    custom_mode: int
    behaviour: Behaviour
    armable: bool
    base_flags: int


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default (in the parameter's own units), MAV_PARAM_TYPE.

    ``role`` names the simulator quantity it sets and ``si_per_unit`` converts the parameter's
    units to SI (ArduPilot keeps many speeds in cm/s).
    """

    name: str
    default: float
    ptype: int = PARAM_REAL32
    role: str | None = None
    si_per_unit: float = 1.0


# Simulator parameters, named like ArduPilot SITL's SIM_*; both flavours carry them.
SIM_PARAMS = (
    ParamSpec("SIM_WIND_SPD", 0.0, role="wind_speed_mps"),
    ParamSpec("SIM_WIND_DIR", 180.0, role="wind_from_deg"),
    ParamSpec("SIM_WIND_TURB", 0.0, role="wind_turbulence_mps"),
    ParamSpec("SIM_GPS_NOISE", 0.0, role="gps_noise_m"),
    ParamSpec("SIM_VEL_TC", 0.35, role="velocity_time_constant_s"),
    ParamSpec("SIM_GPS_DELAY", 2.0, role="gps_fix_delay_s"),
)


@dataclass(frozen=True)
class Flavour:
    """Everything in which the simulated ArduCopter and PX4 differ."""

    name: str
    mav_autopilot: int
    modes: tuple[Mode, ...]
    boot_mode: str
    params: tuple[ParamSpec, ...]
    flight_sw_version: int
    capabilities: int
    # PX4 sends integer parameters as their bytes inside the float; ArduPilot casts them.
    param_bytewise: bool
    # ArduPilot keeps home as mission item 0 and starts missions at item 1.
    mission_home_at_zero: bool
    # Messages streamed (msgid -> Hz) before any client asks; ArduCopter streams nothing.
    default_rates_hz: dict[int, float]
    # MAV_RESULT for a mode change that is refused.
    mode_refused_result: int
    # PX4: after a disarm the mode returns to the one before the last automatic mode.
    disarm_restores_mode: bool
    # PX4: NAV_TAKEOFF altitude is AMSL (NaN takes MIS_TAKEOFF_ALT); ArduCopter: above home.
    takeoff_alt_amsl: bool
    # PX4: OFFBOARD needs setpoints streaming faster than this; ArduCopter's GUIDED does not.
    offboard_min_rate_hz: float | None
    # PX4 flies an implicit takeoff when a mission starts on the ground without NAV_TAKEOFF.
    mission_implicit_takeoff: bool
    # What the GCS failsafe parameter's values do (absent: nothing).
    gcs_failsafe_actions: dict[int, Behaviour]
    # PX4 refuses manual modes without RC; ArduCopter lets STABILIZE be selected.
    manual_needs_rc: bool
    # PX4 reads SET_POSITION_TARGET's type_mask per axis; ArduCopter per group (all three or none).
    setpoint_per_axis: bool
    # ArduCopter turns to face its course when no yaw is commanded; PX4 keeps its heading.
    yaw_follows_course: bool
    # ArduCopter's "auto_armed": on the ground it takes off only in GUIDED, follows GUIDED
    # setpoints only after a takeoff, arms in AUTO only if AUTO_OPTIONS allows, and waits in
    # AUTO for MISSION_START. PX4 flies from the ground in OFFBOARD and starts missions itself.
    needs_takeoff_command: bool
    # PX4: MAV_CMD_DO_REPOSITION switches to Hold; ArduCopter takes it only in GUIDED.
    reposition_holds: bool
    # PX4 takes a waypoint's acceptance radius from param2; ArduCopter uses WPNAV_RADIUS.
    wp_radius_from_item: bool
    # STATUSTEXT when the position estimate first uses GPS ("" sends none).
    gps_fix_text: str
    # ArduPilot reports its fence in SYS_STATUS's MAV_SYS_STATUS_GEOFENCE bits; PX4 never sets them.
    geofence_in_sys_status: bool
    # DO_SET_MODE (param2, param3) -> HEARTBEAT custom_mode
    custom_from_command: Callable[[int, int], int]
    _by_name: dict[str, Mode] = field(init=False, repr=False, compare=False)
    _by_custom: dict[int, Mode] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_name", {m.name: m for m in self.modes})
        object.__setattr__(self, "_by_custom", {m.custom_mode: m for m in self.modes})

    def mode(self, name: str) -> Mode:
        return self._by_name[name]

    def mode_from_custom(self, custom_mode: int) -> Mode | None:
        """The mode whose HEARTBEAT custom_mode is ``custom_mode`` (SET_MODE), or None."""
        return self._by_custom.get(int(custom_mode))

    def mode_from_command(self, custom_main: float, custom_sub: float) -> Mode | None:
        """The mode named by MAV_CMD_DO_SET_MODE's param2 and param3, or None."""
        if not (math.isfinite(custom_main) and math.isfinite(custom_sub)):
            return None
        return self.mode_from_custom(self.custom_from_command(int(custom_main), int(custom_sub)))

    def mode_for(self, behaviour: Behaviour) -> Mode:
        """The first mode with this behaviour (used for automatic mode changes)."""
        for m in self.modes:
            if m.behaviour is behaviour:
                return m
        raise KeyError(behaviour)
