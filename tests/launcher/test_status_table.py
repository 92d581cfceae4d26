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
