"""Separations by the vehicles' own clocks: a recorder that reads one vehicle's frames late
must not make two UAVs that passed 3.4 m apart look like a collision."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.maths.geodesy import ned_to_global
from groundstation.record import MANIFEST, TlogWriter
from groundstation.recording import RecordingError, load_recording, on_vehicle_clock, read_tlog
from groundstation.separations import closest_approaches

ORIGIN = (47.397742, 8.545594, 488.0)
SPEEDUP = 2.0
T0_S = 1_700_000_000.0
SPEED_MPS = 6.0
LAG_SIM_S = 0.8  # UAV 2 crosses the point UAV 1 crossed this much later
LATE_S = 0.4  # wall seconds the recorder read UAV 1's frames late, about the crossing
# passing at right angles, LAG_SIM_S apart: closest at half the lag, each 2.4 m from the point
TRUE_MIN_M = float(np.hypot(SPEED_MPS * LAG_SIM_S / 2, SPEED_MPS * LAG_SIM_S / 2))


def _pos(sysid: int, sim_s: float) -> np.ndarray:
    """UAV 1 flies north through the origin at sim time 10 s, UAV 2 east through it at 10.8 s."""
    if sysid == 1:
        return np.array([SPEED_MPS * (sim_s - 10.0), 0.0, -10.0])
    return np.array([0.0, SPEED_MPS * (sim_s - 10.0 - LAG_SIM_S), -10.0])


def _write_vehicle(directory, sysid: int) -> None:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    writer = TlogWriter(directory / f"uav-{sysid}.tlog")
    for k in range(400):  # 20 simulated s at 20 Hz
        sim_s = 0.05 * k
        lat, lon, alt = ned_to_global(_pos(sysid, sim_s), ORIGIN)
        made_s = T0_S + sim_s / SPEEDUP
        late = LATE_S if sysid == 1 and 8.0 <= sim_s <= 12.0 else 0.0
        msg = mavlink2.MAVLink_global_position_int_message(
            int(sim_s * 1000), int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
            int(round(float(alt) * 1000)), 10000, 0, 0, 0, 0)
        writer.write_frame(bytes(msg.pack(mav)), made_s + 0.003 + late)
    writer.close()


@pytest.fixture
def recording(tmp_path):
    for sysid in (1, 2):
        _write_vehicle(tmp_path, sysid)
    (tmp_path / MANIFEST).write_text(json.dumps({
        "version": 1, "origin": list(ORIGIN), "speedup": SPEEDUP,
        "vehicles": [{"sysid": i, "tlog": f"uav-{i}.tlog"} for i in (1, 2)]}))
    return tmp_path


def test_the_vehicle_clock_undoes_late_reads_and_restarts_at_a_reboot():
    boot = np.array([0.0, 1.0, 2.0, 3.0, 0.5, 1.5])  # rebooted after the fourth sample
    made = np.array([0.0, 0.5, 1.0, 1.5, 9.25, 9.75])  # wall seconds (speedup 2)
    recv = made + np.array([0.01, 0.4, 0.01, 0.2, 0.02, 0.3])
    assert on_vehicle_clock(recv, boot, SPEEDUP) == pytest.approx(made + np.array([0.01] * 4 + [0.02] * 2))


def test_a_late_read_does_not_make_a_collision(recording):
    # what receive times alone say: UAV 1 seen 0.8 sim s late, just as UAV 2 reaches the point
    raw = {sysid: [(t, m.time_boot_ms) for t, m in read_tlog(recording / f"uav-{sysid}.tlog")]
           for sysid in (1, 2)}
    t_cross_2 = next(t for t, boot in raw[2] if boot == int((10.0 + LAG_SIM_S) * 1000))
    t_cross_1 = next(t for t, boot in raw[1] if boot == 10_000)
    assert t_cross_1 == pytest.approx(t_cross_2, abs=0.01)

    rec = load_recording(recording)
    assert rec.speedup == SPEEDUP
    closest = closest_approaches(rec, collision_distance_m=1.0, airborne_above_m=0.5)
    assert closest.collisions == 0 and closest.pair == (1, 2)
    assert closest.min_separation_m == pytest.approx(TRUE_MIN_M, abs=0.05)
    assert closest.t_s == pytest.approx(T0_S + (10.0 + LAG_SIM_S / 2) / SPEEDUP + 0.003, abs=0.03)


def test_a_pair_that_meets_is_one_collision_per_approach(recording):
    closest = closest_approaches(load_recording(recording), collision_distance_m=TRUE_MIN_M + 1.0,
                                 airborne_above_m=0.5)
    assert closest.collisions == 1


def test_a_bad_speedup_in_the_manifest_is_a_clear_error(recording):
    manifest = json.loads((recording / MANIFEST).read_text())
    (recording / MANIFEST).write_text(json.dumps({**manifest, "speedup": "fast"}))
    with pytest.raises(RecordingError, match="speedup"):
        load_recording(recording)
