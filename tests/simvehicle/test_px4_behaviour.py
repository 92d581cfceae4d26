"""PX4 flavour seen by a pymavlink client: mode encoding, default streams, OFFBOARD rules,
NaN takeoff altitude, landing auto-disarm and the mode restored after a disarm."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from simvehicle.autopilots.px4 import custom_mode
from tests.simvehicle.helpers import MavClient, port_of, running_server

M = mavlink2
LOITER = custom_mode(4, 3)
TAKEOFF = custom_mode(4, 2)
LAND = custom_mode(4, 6)
OFFBOARD = custom_mode(6)
VEL_YAWRATE = 0x05C7
PREARM = 0x10000000
pytestmark = pytest.mark.timeout(120)


def _setpoint(c: MavClient, vn: float = 0.0, vd: float = 0.0) -> None:
    c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_YAWRATE,
                                             0, 0, 0, vn, 0, vd, 0, 0, 0, 0, 0)


def _set_mode(c: MavClient, main: int, sub: int = 0):
    return c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)


def test_identity_default_streams_and_prearm_bit():
    with running_server("--autopilot", "px4") as server, MavClient(port_of(server)) as c:
        hb = c.hello()
        assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.custom_mode == LOITER
        assert (hb.custom_mode >> 16) & 0xFF == 4 and hb.custom_mode >> 24 == 3
        c.wait("GLOBAL_POSITION_INT")  # PX4 streams without being asked
        c.wait("ATTITUDE")
        c.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM)
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
        version = c.wait("AUTOPILOT_VERSION")
        assert version.flight_sw_version >> 16 == 0x0110  # 1.16
        assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert _set_mode(c, 3).result == M.MAV_RESULT_TEMPORARILY_REJECTED, "POSCTL without RC"


def test_params_are_bytewise_for_integers():
    with running_server("--autopilot", "px4", "--sysid", "7") as server, MavClient(port_of(server)) as c:
        c.hello()
        c.mav.param_request_read_send(7, 1, b"MAV_SYS_ID", -1)
        pv = c.wait("PARAM_VALUE")
        assert pv.param_type == M.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 7
        c.mav.param_request_read_send(7, 1, b"MPC_XY_CRUISE", -1)
        assert c.wait("PARAM_VALUE").param_value == pytest.approx(5.0)


def test_offboard_needs_a_stream_and_is_left_when_it_stops():
    with running_server("--autopilot", "px4", speedup=2) as server, MavClient(port_of(server)) as c:
        c.hello()
        c.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM)
        assert _set_mode(c, 6).result == M.MAV_RESULT_TEMPORARILY_REJECTED, "OFFBOARD without setpoints"
        for _ in range(10):
            _setpoint(c, vd=-1.5)
            c.poll()
        assert _set_mode(c, 6).result == M.MAV_RESULT_ACCEPTED
        _setpoint(c, vd=-1.5)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        climbed = modes = None
        for _ in range(400):  # keep streaming while watching position and mode
            _setpoint(c, vd=-1.5)
            m = c.wait({"LOCAL_POSITION_NED", "HEARTBEAT"}, timeout_s=2)
            if m.get_type() == "HEARTBEAT":
                modes = m.custom_mode
                if climbed:
                    break
            elif m.z < -3.0:
                climbed = True
        assert climbed, "OFFBOARD velocity did not lift off"
        assert modes == OFFBOARD
        # Setpoints stop: about COM_OF_LOSS_T (1 s) later PX4 holds in AUTO.LOITER.
        stopped_ms = c.wait("LOCAL_POSITION_NED").time_boot_ms
        c.wait("HEARTBEAT", lambda m: m.custom_mode == LOITER, timeout_s=10)
        held = c.wait("LOCAL_POSITION_NED")
        assert held.time_boot_ms - stopped_ms < 3000
        assert abs(c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > held.time_boot_ms + 1500).z - held.z) < 0.5


def test_nan_takeoff_altitude_landing_disarms_and_mode_returns_after_disarm():
    with running_server("--autopilot", "px4", speedup=5) as server, MavClient(port_of(server)) as c:
        c.hello()
        c.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM)
        for _ in range(5):
            _setpoint(c)
            c.poll()
        assert _set_mode(c, 6).result == M.MAV_RESULT_ACCEPTED
        _setpoint(c)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        ack = c.command(M.MAV_CMD_NAV_TAKEOFF, math.nan, 0, 0, math.nan, math.nan, math.nan, math.nan)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        c.wait("HEARTBEAT", lambda m: m.custom_mode == TAKEOFF)
        c.wait("HEARTBEAT", lambda m: m.custom_mode == LOITER, timeout_s=30)
        top = c.wait("GLOBAL_POSITION_INT")
        assert abs(top.relative_alt - 2500) < 300, "NaN altitude takes MIS_TAKEOFF_ALT (2.5 m)"
        assert _set_mode(c, 4, 6).result == M.MAV_RESULT_ACCEPTED  # AUTO.LAND
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_LANDING)
        c.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=30)
        # Disarmed after landing, PX4 goes back to the mode before: here LOITER, set by the takeoff.
        assert c.wait("HEARTBEAT").custom_mode == LOITER


def test_disarm_returns_to_offboard_where_arming_then_fails():
    with running_server("--autopilot", "px4", speedup=5) as server, MavClient(port_of(server)) as c:
        c.hello()
        # This test is about the mode after a disarm: give a loaded machine slack on the stream.
        c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 5.0, M.MAV_PARAM_TYPE_REAL32)
        c.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T")
        c.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM)
        for _ in range(5):
            _setpoint(c, vd=-2.0)
            c.poll()
        assert _set_mode(c, 6).result == M.MAV_RESULT_ACCEPTED
        _setpoint(c, vd=-2.0)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        for _ in range(200):
            _setpoint(c, vd=-2.0)
            if c.wait("LOCAL_POSITION_NED").z < -3.0:
                break
        assert c.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        c.wait("HEARTBEAT", lambda m: m.custom_mode == LAND)
        c.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=30)
        assert c.wait("HEARTBEAT").custom_mode == OFFBOARD, "PX4 returns to the mode before LAND"
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result != M.MAV_RESULT_ACCEPTED, \
            "arming in OFFBOARD without setpoints must fail"
        assert _set_mode(c, 4, 3).result == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED


def test_reposition_goes_to_a_point_in_hold():
    with running_server("--autopilot", "px4", speedup=8) as server, MavClient(port_of(server)) as c:
        c.hello()
        c.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, math.nan, 0, 0, math.nan, math.nan, math.nan, math.nan).result == 0
        c.wait("HEARTBEAT", lambda m: m.custom_mode == LOITER, timeout_s=30)
        here = c.wait("GLOBAL_POSITION_INT")
        north = here.lat + int(round(15.0 / 111319.49 * 1e7))
        c.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                               -1, 1, 0, math.nan, north, here.lon, 6.0)
        ack = c.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        c.wait("LOCAL_POSITION_NED", lambda m: abs(m.x - 15.0) < 0.3 and abs(m.z + 6.0) < 0.3, timeout_s=40)
        assert c.wait("HEARTBEAT").custom_mode == LOITER
