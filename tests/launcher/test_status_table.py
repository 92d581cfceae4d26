"""The status table is a pure function of UAV states: rows, ages and swarm figures."""

from __future__ import annotations

import math

from agent.bus.payloads import UavState
from groundstation.status_table import render_status, swarm_figures


def state(uav_id, north, east, *, mode="formation", armed=True, stamp_s=100.0, healthy=True):
    return UavState(id=uav_id, seq=1, stamp_s=stamp_s, pos_ned_m=(north, east, -10.0),
                    vel_ned_mps=(3.0, 4.0, 0.0), mode=mode, armed=armed, flight_mode="GUIDED",
                    autopilot="simvehicle", healthy=healthy, neighbours=(),
                    revisions={})


def test_rows_sorted_by_id_with_age_altitude_and_speed():
    states = {2: state(2, 0.0, 4.0, stamp_s=99.5), 1: state(1, 0.0, 0.0, mode="avoid",
                                                             healthy=False)}
    text = render_status(states, now_s=101.0, expected=3)
    header, row1, row2, summary = text.splitlines()
    assert header.split()[:2] == ["id", "autopilot"]
    assert row1.split()[0] == "1" and "avoid" in row1 and "UNHEALTHY" in row1
    cells = row2.split()
    assert cells[0] == "2" and cells[7] == "10.0" and cells[8] == "5.0" and cells[-1] == "1.5"
    assert summary.startswith("2 reporting (1 missing), 2 armed, 1 avoiding")
    assert "min separation 4.00 m" in summary


def test_formation_error_is_zero_when_the_shape_is_held_anywhere():
    offsets = [(0.0, 0.0), (0.0, 4.0), (-4.0, 0.0)]
    held = {i + 1: state(i + 1, 50 + n, 7 + e) for i, (n, e) in enumerate(offsets)}
    assert swarm_figures(held, offsets).formation_error_m < 1e-9
    bent = {**held, 3: state(3, 50.0, 7.0 + 3.0)}
    assert swarm_figures(bent, offsets).formation_error_m > 1.0


def test_empty_swarm():
    fig = swarm_figures({})
    assert fig.reporting == 0 and math.isnan(fig.min_separation_m)
    assert render_status({}, 0.0).splitlines()[-1].startswith("0 reporting")


def unplaced(uav_id, *, revisions=None, position=True):
    from agent.bus.payloads import GeoPoint

    geo = GeoPoint(lat_deg=-35.3632610, lon_deg=149.1652300 + 1e-4 * uav_id, alt_amsl_m=584.0)
    return UavState(id=uav_id, seq=1, stamp_s=100.0, vel_ned_mps=(0.0, 0.0, 0.0), armed=False,
                    flight_mode="STABILIZE", autopilot="ardupilot", revisions=revisions or {},
                    global_position=geo if position else None, gps_fix_type=3 if position else 1,
                    ekf_ready=position)


def test_uavs_without_a_swarm_frame_show_what_is_known_and_why_the_rest_is_not():
    states = {1: unplaced(1), 2: unplaced(2, revisions={"origin": 5}, position=False),
              3: state(3, 0.0, 4.0)}
    lines = render_status(states, now_s=101.0, expected=3).splitlines()
    row1, row2 = lines[1].split(), lines[2].split()
    assert row1[5:8] == ["-", "-", "-"] and row1[9:13] == ["-35.3632610", "149.1653300", "584.0", "3D/ok"]
    assert row2[9:13] == ["-", "-", "-", "nofix/wait"]
    assert lines[3].split()[12] == "-/-"  # a state that does not say
    assert "UAV(s) 1: no swarm-frame position: no swarm origin yet; set one with" in lines[4]
    assert lines[5] == "UAV(s) 2: no swarm-frame position: its vehicle reports no position (GPS fix?)"
    # figures count every UAV that reports, and measure the ones in the swarm frame
    assert lines[-1].startswith("3 reporting, 1 armed, 0 avoiding; formation error - m, C 0.00 m")
    fig = swarm_figures(states)
    assert fig.reporting == 3 and math.isnan(fig.min_separation_m)
