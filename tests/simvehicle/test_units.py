"""Pure logic: dynamics, stream schedules, client and track tables, parameter encodings."""

from __future__ import annotations

import struct
from types import SimpleNamespace

import numpy as np
import pytest

from simvehicle import dynamics
from simvehicle.adsb import TrackTable
from simvehicle.autopilots import ARDUCOPTER, PX4
from simvehicle.autopilots.base import PARAM_INT32, PARAM_REAL32
from simvehicle.clients import Client, ClientTable
from simvehicle.params import ParamStore, decode_value, encode_value
from simvehicle.streams import StreamSchedule

DT = 0.04


def _run(vel_sp, steps, *, pos=None, powered=True, ground=0.0, wind=(0.0, 0.0, 0.0),
         acc_xy=2.5, acc_z=1.0, tau=0.35):
    n = len(vel_sp)
    pos = np.zeros((n, 3)) if pos is None else np.array(pos, float)
    vel = np.zeros((n, 3))
    peak_acc = 0.0
    for _ in range(steps):
        pos, vel, acc = dynamics.step(pos, vel, np.asarray(vel_sp, float), np.zeros((n, 3)),
                                      np.full(n, powered), np.full(n, ground), np.tile(wind, (n, 1)),
                                      np.full(n, tau), np.full(n, acc_xy), np.full(n, acc_z), DT)
        peak_acc = max(peak_acc, float(np.max(np.hypot(acc[:, 0], acc[:, 1]))))
    return pos, vel, peak_acc


def test_velocity_converges_to_the_setpoint_within_the_acceleration_limit():
    pos, vel, peak = _run([[3.0, -4.0, 0.0]], 250, pos=[[0.0, 0.0, -10.0]])  # 10 s
    assert np.allclose(vel[0], [3.0, -4.0, 0.0], atol=1e-3), "still air leaves no offset"
    # Drag is compensated; what the inner loop demands is bounded by accel_xy.
    assert peak <= 2.5 + 0.15 * 5.0 + 1e-9


def test_unpowered_vehicles_fall_and_stop_on_the_ground():
    pos, vel, _ = _run([[0.0, 0.0, 0.0]], 100, pos=[[0.0, 0.0, -20.0]], powered=False)
    assert pos[0, 2] == pytest.approx(0.0) and np.allclose(vel, 0.0)


def test_nothing_goes_below_the_ground():
    pos, vel, _ = _run([[1.0, 0.0, 2.0]], 100)
    assert pos[0, 2] <= 0.0 and np.allclose(vel, 0.0), "a landed vehicle does not slide"


def test_wind_pushes_a_vehicle_holding_zero_velocity():
    pos, vel, _ = _run([[0.0, 0.0, 0.0]], 250, pos=[[0.0, 0.0, -10.0]], wind=(0.0, 10.0, 0.0))
    assert vel[0, 1] == pytest.approx(10.0 * 0.15 * 0.35 / (1 + 0.15 * 0.35), rel=0.02), \
        "the velocity loop rejects most of the wind"


def test_guidance_brakes_to_a_stop_at_the_target_without_overshoot():
    n = 1
    pos, vel = np.array([[0.0, 0.0, -10.0]]), np.zeros((1, 3))
    target = np.array([[50.0, 0.0, -10.0]])
    max_north = 0.0
    for _ in range(1500):
        sp = dynamics.guidance_velocity(pos, target, np.ones(n, bool), np.ones(n, bool), np.zeros((1, 3)),
                                        np.full(n, 10.0), np.full(n, 2.5), np.full(n, 1.5),
                                        np.full(n, 2.5), np.full(n, 1.0))
        assert np.hypot(sp[0, 0], sp[0, 1]) <= 10.0 + 1e-9
        pos, vel, _ = dynamics.step(pos, vel, sp, np.zeros((1, 3)), np.ones(n, bool), np.zeros(n),
                                    np.zeros((1, 3)), np.full(n, 0.35), np.full(n, 2.5), np.full(n, 1.0), DT)
        max_north = max(max_north, pos[0, 0])
    assert pos[0, 0] == pytest.approx(50.0, abs=0.05)
    assert max_north < 50.5


def test_clamp_velocity_limits_speed_climb_and_descent():
    out = dynamics.clamp_velocity(np.array([[30.0, 40.0, -9.0], [1.0, 0.0, 9.0]]),
                                  np.array([5.0, 5.0]), np.array([2.0, 2.0]), np.array([1.0, 1.0]))
    assert np.allclose(out, [[3.0, 4.0, -2.0], [1.0, 0.0, 1.0]])


def test_gusts_have_the_requested_spread():
    rng = np.random.default_rng(3)
    gust = np.zeros((400, 3))
    for _ in range(400):
        gust = dynamics.gust_step(gust, np.full(400, 2.0), 0.5, rng.standard_normal((400, 3)))
    assert np.std(gust) == pytest.approx(2.0, rel=0.15)


def test_stream_schedule_rates_intervals_and_groups():
    s = StreamSchedule({})
    s.set_rate(33, 10.0, 0.0)
    sent = [t for t in np.arange(0.0, 1.0, 0.04) if 33 in s.due(t)]
    assert len(sent) == 10
    assert s.interval_us(33) == 100_000
    s.set_interval_us(33, -1, 1.0)
    assert s.interval_us(33) == -1 and 33 not in s.due(5.0)
    s.set_group(0, 2.0, 0.0)  # all groups
    assert s.interval_us(30) == 500_000 and s.interval_us(24) == 500_000
    px4 = StreamSchedule(PX4.default_rates_hz)
    px4.set_interval_us(33, 1_000_000, 0.0)
    px4.set_interval_us(33, 0, 0.0)  # back to the default
    assert px4.interval_us(33) == int(1e6 / PX4.default_rates_hz[33])


