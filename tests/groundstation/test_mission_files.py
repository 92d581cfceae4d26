"""Mission files: both formats load, bad ones are refused naming the line or item, and the
per-vehicle offset copies and the centre's route are where geometry says they are."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from agent.maths.geodesy import global_to_ned
from groundstation.missions import (
    MissionFileError, format_wpl, load_mission, mission_speed_mps, offset_copy, parse_mission, route_ned,
    route_setting,
)

ORIGIN = (47.3977, 8.5456, 488.0)

WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.3977\t8.5456\t488.0\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t15\t1
2\t0\t3\t178\t1\t6\t-1\t0\t0\t0\t0\t1
3\t0\t3\t16\t0\t2\t0\t0\t47.3986\t8.5456\t15\t1
4\t0\t3\t16\t0\t2\t0\t0\t47.3986\t8.5469\t20\t1
5\t0\t0\t16\t0\t2\t0\t0\t47.3977\t8.5469\t510.5\t1
"""


def plan(items, home=(47.3977, 8.5456, 488.0)) -> dict:
    """A QGroundControl plan as QGC 4 writes it."""
    return {
        "fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {"version": 2, "firmwareType": 3, "vehicleType": 2, "cruiseSpeed": 15,
                    "hoverSpeed": 5, "plannedHomePosition": list(home), "items": items},
    }


def simple(jump_id, command, frame, params):
    return {"type": "SimpleItem", "autoContinue": True, "command": command, "doJumpId": jump_id,
            "frame": frame, "params": params}


PLAN_ITEMS = [
    simple(1, 22, 3, [0, 0, 0, None, 47.3977, 8.5456, 15]),
    simple(2, 16, 3, [0, 0, 0, None, 47.3986, 8.5456, 15]),
    simple(3, 178, 2, [1, 4, -1, 0, 0, 0, 0]),
    simple(4, 16, 3, [0, 0, 0, None, 47.3986, 8.5469, 20]),
]


def test_wpl_loads_through_mavwp_with_home_apart(tmp_path):
    path = tmp_path / "route.waypoints"
    path.write_text(WPL)
    m = load_mission(path)
    assert m.home == (47.3977, 8.5456, 488.0)
    assert [it.command for it in m.items] == [22, 178, 16, 16, 16]
    assert m.items[2].x == 473986000 and m.items[2].y == 85456000 and m.items[2].z == 15.0
    assert m.items[2].param2 == 2.0
    assert m.items[4].frame == 0  # AMSL kept as AMSL
    assert mission_speed_mps(m) == 6.0


def test_plan_loads_through_mavsdk_and_keeps_nan_yaw():
    m = parse_mission(json.dumps(plan(PLAN_ITEMS)))
    assert m.home == (47.3977, 8.5456, 488.0)
    assert [it.command for it in m.items] == [22, 16, 178, 16]
    assert [it.x for it in m.items if it.command == 16] == [473986000, 473986000]
    assert math.isnan(m.items[1].param4)  # QGC's null yaw: "keep heading"
    assert mission_speed_mps(m) == 4.0


def test_plan_expands_a_survey_complex_item():
    survey = {"type": "ComplexItem", "complexItemType": "survey", "version": 5,
              "TransectStyleComplexItem": {"Items": [
                  simple(10, 16, 3, [0, 0, 0, None, 47.3990, 8.5460, 30]),
                  simple(11, 16, 3, [0, 0, 0, None, 47.3990, 8.5470, 30]),
              ]}}
    m = parse_mission(json.dumps(plan([PLAN_ITEMS[0], survey, PLAN_ITEMS[3]])))
    assert [(it.command, it.x) for it in m.items] == [
        (22, 473977000), (16, 473990000), (16, 473990000), (16, 473986000)]
    assert m.items[2].y == 85470000


def test_wpl_written_back_reads_equal(tmp_path):
    m = parse_mission(WPL)
    again = parse_mission(format_wpl(list(m.items), m.home))
    assert again.items == m.items and again.home == m.home


@pytest.mark.parametrize("line, edit, message", [
    (5, lambda f: f.__setitem__(8, "abc"), "line 5"),
    (5, lambda f: f.__setitem__(8, "nan"), "line 5: MAV_CMD_NAV_WAYPOINT: latitude is not a finite number"),
    (5, lambda f: f.__setitem__(8, "91.5"), "line 5: MAV_CMD_NAV_WAYPOINT: latitude 91.5 out of range"),
    (6, lambda f: f.__setitem__(9, "-181"), "line 6: MAV_CMD_NAV_WAYPOINT: longitude -181.0 out of range"),
    (6, lambda f: f.__setitem__(3, "31999"), "line 6: unknown command 31999"),
    (6, lambda f: f.__setitem__(2, "1"), "line 6: MAV_CMD_NAV_WAYPOINT: frame 1 not supported"),
    (6, lambda f: f.__setitem__(10, "inf"), "line 6: MAV_CMD_NAV_WAYPOINT: altitude is not a finite number"),
    (6, lambda f: f.__delitem__(11), "line 6: invalid waypoint line with 11 values"),
    (6, lambda f: f.__setitem__(0, "7"), "line 6: index 7 out of sequence (expected 4)"),
    (7, lambda f: f.__setitem__(10, "99999"), "line 7: MAV_CMD_NAV_WAYPOINT: altitude 99999.0 m out of range"),
])
def test_bad_wpl_lines_are_refused_by_line(line, edit, message):
    lines = WPL.splitlines()
    fields = lines[line - 1].split("\t")
    edit(fields)
    lines[line - 1] = "\t".join(fields)
    with pytest.raises(MissionFileError) as err:
        parse_mission("\n".join(lines) + "\n", source="bad.waypoints")
    assert f"bad.waypoints: {message}" in str(err.value)


