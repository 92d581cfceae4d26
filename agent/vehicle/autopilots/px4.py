"""PX4's conventions.

custom_mode packs a main mode in bits 16-23 and an AUTO sub-mode in bits 24-31; DO_SET_MODE
takes them as params 2 and 3. OFFBOARD is entered only after setpoints have streamed for
more than a second, and left about 1 s (COM_OF_LOSS_T) after they stop. After a disarm PX4
goes back to its last mode and arming in OFFBOARD fails, so arming goes through AUTO.LOITER.
Velocity-only setpoints let the altitude drift; PX4 takes each position axis on its own, so
z rides along with x/y velocities. NAV_TAKEOFF param 7 is an AMSL altitude (NaN means
MIS_TAKEOFF_ALT). PX4 encodes PARAM_VALUE bytewise (an int32's bits in the float).
"""

from __future__ import annotations

from agent.vehicle.autopilots import (
    IGNORE_ACCEL,
    IGNORE_POSITION,
    IGNORE_YAW,
    MAV_AUTOPILOT_PX4,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MSG_ESTIMATOR_STATUS,
    Autopilot,
)

MAIN_MODES: dict[str, int] = {
    "MANUAL": 1,
    "ALTCTL": 2,
    "POSCTL": 3,
    "AUTO": 4,
    "ACRO": 5,
    "OFFBOARD": 6,
    "STABILIZED": 7,
    "RATTITUDE": 8,
}
AUTO_SUB_MODES: dict[str, int] = {
    "READY": 1,
    "TAKEOFF": 2,
    "LOITER": 3,
    "MISSION": 4,
    "RTL": 5,
    "LAND": 6,
    "FOLLOW_TARGET": 8,
    "PRECLAND": 9,
}


def encode_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (sub_mode << 24) | (main_mode << 16)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


class PX4(Autopilot):
    name = "px4"
    mav_autopilot = MAV_AUTOPILOT_PX4
    velocity_mode = "OFFBOARD"
    velocity_prestream_s = 1.2  # PX4 wants > 1 s of setpoints; a little margin
    takeoff_mode = None
    hold_modes = ("AUTO.LOITER",)
    land_mode = "AUTO.LAND"
    rtl_mode = "AUTO.RTL"
    param_names = {
        "sysid": ("MAV_SYS_ID",),
        "setpoint_timeout_s": ("COM_OF_LOSS_T",),
        "takeoff_alt_m": ("MIS_TAKEOFF_ALT",),
    }
    param_bytewise = True
    altitude_with_velocity = True
    estimator_msg_id = MSG_ESTIMATOR_STATUS
    # velocity + zero yaw rate (yaw angle ignored): 0x05C7
    _velocity_mask_base = IGNORE_POSITION | IGNORE_ACCEL | IGNORE_YAW

    def _modes(self) -> dict[str, int]:
        modes = {name: encode_custom_mode(main) for name, main in MAIN_MODES.items() if name != "AUTO"}
        for sub_name, sub in AUTO_SUB_MODES.items():
            modes[f"AUTO.{sub_name}"] = encode_custom_mode(MAIN_MODES["AUTO"], sub)
        return modes

    def mode_name(self, custom_mode: int) -> str:
        name = self._by_number.get(custom_mode)
        if name is not None:
            return name
        main, sub = decode_custom_mode(custom_mode)
        if main != MAIN_MODES["AUTO"]:
            # non-AUTO main modes may carry a sub-mode (POSCTL's ORBIT, ...): the main mode decides
            name = self._by_number.get(encode_custom_mode(main))
            if name is not None:
                return name
        return f"PX4_MODE_{main}_{sub}"

    def do_set_mode_params(self, name: str) -> tuple[float, float, float]:
        main, sub = decode_custom_mode(self.custom_mode(name))
        return (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub))

    def pre_arm_mode(self, current_mode: str) -> str | None:
        # Arm for a takeoff from Hold, as MAVSDK does: arming fails in OFFBOARD without a
        # stream, and after a disarm PX4 may sit in whatever mode it flew last.
        return None if current_mode in ("AUTO.LOITER", "AUTO.TAKEOFF") else "AUTO.LOITER"

    def takeoff_param7(self, relative_alt_m: float, home_alt_amsl_m: float | None) -> float:
        if home_alt_amsl_m is None:
            return float("nan")  # MIS_TAKEOFF_ALT decides; the caller sets it first
        return float(home_alt_amsl_m) + float(relative_alt_m)
