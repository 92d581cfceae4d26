"""Separations from a recording: the vehicles' own positions, one collision per approach,
only while both are airborne."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.maths.geodesy import ned_to_global
from groundstation.record import MANIFEST, TlogWriter
from groundstation.recording import RecordingError, load_recording
from groundstation.separations import closest_approaches

ORIGIN = (47.397742, 8.545594, 488.0)
SPEEDUP = 2.0
T0_S = 1_700_000_000.0
SPEED_MPS = 6.0
LAG_S = 0.8  # simulated seconds: UAV 2 crosses the point UAV 1 crossed this much later
# passing at right angles, LAG_S apart: closest at half the lag, each 2.4 m from the point
TRUE_MIN_M = float(np.hypot(SPEED_MPS * LAG_S / 2, SPEED_MPS * LAG_S / 2))


def _pos(sysid: int, sim_s: float) -> np.ndarray:
    """UAV 1 flies north through the origin at 10 s, UAV 2 east through it at 10.8 s, both
    10 m up; UAV 3 stands on the ground right there."""
    if sysid == 1:
        return np.array([SPEED_MPS * (sim_s - 10.0), 0.0, -10.0])
    if sysid == 2:
        return np.array([0.0, SPEED_MPS * (sim_s - 10.0 - LAG_S), -10.0])
    return np.array([0.0, 0.3, 0.0])


@pytest.fixture
def recording(tmp_path):
    for sysid in (1, 2, 3):
        mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        writer = TlogWriter(tmp_path / f"uav-{sysid}.tlog")
        for k in range(400):  # 20 simulated s at 20 Hz
            sim_s = 0.05 * k
            lat, lon, alt = ned_to_global(_pos(sysid, sim_s), ORIGIN)
            msg = mavlink2.MAVLink_global_position_int_message(
                int(sim_s * 1000), int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
                int(round(float(alt) * 1000)), 0, 0, 0, 0, 0)
            writer.write_frame(bytes(msg.pack(mav)), T0_S + sim_s / SPEEDUP + 0.001 * sysid)
        writer.close()
    (tmp_path / MANIFEST).write_text(json.dumps({
        "version": 1, "origin": list(ORIGIN), "speedup": SPEEDUP,
        "vehicles": [{"sysid": i, "tlog": f"uav-{i}.tlog"} for i in (1, 2, 3)]}))
    return tmp_path


def test_the_closest_approach_of_two_airborne_vehicles(recording):
    rec = load_recording(recording)
    assert rec.speedup == SPEEDUP
    closest = closest_approaches(rec, collision_distance_m=1.0, airborne_above_m=0.5)
    # UAV 3 on the ground is 0.3 m from the point both fly over: not a collision
    assert closest.collisions == 0 and closest.pair == (1, 2)
    assert closest.min_separation_m == pytest.approx(TRUE_MIN_M, abs=0.05)
    assert closest.t_s == pytest.approx(T0_S + (10.0 + LAG_S / 2) / SPEEDUP, abs=0.03)


def test_a_pair_that_comes_too_close_is_one_collision_per_approach(recording):
    closest = closest_approaches(load_recording(recording), collision_distance_m=TRUE_MIN_M + 1.0,
                                 airborne_above_m=0.5)
    assert closest.collisions == 1


def test_a_bad_speedup_in_the_manifest_is_a_clear_error(recording):
    manifest = json.loads((recording / MANIFEST).read_text())
    (recording / MANIFEST).write_text(json.dumps({**manifest, "speedup": "fast"}))
    with pytest.raises(RecordingError, match="speedup"):
        load_recording(recording)
