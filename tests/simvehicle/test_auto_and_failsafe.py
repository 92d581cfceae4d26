"""AUTO flown item by item (speed change, reached items, RTL home) and the GCS failsafe."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.maths.geodesy import global_to_ned, ned_to_global
from tests.simvehicle.helpers import MavClient, port_of, running_server
from tests.simvehicle.test_mission_protocol import _upload

M = mavlink2
HOME = (-35.363261, 149.165230, 584.0)
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
RTL, AUTO, GUIDED = 6, 3, 4
pytestmark = pytest.mark.timeout(150)


def test_auto_mission_speed_change_reached_items_and_rtl_home():
    north = ned_to_global([60.0, 0.0, 0.0], HOME)
    items = [(M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_WAYPOINT, 0.0, HOME[0], HOME[1], HOME[2]),
             (REL, M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 8.0),
             (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.0, 0.0, 0.0),
             (REL, M.MAV_CMD_NAV_WAYPOINT, 0.0, float(north[0]), float(north[1]), 8.0),
             (REL, M.MAV_CMD_NAV_LOITER_TIME, 4.0, float(north[0]), float(north[1]), 8.0),
             (REL, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0.0, 0.0, 0.0, 0.0)]
    with running_server(speedup=8) as server, MavClient(port_of(server)) as c:
        c.hello()
        c.stream_all(10)
        c.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
        assert _upload(c, items) == M.MAV_MISSION_ACCEPTED
        # DO_CHANGE_SPEED param2 is the speed: patch item 2 to 3 m/s through a fresh upload.
        c.mav.mission_count_send(1, 1, len(items), 0)
        for seq in range(len(items)):
            req = c.wait("MISSION_REQUEST_INT", lambda m, s=seq: m.seq == s)
            frame, cmd, p1, lat, lon, alt = items[req.seq]
            p2 = 3.0 if cmd == M.MAV_CMD_DO_CHANGE_SPEED else 0.0
            c.mav.mission_item_int_send(1, 1, req.seq, frame, cmd, 0, 1, p1, p2, 0, 0,
                                        int(round(lat * 1e7)), int(round(lon * 1e7)), alt, 0)
        assert c.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
        assert c.set_mode(GUIDED).result == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert c.command(M.MAV_CMD_MISSION_START).result == 0
        assert c.wait("HEARTBEAT").custom_mode == AUTO
        reached, top_speed, far, now_ms, loiter_ms = [], 0.0, 0.0, 0, []
        while True:
            m = c.wait({"MISSION_ITEM_REACHED", "MISSION_CURRENT", "VFR_HUD", "GLOBAL_POSITION_INT",
                        "HEARTBEAT"}, timeout_s=30)
            kind = m.get_type()
            if kind == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
                if m.seq == 4:
                    loiter_ms.append(now_ms)
            elif kind == "MISSION_CURRENT":
                if m.seq == 5 and len(loiter_ms) == 1:
                    loiter_ms.append(now_ms)
            elif kind == "VFR_HUD":
                top_speed = max(top_speed, m.groundspeed)
            elif kind == "GLOBAL_POSITION_INT":
                now_ms = m.time_boot_ms
                far = max(far, float(global_to_ned(m.lat * 1e-7, m.lon * 1e-7, HOME[2], HOME)[0]))
            elif not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
                break
        assert reached == [1, 3, 4, 5], "takeoff, waypoint, loiter, then RTL (landed), in order"
        assert 3800 <= loiter_ms[1] - loiter_ms[0] <= 4800, "NAV_LOITER_TIME holds for param1 seconds"
        assert 2.7 < top_speed < 3.3, f"DO_CHANGE_SPEED 3 m/s not honoured: {top_speed}"
        assert far > 58.0
        end = c.wait("GLOBAL_POSITION_INT")
        ned = global_to_ned(end.lat * 1e-7, end.lon * 1e-7, end.alt * 1e-3, HOME)
        assert abs(ned[0]) < 1.0 and abs(ned[1]) < 1.0 and end.relative_alt < 300, "RTL lands at home"
        assert c.wait("MISSION_CURRENT").mission_state == M.MISSION_STATE_COMPLETE


def test_gcs_failsafe_returns_when_the_gcs_goes_quiet():
    with running_server(speedup=4) as server, MavClient(port_of(server), heartbeat_s=None) as c:
        c.hello()
        c.stream_all(10)
        c.wait("GPS_RAW_INT", lambda m: m.fix_type >= 3)
        assert c.set_mode(GUIDED).result == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5).result == 0
        c.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 4000)
        c.mav.heartbeat_send(M.MAV_TYPE_GCS, 8, 0, 0, 0)
        for name, value in ((b"FS_GCS_TIMEOUT", 2.0), (b"FS_GCS_ENABLE", 1.0)):
            c.mav.param_set_send(1, 1, name, value, M.MAV_PARAM_TYPE_REAL32)
            c.wait("PARAM_VALUE", lambda m, n=name.decode(): m.param_id == n)
        for _ in range(4):  # heartbeats keep it in GUIDED
            c.mav.heartbeat_send(M.MAV_TYPE_GCS, 8, 0, 0, 0)
            assert c.wait("HEARTBEAT").custom_mode == GUIDED
        # No more GCS heartbeats (other traffic does not count): RTL after FS_GCS_TIMEOUT.
        c.wait("STATUSTEXT", lambda m: "GCS" in m.text, timeout_s=10)
        assert c.wait("HEARTBEAT").custom_mode == RTL
