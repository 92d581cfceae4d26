import math

import pytest

from agent.vehicle.autopilots import (
    IGNORE_ACCEL,
    IGNORE_Z,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    autopilot_for,
)
from agent.vehicle.autopilots.px4 import decode_custom_mode, encode_custom_mode
from agent.vehicle.errors import UnknownMode, UnsupportedAutopilot

ARDUPILOT = autopilot_for(MAV_AUTOPILOT_ARDUPILOTMEGA)
PX4 = autopilot_for(MAV_AUTOPILOT_PX4)


def test_heartbeat_autopilot_picks_the_family():
    assert ARDUPILOT.name == "ardupilot"
    assert PX4.name == "px4"
    with pytest.raises(UnsupportedAutopilot, match="MAV_AUTOPILOT 0"):
        autopilot_for(0)


@pytest.mark.parametrize("name, number", [("STABILIZE", 0), ("AUTO", 3), ("GUIDED", 4), ("LOITER", 5),
                                          ("RTL", 6), ("LAND", 9), ("BRAKE", 17)])
def test_arducopter_custom_modes(name, number):
    assert ARDUPILOT.custom_mode(name) == number
    assert ARDUPILOT.mode_name(number) == name
    assert ARDUPILOT.do_set_mode_params(name) == (1.0, float(number), 0.0)


@pytest.mark.parametrize("name, main, sub", [("OFFBOARD", 6, 0), ("POSCTL", 3, 0), ("AUTO.LOITER", 4, 3),
                                             ("AUTO.TAKEOFF", 4, 2), ("AUTO.RTL", 4, 5), ("AUTO.LAND", 4, 6),
                                             ("AUTO.MISSION", 4, 4)])
def test_px4_main_and_sub_modes(name, main, sub):
    custom = PX4.custom_mode(name)
    assert custom == (main << 16) | (sub << 24)
    assert PX4.mode_name(custom) == name
    assert PX4.do_set_mode_params(name) == (1.0, float(main), float(sub))


def test_every_mode_name_round_trips():
    for autopilot in (ARDUPILOT, PX4):
        for name in autopilot.mode_names:
            assert autopilot.mode_name(autopilot.custom_mode(name)) == name


def test_px4_custom_mode_codec_inverts():
    for main in range(1, 9):
        for sub in range(0, 10):
            assert decode_custom_mode(encode_custom_mode(main, sub)) == (main, sub)


def test_px4_unknown_sub_mode_of_a_known_main_mode_names_the_main_mode():
    assert PX4.mode_name(encode_custom_mode(3, 1)) == "POSCTL"  # POSCTL's ORBIT sub-mode
    assert PX4.mode_name(encode_custom_mode(4, 7)) == "PX4_MODE_4_7"


def test_unknown_mode_names_fail_clearly():
    with pytest.raises(UnknownMode, match="GUIDED"):
        PX4.custom_mode("GUIDED")
    with pytest.raises(UnknownMode):
        ARDUPILOT.custom_mode("OFFBOARD")
    assert ARDUPILOT.custom_mode("guided") == 4  # case does not matter


def test_type_masks_match_the_firmware_conventions():
    # ArduCopter: velocity only 0x0DC7; it cannot take z with x/y velocity
    assert ARDUPILOT.velocity_type_mask(with_accel=False, with_altitude=False) == 0x0DC7
    assert ARDUPILOT.velocity_type_mask(with_accel=False, with_altitude=True) == 0x0DC7
    assert ARDUPILOT.velocity_type_mask(with_accel=True, with_altitude=False) & IGNORE_ACCEL == 0
    # PX4: velocity + yaw rate 0x05C7; z position rides along
    assert PX4.velocity_type_mask(with_accel=False, with_altitude=False) == 0x05C7
    assert PX4.velocity_type_mask(with_accel=False, with_altitude=True) == 0x05C7 & ~IGNORE_Z
    assert PX4.velocity_type_mask(with_accel=True, with_altitude=True) == 0x0403


def test_takeoff_altitude_datum():
    assert ARDUPILOT.takeoff_param7(10.0, 584.0) == 10.0  # relative to home
    assert PX4.takeoff_param7(10.0, 584.0) == 594.0  # AMSL
    assert math.isnan(PX4.takeoff_param7(10.0, None))  # MIS_TAKEOFF_ALT decides


def test_px4_arms_for_takeoff_from_hold():
    assert PX4.pre_arm_mode("OFFBOARD") == "AUTO.LOITER"
    assert PX4.pre_arm_mode("AUTO.RTL") == "AUTO.LOITER"
    assert PX4.pre_arm_mode("AUTO.LOITER") is None
    assert ARDUPILOT.pre_arm_mode("GUIDED") is None


def test_parameter_names_old_and_new():
    assert ARDUPILOT.param_candidates("SYSID_THISMAV") == ("MAV_SYSID", "SYSID_THISMAV")
    assert ARDUPILOT.param_candidates("mav_sysid") == ("MAV_SYSID", "SYSID_THISMAV")
    assert ARDUPILOT.param_candidates("sysid") == ("MAV_SYSID", "SYSID_THISMAV")
    assert PX4.param_candidates("sysid") == ("MAV_SYS_ID",)
    assert PX4.param_candidates("MPC_XY_VEL_MAX") == ("MPC_XY_VEL_MAX",)
