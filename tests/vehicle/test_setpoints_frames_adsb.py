import asyncio
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.maths.geodesy import ned_to_global
from agent.vehicle.adsb import track_from_adsb_vehicle
from agent.vehicle.frames import swarm_down_to_alt_m, swarm_position_ned, swarm_velocity_ned
from agent.vehicle.setpoints import ALT_HOLD_MAX_MPS, SetpointStreamer, altitude_hold_vz, make_setpoint
from agent.vehicle.state import LandedState, VehicleState, position_from_global_position_int

ORIGIN = (-35.363261, 149.165230, 584.0)


def _state(lat, lon, alt, vel=(1.0, 2.0, -0.5)) -> VehicleState:
    return VehicleState(sysid=1, autopilot="ardupilot", lat_deg=lat, lon_deg=lon, alt_m=alt,
                        relative_alt_m=alt - ORIGIN[2], vel_ned_mps=vel, heading_deg=0.0, armed=True,
                        mode="GUIDED", landed_state=LandedState.IN_AIR, system_status=4, home=None,
                        ready_to_arm=True, position_stamp_s=0.0, heartbeat_age_s=0.1, link_alive=True)


def test_swarm_position_comes_from_the_global_position():
    lat, lon, alt = ned_to_global(np.array([30.0, -12.0, -10.0]), ORIGIN)
    state = _state(float(lat), float(lon), float(alt))
    assert np.allclose(swarm_position_ned(state, ORIGIN), [30.0, -12.0, -10.0], atol=1e-3)
    assert np.allclose(swarm_velocity_ned(state), [1.0, 2.0, -0.5])
    assert swarm_down_to_alt_m(-10.0, ORIGIN) == pytest.approx(594.0)


def test_global_position_int_decodes_to_si_units():
    msg = mavlink2.MAVLink_global_position_int_message(1234, -353632610, 1491652300, 594_500, 10_500,
                                                       150, -250, 30, 9000)
    pos = position_from_global_position_int(msg)
    assert (pos.lat_deg, pos.lon_deg) == pytest.approx((-35.363261, 149.16523))
    assert pos.alt_m == pytest.approx(594.5) and pos.relative_alt_m == pytest.approx(10.5)
    assert pos.vel_ned_mps == pytest.approx((1.5, -2.5, 0.3))
    assert pos.heading_deg == pytest.approx(90.0)
    no_fix = mavlink2.MAVLink_global_position_int_message(1, 0, 0, 0, 0, 0, 0, 0, 65535)
    assert position_from_global_position_int(no_fix) is None


def test_setpoints_refuse_non_finite_numbers():
    with pytest.raises(ValueError):
        make_setpoint((1.0, math.nan, 0.0))
    with pytest.raises(ValueError):
        make_setpoint((1.0, 0.0, 0.0), accel_ned_mps2=(0.0, 0.0))
    with pytest.raises(ValueError):
        make_setpoint((1.0, 0.0, 0.0), alt_m=math.inf)
    sp = make_setpoint(np.array([1, 2, 3]), alt_m=600)
    assert sp.vel_ned_mps == (1.0, 2.0, 3.0) and sp.alt_m == 600.0


def test_altitude_hold_pulls_toward_the_target_and_is_bounded():
    assert altitude_hold_vz(0.0, alt_m=590.0, target_alt_m=594.0) < 0  # too low -> climb (up is -z)
    assert altitude_hold_vz(0.0, alt_m=598.0, target_alt_m=594.0) > 0
    assert altitude_hold_vz(0.3, alt_m=594.0, target_alt_m=594.0) == pytest.approx(0.3)
    assert altitude_hold_vz(0.0, alt_m=0.0, target_alt_m=1000.0) == pytest.approx(-ALT_HOLD_MAX_MPS)


def test_adsb_vehicle_becomes_a_track_with_ned_velocity():
    msg = mavlink2.MAVLink_adsb_vehicle_message(0xABCDEF, -353600000, 1491700000, 0, 650_000, 9000,
                                                1000, 200, b"INTRUDR1", 1, 2, 1 | 2 | 4 | 8 | 16, 1200)
    track = track_from_adsb_vehicle(msg, now_s=100.0)
    assert track.icao_address == 0xABCDEF and track.callsign == "INTRUDR1"
    assert track.alt_m == pytest.approx(650.0)
    assert track.vel_ned_mps == pytest.approx((0.0, 10.0, -2.0), abs=1e-9)  # east at 10 m/s, climbing
    assert track.stamp_s == pytest.approx(98.0)
    no_coords = mavlink2.MAVLink_adsb_vehicle_message(1, 0, 0, 0, 0, 0, 0, 0, b"", 0, 0, 2, 0)
    assert track_from_adsb_vehicle(no_coords, 0.0) is None


def test_streamer_resends_periodically_and_at_once_on_kick():
    async def run():
        loop = asyncio.get_running_loop()
        stamps = []
        streamer = SetpointStreamer(lambda: stamps.append(loop.time()), period_s=0.05)
        streamer.start()
        while len(stamps) < 5:
            await asyncio.sleep(0.01)
        before = len(stamps)
        kicked_at = loop.time()
        streamer.kick()
        while len(stamps) == before:
            await asyncio.sleep(0)
        await streamer.stop()
        count = len(stamps)
        await asyncio.sleep(0.15)
        return stamps, kicked_at, count

    stamps, kicked_at, count = asyncio.run(run())
    # every gap is at most about one period (a kick only makes one shorter)
    gaps = np.diff(stamps)
    assert gaps.max() < 0.05 * 3
    assert stamps[-1] - kicked_at < 0.04  # the kick sent before its period was over
    assert len(stamps) == count  # nothing after stop()


@pytest.mark.parametrize("yields", [0, 1, 2, 3])
def test_a_kick_as_the_stream_stops_does_not_keep_it_running(yields):
    """A kick (the control loop's new setpoint) landing as a mode change stops the stream:
    Python 3.11's wait_for can swallow that cancel; the stream must end all the same, or the
    vehicle flies its last velocity while the mode change waits forever."""
    async def run():
        sent = []
        streamer = SetpointStreamer(lambda: sent.append(1), period_s=10.0)
        hung = 0
        for _ in range(20):
            streamer.start()
            while not sent:
                await asyncio.sleep(0)
            for _ in range(yields):
                await asyncio.sleep(0)
            streamer.kick()
            for _ in range(yields):
                await asyncio.sleep(0)
            async with asyncio.timeout(5.0) as deadline:  # a hung stop() ends here, counted
                await streamer.stop()
            hung += deadline.expired()
            assert not streamer.running
            sent.clear()
        return hung

    assert asyncio.run(run()) == 0
