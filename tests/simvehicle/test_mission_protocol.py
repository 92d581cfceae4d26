"""The mission protocol item by item with pymavlink: upload, download, broken uploads,
refused items, clear, set current; both MISSION_ITEM_INT and the older MISSION_ITEM."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from tests.simvehicle.helpers import MavClient, port_of, running_server

M = mavlink2
HOME = (-35.363261, 149.165230)
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
pytestmark = pytest.mark.timeout(120)


def _items(n: int, alt: float = 10.0):
    """Home placeholder, takeoff, then waypoints going north."""
    out = [(M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_WAYPOINT, 0.0, HOME[0], HOME[1], 584.0),
           (REL, M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, alt)]
    for k in range(n - 2):
        out.append((REL, M.MAV_CMD_NAV_WAYPOINT, 0.0, HOME[0] + 1e-4 * (k + 1), HOME[1], alt))
    return out


def _upload(c: MavClient, items, use_int: bool = True) -> int:
    """Answer every request in turn; returns the MISSION_ACK type. Checks the request order."""
    c.mav.mission_count_send(1, 1, len(items), 0)
    while True:
        m = c.wait({"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"})
        if m.get_type() == "MISSION_ACK":
            return m.type
        assert (m.target_system, m.target_component) == (255, 190)
        frame, cmd, p1, lat, lon, alt = items[m.seq]
        if use_int:
            c.mav.mission_item_int_send(1, 1, m.seq, frame, cmd, 0, 1, p1, 0, 0, 0,
                                        int(round(lat * 1e7)), int(round(lon * 1e7)), alt, 0)
        else:
            c.mav.mission_item_send(1, 1, m.seq, frame - 3 if frame >= 5 else frame, cmd, 0, 1,
                                    p1, 0, 0, 0, lat, lon, alt, 0)


def _download(c: MavClient, use_int: bool = True) -> list:
    c.mav.mission_request_list_send(1, 1, 0)
    count = c.wait("MISSION_COUNT").count
    out = []
    for seq in range(count):
        if use_int:
            c.mav.mission_request_int_send(1, 1, seq, 0)
            out.append(c.wait("MISSION_ITEM_INT", lambda m: m.seq == seq))
        else:
            c.mav.mission_request_send(1, 1, seq, 0)
            out.append(c.wait("MISSION_ITEM", lambda m: m.seq == seq))
    c.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, 0)
    return out


@pytest.mark.parametrize("use_int", [True, False])
def test_upload_then_download_item_by_item(use_int):
    with running_server() as server, MavClient(port_of(server)) as c:
        c.hello()
        items = _items(5)
        requested = []
        c.mav.mission_count_send(1, 1, len(items), 0)
        while True:
            m = c.wait({"MISSION_REQUEST_INT", "MISSION_ACK"})
            if m.get_type() == "MISSION_ACK":
                assert m.type == M.MAV_MISSION_ACCEPTED
                break
            requested.append(m.seq)
            frame, cmd, p1, lat, lon, alt = items[m.seq]
            if use_int:
                c.mav.mission_item_int_send(1, 1, m.seq, frame, cmd, 0, 1, p1, 0, 0, 0,
                                            int(round(lat * 1e7)), int(round(lon * 1e7)), alt, 0)
            else:
                c.mav.mission_item_send(1, 1, m.seq, frame - 3 if frame >= 5 else frame, cmd, 0, 1,
                                        p1, 0, 0, 0, lat, lon, alt, 0)
        assert requested == [0, 1, 2, 3, 4]
        back = _download(c, use_int)
        assert [m.command for m in back] == [cmd for _, cmd, *_ in items]
        for m, (frame, cmd, p1, lat, lon, alt) in zip(back[1:], items[1:]):
            lat_back = m.x * 1e-7 if use_int else m.x
            # MISSION_ITEM carries degrees as float32: about 2e-6 deg (20 cm) of resolution.
            assert abs(lat_back - lat) < (1e-7 if use_int else 5e-6) and m.z == pytest.approx(alt)


def test_item_zero_reads_back_as_home_on_ardupilot_but_not_on_px4():
    for autopilot, expect_home in (("ardupilot", True), ("px4", False)):
        with running_server("--autopilot", autopilot) as server, MavClient(port_of(server)) as c:
            c.hello()
            items = _items(3)
            items[0] = (REL, M.MAV_CMD_NAV_WAYPOINT, 0.0, 1.0, 2.0, 30.0)  # not home at all
            assert _upload(c, items) == M.MAV_MISSION_ACCEPTED
            first = _download(c)[0]
            if expect_home:
                assert abs(first.x * 1e-7 - HOME[0]) < 1e-6 and first.frame == M.MAV_FRAME_GLOBAL
            else:
                assert first.x == 10_000_000 and first.z == pytest.approx(30.0)


def test_broken_off_upload_is_cancelled_and_the_old_mission_stays():
    with running_server() as server, MavClient(port_of(server)) as c:
        c.hello()
        old = _items(4)
        assert _upload(c, old) == M.MAV_MISSION_ACCEPTED
        new = _items(6, alt=50.0)
        c.mav.mission_count_send(1, 1, len(new), 0)
        for _ in range(2):  # answer two requests, then go silent
            m = c.wait("MISSION_REQUEST_INT")
            frame, cmd, p1, lat, lon, alt = new[m.seq]
            c.mav.mission_item_int_send(1, 1, m.seq, frame, cmd, 0, 1, p1, 0, 0, 0,
                                        int(lat * 1e7), int(lon * 1e7), alt, 0)
        repeats = [c.wait("MISSION_REQUEST_INT").seq for _ in range(2)]
        assert repeats == [2, 2], "the vehicle repeats its request for the missing item"
        ack = c.wait("MISSION_ACK", timeout_s=15)
        assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED
        back = _download(c)
        assert len(back) == 4 and back[1].z == pytest.approx(10.0)


def test_refused_item_aborts_and_keeps_the_old_mission():
    with running_server() as server, MavClient(port_of(server)) as c:
        c.hello()
        assert _upload(c, _items(3)) == M.MAV_MISSION_ACCEPTED
        bad = _items(4)
        bad[2] = (REL, 31999, 0.0, HOME[0], HOME[1], 10.0)  # no such command
        assert _upload(c, bad) == M.MAV_MISSION_UNSUPPORTED
        bad[2] = (REL, M.MAV_CMD_NAV_WAYPOINT, 0.0, 95.0, HOME[1], 10.0)  # latitude beyond 90
        assert _upload(c, bad) == M.MAV_MISSION_INVALID_PARAM5_X
        assert len(_download(c)) == 3


def test_second_uploader_is_denied_while_one_is_in_progress():
    with running_server() as server, MavClient(port_of(server)) as a, \
            MavClient(port_of(server), src_system=254) as b:
        a.hello()
        b.hello()
        a.mav.mission_count_send(1, 1, 3, 0)
        a.wait("MISSION_REQUEST_INT")
        b.mav.mission_count_send(1, 1, 3, 0)
        ack = b.wait("MISSION_ACK", lambda m: m.target_system == 254)
        assert ack.type == M.MAV_MISSION_DENIED


def test_clear_set_current_and_mission_current():
    with running_server() as server, MavClient(port_of(server)) as c:
        c.hello()
        assert _upload(c, _items(5)) == M.MAV_MISSION_ACCEPTED
        c.mav.mission_set_current_send(1, 1, 3)
        current = c.wait("MISSION_CURRENT", lambda m: m.seq == 3)
        assert current.total == 5
        assert c.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 2).result == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 99).result == M.MAV_RESULT_DENIED
        c.mav.mission_clear_all_send(1, 1, 0)
        assert c.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
        c.mav.mission_request_list_send(1, 1, 0)
        assert c.wait("MISSION_COUNT").count == 1  # ArduPilot always has its home item


def test_fence_and_rally_lists_are_kept_apart_from_the_mission():
    with running_server("--autopilot", "px4") as server, MavClient(port_of(server)) as c:
        c.hello()
        c.mav.mission_count_send(1, 1, 1, M.MAV_MISSION_TYPE_RALLY)
        req = c.wait("MISSION_REQUEST_INT")
        assert req.mission_type == M.MAV_MISSION_TYPE_RALLY
        c.mav.mission_item_int_send(1, 1, 0, REL, 5100, 0, 1, 0, 0, 0, 0,
                                    int(HOME[0] * 1e7), int(HOME[1] * 1e7), 20.0, M.MAV_MISSION_TYPE_RALLY)
        assert c.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
        c.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_RALLY)
        assert c.wait("MISSION_COUNT").count == 1
        c.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
        assert c.wait("MISSION_COUNT").count == 0
