"""ArduCopter flavour seen by a pymavlink client: identity, streams, commands, GUIDED."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from tests.simvehicle.helpers import MavClient, port_of, running_server

M = mavlink2
GUIDED, STABILIZE, LAND, AUTO = 4, 0, 9, 3
VELOCITY_ONLY = 0x0DC7
pytestmark = pytest.mark.timeout(120)


def _fix(client: MavClient) -> None:
    client.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)


def _airborne(client: MavClient, alt_m: float = 5.0) -> None:
    """GUIDED, armed, taken off to ``alt_m`` (streams on)."""
    client.stream_all(10)
    _fix(client)
    assert client.set_mode(GUIDED).result == M.MAV_RESULT_ACCEPTED
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert client.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m).result == M.MAV_RESULT_ACCEPTED
    # GUIDED takes setpoints once the takeoff is complete (within 0.25 m of its altitude).
    client.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > (alt_m - 0.2) * 1000)


def test_heartbeat_identity_and_silence_until_asked():
    with running_server() as server, MavClient(port_of(server)) as c:
        hb = c.hello()
        assert (hb.autopilot, hb.type, hb.custom_mode) == (M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_TYPE_QUADROTOR, STABILIZE)
        assert hb.get_srcSystem() == 1 and hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert c.absent("GLOBAL_POSITION_INT", 1.5), "ArduCopter streams nothing until asked"
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 5, 1)
        c.wait("GLOBAL_POSITION_INT")
        assert c.absent("ATTITUDE", 0.5), "only the requested group is streamed"
        c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 100_000)
        c.wait("ATTITUDE")
        c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)
        c.poll()
        assert c.absent("ATTITUDE", 0.5)
        ack = c.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        assert c.wait("MESSAGE_INTERVAL").interval_us == 200_000


def test_request_message_and_capabilities():
    with running_server() as server, MavClient(port_of(server)) as c:
        c.hello()
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == M.MAV_RESULT_ACCEPTED
        version = c.wait("AUTOPILOT_VERSION")
        assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert version.flight_sw_version >> 24 == 4
        c.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
        c.wait("AUTOPILOT_VERSION")
        _fix(c) if c.stream_all(2) is None else None
        assert c.command(M.MAV_CMD_GET_HOME_POSITION).result == M.MAV_RESULT_ACCEPTED
        home = c.wait("HOME_POSITION")
        assert abs(home.latitude * 1e-7 - -35.363261) < 1e-6
        assert c.command(M.MAV_CMD_REQUEST_MESSAGE, 12345).result == M.MAV_RESULT_DENIED
        assert c.command(M.MAV_CMD_DO_FENCE_ENABLE, 1).result == M.MAV_RESULT_UNSUPPORTED


def test_arming_rules_and_acks():
    with running_server() as server, MavClient(port_of(server)) as c:
        c.hello()
        before_fix = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert before_fix.result == M.MAV_RESULT_FAILED, "armed without a GPS fix"
        assert before_fix.target_system == 255 and before_fix.target_component == 190
        c.stream_all(5)
        _fix(c)
        assert c.set_mode(LAND).result == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_FAILED, "LAND is not armable"
        assert c.set_mode(AUTO).result == M.MAV_RESULT_FAILED, "AUTO without a mission"
        assert c.set_mode(STABILIZE).result == M.MAV_RESULT_ACCEPTED
        assert c.set_mode(123).result == M.MAV_RESULT_FAILED, "unknown mode number"
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5).result == M.MAV_RESULT_FAILED, "not armed"
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        c.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5).result == M.MAV_RESULT_FAILED, \
            "ArduCopter takes off only in GUIDED"
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
        c.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def test_armed_and_idle_on_the_ground_disarms_itself():
    with running_server(speedup=10) as server, MavClient(port_of(server)) as c:
        c.hello()
        c.stream_all(5)
        _fix(c)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        armed_at = c.wait("GLOBAL_POSITION_INT").time_boot_ms
        c.wait("STATUSTEXT", lambda m: "Disarming" in m.text)
        c.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        disarmed_at = c.wait("GLOBAL_POSITION_INT").time_boot_ms
        assert 9_000 < disarmed_at - armed_at < 12_000, "DISARM_DELAY is 10 s"


def test_guided_velocity_then_timeout_holds_in_guided():
    with running_server(speedup=4) as server, MavClient(port_of(server)) as c:
        c.hello()
        _airborne(c)
        moving = None
        for _ in range(400):  # 2 m/s north, re-sent at every position report until tracked
            c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
                                                     0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0)
            m = c.wait("LOCAL_POSITION_NED", timeout_s=2.0)
            if abs(m.vx - 2.0) < 0.1:
                moving = m
                break
        assert moving is not None, "does not track the velocity setpoint"
        assert abs(moving.vy) < 0.1 and abs(moving.vz) < 0.1
        stopped = c.wait("LOCAL_POSITION_NED", lambda m: abs(m.vx) < 0.05, timeout_s=20)
        # GUID_TIMEOUT is 3 s after the last setpoint, which came just after `moving`.
        assert 2500 < stopped.time_boot_ms - moving.time_boot_ms < 7000
        assert stopped.x > moving.x + 4.0, "stopped before the 3 s guided timeout"
        # Still in GUIDED, and holding: the position no longer changes.
        assert c.wait("HEARTBEAT").custom_mode == GUIDED
        later = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > stopped.time_boot_ms + 2000)
        assert abs(later.x - stopped.x) < 0.2


def test_setpoints_outside_guided_are_ignored_and_position_targets_do_not_time_out():
    with running_server(speedup=4) as server, MavClient(port_of(server)) as c:
        c.hello()
        _airborne(c)
        first = c.wait("LOCAL_POSITION_NED")
        # A position target 10 m east of the EKF origin, sent once: it is kept beyond 3 s.
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8,
                                                 first.x, 10.0, first.z, 0, 0, 0, 0, 0, 0, 0, 0)
        there = c.wait("LOCAL_POSITION_NED", lambda m: abs(m.y - 10.0) < 0.1, timeout_s=30)
        assert abs(there.x - first.x) < 0.3 and abs(there.z - first.z) < 0.3
        target = c.wait("POSITION_TARGET_LOCAL_NED")
        assert abs(target.y - 10.0) < 1e-3
        assert c.set_mode(5).result == M.MAV_RESULT_ACCEPTED  # LOITER
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
                                                 0, 0, 0, 3.0, 0, 0, 0, 0, 0, 0, 0)
        c.poll()
        assert c.absent("NOTHING", 0.5)
        held = c.wait("LOCAL_POSITION_NED")
        assert abs(held.vx) < 0.1 and abs(held.y - 10.0) < 0.3, "LOITER followed a GUIDED setpoint"


def test_local_position_is_about_the_first_fix_and_home_moves_on_arming():
    with running_server(speedup=10) as server, MavClient(port_of(server)) as c:
        c.hello()
        _airborne(c, 4.0)
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8,
                                                 12.0, 0, -4.0, 0, 0, 0, 0, 0, 0, 0, 0)
        c.wait("LOCAL_POSITION_NED", lambda m: abs(m.x - 12.0) < 0.1, timeout_s=30)
        assert c.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        c.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=30)
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
        assert c.set_mode(GUIDED).result == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        c.command(M.MAV_CMD_GET_HOME_POSITION)
        home = c.wait("HOME_POSITION")
        assert abs(home.x - 12.0) < 0.3, "home is reset where the vehicle arms"
        local = c.wait("LOCAL_POSITION_NED")
        assert abs(local.x - 12.0) < 0.3, "LOCAL_POSITION_NED must stay about the first fix"
        glob = c.wait("GLOBAL_POSITION_INT")
        assert abs(glob.relative_alt) < 200


def test_commands_for_other_systems_are_ignored():
    with running_server("--count", "2") as server, MavClient(port_of(server, 0)) as c:
        c.hello()
        c.mav.command_long_send(2, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        c.mav.command_long_send(1, 77, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        assert c.absent("COMMAND_ACK", 1.0)
        assert server.vehicles[0].counters.not_for_us == 2
        assert server.vehicles[1].counters.messages == 0
        with MavClient(port_of(server, 1)) as c2:
            hb = c2.hello()
            assert hb.get_srcSystem() == 2
            assert c2.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target=2).result == 0


def test_every_recent_client_gets_the_streams():
    with running_server() as server, MavClient(port_of(server)) as a, MavClient(port_of(server), 254) as b:
        a.hello()
        b.hello()
        a.stream_all(5)
        b.wait("GLOBAL_POSITION_INT")
        a.wait("GLOBAL_POSITION_INT")
        assert len(server.vehicles[0].clients) == 2


def test_global_position_target_in_relative_altitude_frame():
    with running_server(speedup=8) as server, MavClient(port_of(server)) as c:
        c.hello()
        _airborne(c, 5.0)
        home = c.wait("GLOBAL_POSITION_INT")
        lat = home.lat
        lon = home.lon + int(round(20.0 / (111319.49 * 0.81548) * 1e7))  # ~20 m east at -35.36
        c.mav.set_position_target_global_int_send(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0x0DF8,
                                                  lat, lon, 12.0, 0, 0, 0, 0, 0, 0, 0, 0)
        there = c.wait("LOCAL_POSITION_NED", lambda m: abs(m.y - 20.0) < 0.3 and abs(m.z + 12.0) < 0.3,
                       timeout_s=40)
        assert abs(there.x) < 0.3