@pytest.mark.parametrize("text, message", [
    ("", "the file is empty"),
    ("   \n\n", "the file is empty"),
    ("QGC WPL 110\n", "no waypoint lines after the header"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.3977\t8.5456\t488.0\t1\n", "the mission has no items after home"),
    ("QGC WPL 120\n0\t1\t0\t16\t0\t0\t0\t0\t1\t1\t1\t1\n", "line 1: unsupported format 'QGC WPL 120'"),
    ("hello\n", "line 1: not a mission file"),
    ('{"fileType": "Plan", "mission": {"items": [}', "line 1 column 44: invalid JSON"),
    ('{"fileType": "Fence", "mission": {}}', "not a QGroundControl plan"),
])
def test_empty_and_foreign_files_are_refused(text, message):
    with pytest.raises(MissionFileError, match=message.replace("(", r"\(").replace("[", r"\[")):
        parse_mission(text, source="f")


def _plan_with(index, **change):
    items = json.loads(json.dumps(PLAN_ITEMS))
    items[index].update(change)
    return json.dumps(plan(items))


@pytest.mark.parametrize("text, message", [
    (_plan_with(1, params=[0, 0, 0, None, "x", 8.5, 15]), "mission item 1: params[4] is 'x', not a number"),
    (_plan_with(1, params=[0, 0, 0, None, 95.0, 8.5, 15]), "mission item 1: MAV_CMD_NAV_WAYPOINT: latitude 95.0 out of range"),
    (_plan_with(3, params=[0, 0, 0, None, None, 8.5, 15]), "mission item 3: latitude, longitude and altitude"),
    (_plan_with(2, command=9999), "mission item 2: unknown command 9999"),
    (_plan_with(1, params=[0, 0, 0]), "mission item 1: params must be a list of 7 values"),
    (_plan_with(0, type="Bogus"), "mission item 0: unknown item type 'Bogus'"),
    (json.dumps(plan([PLAN_ITEMS[0], {k: v for k, v in PLAN_ITEMS[1].items() if k != "frame"}])),
     "mission item 1: missing field 'frame'"),
    (json.dumps(plan(PLAN_ITEMS, home=(47.0, 200.0, 10.0))), "plannedHomePosition: longitude 200.0 out of range"),
    (json.dumps(plan([])), "mission.items is missing or empty"),
    (json.dumps(plan([simple(1, 178, 2, [1, 4, -1, 0, 0, 0, 0])])), "the mission has no item with a position"),
])
def test_bad_plan_items_are_refused_by_index(text, message):
    with pytest.raises(MissionFileError) as err:
        parse_mission(text, source="bad.plan")
    assert f"bad.plan: {message}" in str(err.value)


def test_offset_copies_sit_at_their_offset_from_the_centre():
    m = parse_mission(WPL)
    offsets = [np.array([10.0, 0.0]), np.array([-5.0, 8.0]), np.array([0.0, -12.0, -3.0])]
    centre = route_ned(m, ORIGIN)
    for offset in offsets:
        copy = offset_copy(m, offset, ORIGIN)
        assert [it.command for it in copy.items] == [it.command for it in m.items]
        moved = route_ned(copy, ORIGIN)
        want = np.zeros(3)
        want[: len(offset)] = offset
        # 1e-7 degree integers: about 1 cm
        assert np.allclose(moved - centre, want, atol=0.02)
        # items without a position (takeoff "here", DO_CHANGE_SPEED) are untouched
        assert copy.items[0] == m.items[0] and copy.items[1] == m.items[1]


def test_route_in_the_swarm_frame():
    m = parse_mission(WPL)
    route = route_ned(m, ORIGIN)
    assert route.shape == (3, 3)
    expected_ne = global_to_ned(np.array([47.3986, 47.3986, 47.3977]), np.array([8.5456, 8.5469, 8.5469]), 0.0, ORIGIN)
    assert np.allclose(route[:, :2], expected_ne[:, :2])
    # relative altitude is above home (taken at the origin); AMSL is against the origin's altitude
    assert route[:, 2].tolist() == [-15.0, -20.0, pytest.approx(488.0 - 510.5)]
    setting = route_setting(m, ORIGIN, 6.0)
    assert setting.speed_mps == 6.0 and np.allclose(setting.waypoints_ned_m, route)


def test_the_cli_waits_for_agents_as_long_as_swarm_control_does():
    from groundstation.cli import build_parser
    from groundstation.swarm_control import ACK_TIMEOUT_S

    args = build_parser().parse_args(["mission", "upload", "f.plan"])
    assert args.ack_timeout == ACK_TIMEOUT_S
