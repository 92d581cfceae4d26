"""ArduCopter's conventions.

Modes are plain custom_mode numbers (ArduCopter's ``Mode::Number``). Velocity control is
GUIDED with SET_POSITION_TARGET_LOCAL_NED; ArduCopter treats the three position bits as one
("ignore position" if any is set), so z cannot ride along with x/y velocities: the vehicle
holds altitude through a small vertical-velocity correction instead. GUIDED stops and holds
3 s (GUID_TIMEOUT) after the last setpoint. NAV_TAKEOFF takes its altitude relative to home.
ArduPilot encodes PARAM_VALUE by C cast (ints as float values).
"""

from __future__ import annotations

from agent.vehicle.autopilots import (
    IGNORE_ACCEL,
    IGNORE_POSITION,
    IGNORE_YAW,
    IGNORE_YAW_RATE,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MSG_EKF_STATUS_REPORT,
    Autopilot,
)

COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
    "FLOWHOLD": 22,
    "FOLLOW": 23,
    "ZIGZAG": 24,
    "SYSTEMID": 25,
    "AUTOROTATE": 26,
    "AUTO_RTL": 27,
    "TURTLE": 28,
}


class ArduPilot(Autopilot):
    name = "ardupilot"
    mav_autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA
    velocity_mode = "GUIDED"
    velocity_prestream_s = 0.0
    takeoff_mode = "GUIDED"
    hold_modes = ("LOITER", "BRAKE")  # LOITER needs a good position estimate; BRAKE as fallback
    land_mode = "LAND"
    rtl_mode = "RTL"
    param_names = {
        # ArduPilot 4.7 renamed the MAVLink identity parameters; older firmware has the old ones.
        "sysid": ("MAV_SYSID", "SYSID_THISMAV"),
        "gcs_sysid": ("MAV_GCS_SYSID", "SYSID_MYGCS"),
        "setpoint_timeout_s": ("GUID_TIMEOUT",),
    }
    param_bytewise = False
    altitude_with_velocity = False
    estimator_msg_id = MSG_EKF_STATUS_REPORT
    _velocity_mask_base = IGNORE_POSITION | IGNORE_ACCEL | IGNORE_YAW | IGNORE_YAW_RATE  # 0x0DC7

    def _modes(self) -> dict[str, int]:
        return dict(COPTER_MODES)

    def takeoff_param7(self, relative_alt_m: float, home_alt_amsl_m: float | None) -> float:
        return float(relative_alt_m)