def test_stream_schedule_does_not_burst_after_a_stall():
    s = StreamSchedule({})
    s.set_rate(30, 10.0, 0.0)
    assert s.due(0.0) == [30]
    assert s.due(10.0) == [30] and s.due(10.01) == []


def test_client_table_expires_quiet_peers_but_never_permanent_ones():
    table = ClientTable(timeout_s=10.0)
    table.add(Client(("127.0.0.1", 1), None, last_heard_s=0.0))
    table.add(Client(("127.0.0.1", 2), None, last_heard_s=5.0))
    table.add(Client(("127.0.0.1", 3), None, last_heard_s=0.0, permanent=True))
    assert table.expire(12.0) == [("127.0.0.1", 1)]
    assert sorted(table.addresses()) == [("127.0.0.1", 2), ("127.0.0.1", 3)]
    assert table.expire(16.0) == [("127.0.0.1", 2)]
    assert table.addresses() == [("127.0.0.1", 3)]


def test_a_full_client_table_refuses_new_addresses_and_keeps_the_known_ones():
    table = ClientTable(timeout_s=10.0, max_clients=2)
    first = table.add(Client(("127.0.0.1", 1), None, last_heard_s=0.0))
    assert table.add(Client(("127.0.0.1", 2), None, last_heard_s=0.0)) is not None
    assert table.add(Client(("127.0.0.1", 3), None, last_heard_s=0.0)) is None
    assert table.get(("127.0.0.1", 1)) is first and len(table) == 2
    assert table.add(Client(("127.0.0.1", 1), None, last_heard_s=1.0)) is not None  # a known one
    table.expire(10.5)  # address 2 went quiet: there is room again
    assert table.add(Client(("127.0.0.1", 3), None, last_heard_s=10.5)) is not None


def _adsb(icao: int, lat: int = 0):
    return SimpleNamespace(ICAO_address=icao, lat=lat, lon=0)


def test_track_table_keeps_fresh_tracks_only():
    tracks = TrackTable(timeout_s=5.0)
    assert tracks.update(_adsb(1), 0.0, ("a", 1)) is not None
    assert tracks.update(_adsb(2, lat=950_000_000), 0.0, ("a", 1)) is None  # no valid position
    tracks.update(_adsb(3), 3.0, ("a", 1))
    assert [t.msg.ICAO_address for t in tracks.fresh(6.0)] == [3]
    tracks.expire(6.0)
    assert len(tracks) == 1


def test_param_encodings():
    assert encode_value(7, PARAM_INT32, bytewise=False) == 7.0
    wire = encode_value(7, PARAM_INT32, bytewise=True)
    assert struct.unpack("<i", struct.pack("<f", wire))[0] == 7
    assert decode_value(wire, PARAM_INT32, bytewise=True) == 7.0
    assert encode_value(2.5, PARAM_REAL32, bytewise=True) == 2.5


def test_param_store_roles_units_and_refusals():
    store = ParamStore(ARDUCOPTER.params, {"MAV_SYSID": 4})
    assert store.get("MAV_SYSID") == 4
    assert store.si("wp_speed_mps") == pytest.approx(10.0)  # WPNAV_SPEED is in cm/s
    assert store.set("SYSID_THISMAV", 3) is None
    assert store.set("WPNAV_SPEED", float("nan")) is None
    assert store.set("DISARM_DELAY", 1000) is not None and store.get("DISARM_DELAY") == 127
    assert store.si("takeoff_alt_m", 2.0) == 2.0  # ArduCopter has no such parameter
    assert ParamStore(PX4.params).si("setpoint_timeout_s") == 1.0


def _bare_vehicle(seed: int):
    from simvehicle.cli import build_parser, configs_from_args
    from simvehicle.fleet import Fleet
    from simvehicle.vehicle import SimVehicle
    cfg = configs_from_args(build_parser().parse_args([]))[0]
    return SimVehicle(cfg, Fleet(cfg.home, 1, seed=seed), lambda buf, addr: None)


def test_gps_noise_parameter_scatters_reports_reproducibly_by_seed():
    from simvehicle.telemetry import reported_position

    def reports(seed):
        v = _bare_vehicle(seed)
        v.params.set("SIM_GPS_NOISE", 2.0)
        return np.array([reported_position(v)[0] for _ in range(2000)])

    a, b, c = reports(1), reports(1), reports(2)
    assert np.std(a[:, 0]) == pytest.approx(2.0, rel=0.1)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    quiet = _bare_vehicle(1)
    assert np.allclose([reported_position(quiet)[0] for _ in range(10)], quiet.fleet.pos[0])


def test_wind_parameters_blow_a_hovering_vehicle_downwind():
    v = _bare_vehicle(0)
    v.params.set("SIM_WIND_SPD", 8.0)
    v.params.set("SIM_WIND_DIR", 270.0)  # from the west: pushes east
    v.flight.params_changed()
    f = v.fleet
    f.pos[0, 2] = f.ground[0] - 20.0
    f.target[0] = f.pos[0]
    f.powered[0] = True
    f.track_xy[0] = False  # velocity control to zero, no position hold
    for _ in range(250):
        f.step(0.04)
    assert f.vel[0, 1] > 0.3 and abs(f.vel[0, 0]) < 1e-6
