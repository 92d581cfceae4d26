"""Vehicle against simvehicle run as a real process, in both firmware flavours.

Every vehicle runs on its own free port and is stopped through its process handle. Flights
use --speedup where the behaviour under test allows it; timeouts are generous wall-clock
bounds, and every wait is on the vehicle's state, never a bare sleep.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from agent.vehicle import (
    CommandRejected,
    ConnectTimeout,
    LandedState,
    MavlinkLink,
    Vehicle,
    swarm_position_ned,
)
from agent.vehicle.commands import CommandSender
from tests.vehicle.mavpeer import free_udp_port
from tests.vehicle.simproc import HOME, SimVehicleProcess

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(90)]

AUTOPILOTS = ("ardupilot", "px4")
VELOCITY_MODE = {"ardupilot": "GUIDED", "px4": "OFFBOARD"}
SPEEDUP = 3.0  # fast, yet PX4's 1 s offboard loss is 0.33 s wall: room for a loaded machine


@pytest.fixture
def sim(tmp_path):
    """Factory of simvehicle processes; all stopped at the end of the test."""
    started: list[SimVehicleProcess] = []

    def start(autopilot: str = "ardupilot", port: int | None = None, **kwargs) -> SimVehicleProcess:
        proc = SimVehicleProcess(port or free_udp_port(), autopilot=autopilot,
                                 log_path=tmp_path / f"sim-{len(started)}.log", **kwargs)
        started.append(proc.start())
        return proc

    yield start
    for proc in started:
        proc.stop()


def _url(proc: SimVehicleProcess) -> str:
    return f"udpout://127.0.0.1:{proc.port}"


def _flown(proc: SimVehicleProcess, fly, speedup: float = SPEEDUP) -> None:
    """Connect a Vehicle to ``proc``, await ``fly(vehicle)``, and close it (also on failure)."""
    async def run():
        vehicle = await Vehicle.connect(_url(proc), speedup=speedup, timeout_s=20)
        try:
            await fly(vehicle)
        finally:
            await vehicle.close()

    asyncio.run(run())


async def _fly_up(vehicle: Vehicle, alt_m: float = 5.0) -> None:
    await vehicle.takeoff(alt_m, timeout_s=60.0)
    assert vehicle.state.armed and vehicle.state.relative_alt_m > alt_m - 0.6


def _mode_log(vehicle: Vehicle) -> list[str]:
    """Every mode the vehicle's HEARTBEATs report from now on, in order."""
    modes: list[str] = []
    vehicle.link.add_handler("HEARTBEAT", lambda msg: modes.append(vehicle.autopilot.mode_name(msg.custom_mode))
                             if msg.get_srcSystem() == vehicle.sysid and msg.autopilot != 8 else None)
    return modes


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_connect_detects_the_autopilot_and_its_streams_arrive(sim, autopilot):
    proc = sim(autopilot, sysid=7, speedup=SPEEDUP)

    async def run():
        vehicle = await Vehicle.connect(_url(proc), target_sysid=7, speedup=SPEEDUP, timeout_s=20)
        try:
            assert vehicle.autopilot.name == autopilot and vehicle.sysid == 7
            state = await vehicle.wait_for(lambda s: s.has_position and s.home is not None
                                           and s.landed_state is LandedState.ON_GROUND, 10, "telemetry")
            assert state.link_alive and state.heartbeat_age_s < 2.0
            assert state.autopilot == autopilot and not state.armed
            ned = swarm_position_ned(state, HOME)
            assert np.linalg.norm(ned) < 2.0  # it stands at its home
            assert state.home.alt_m == pytest.approx(HOME[2], abs=1.0)
            # GLOBAL_POSITION_INT keeps coming at the rate asked for (20 Hz vehicle time)
            before = vehicle.link.stats().frames_in
            first = state.position_stamp_s
            await vehicle.wait_for(lambda s: s.position_stamp_s > first + 1.0, 10, "a second of positions")
            assert vehicle.link.stats().frames_in - before > 20
        finally:
            await vehicle.close()

    asyncio.run(run())


# What each family is asked for, as the vehicle's own MESSAGE_INTERVAL says (interval in us of
# vehicle time, -1: not streamed): GLOBAL_POSITION_INT at 20 Hz for both, LOCAL_POSITION_NED
# only for PX4 (the one whose setpoints carry a local z), ArduPilot's EKF_STATUS_REPORT only
# for ArduPilot (simvehicle streams no ESTIMATOR_STATUS, PX4's, in either flavour).
FAMILY_INTERVALS_US = {
    "ardupilot": {33: 50_000, 32: -1, 193: 1_000_000, 230: -1},
    "px4": {33: 50_000, 32: 100_000, 193: -1, 230: 1_000_000},
}


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_connect_asks_only_for_the_streams_of_its_autopilot_family(sim, autopilot):
    proc = sim(autopilot, sysid=7, speedup=SPEEDUP)
    intervals: dict[int, int] = {}

    async def run():
        vehicle = await Vehicle.connect(_url(proc), target_sysid=7, speedup=SPEEDUP, timeout_s=20)
        try:
            vehicle.link.add_handler("MESSAGE_INTERVAL", lambda m: intervals.__setitem__(m.message_id, m.interval_us))
            wanted = FAMILY_INTERVALS_US[autopilot]
            for msg_id in wanted:
                await vehicle.commands.long(510, (msg_id,), timeout_s=1.0)  # GET_MESSAGE_INTERVAL
            await vehicle.wait_for(lambda s: set(intervals) >= set(wanted), 10, "MESSAGE_INTERVAL replies")
        finally:
            await vehicle.close()

    asyncio.run(run())
    assert {m: intervals[m] for m in FAMILY_INTERVALS_US[autopilot]} == FAMILY_INTERVALS_US[autopilot]


def test_connect_times_out_clearly_without_a_vehicle():
    async def run():
        with pytest.raises(ConnectTimeout, match="no HEARTBEAT"):
            await Vehicle.connect(f"udpout://127.0.0.1:{free_udp_port()}", timeout_s=0.5)

    asyncio.run(run())


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_takeoff_velocity_control_and_land(sim, autopilot):
    proc = sim(autopilot, speedup=SPEEDUP)

    async def fly(vehicle):
        await _fly_up(vehicle)
        await vehicle.start_velocity_control()
        assert vehicle.state.mode == VELOCITY_MODE[autopilot] and vehicle.velocity_control
        start = swarm_position_ned(vehicle.state, HOME)
        hold_alt_m = vehicle.state.alt_m
        vehicle.set_velocity_ned((2.0, -1.0, 0.0), alt_m=hold_alt_m)
        assert vehicle.setpoint.vel_ned_mps == (2.0, -1.0, 0.0) and vehicle.setpoint.alt_m == hold_alt_m
        state = await vehicle.wait_for(
            lambda s: swarm_position_ned(s, HOME)[0] - start[0] > 15.0, 30, "15 m north")
        moved = swarm_position_ned(state, HOME) - start
        assert moved[1] < -4.0  # and west, at about half the rate
        assert state.vel_ned_mps[0] == pytest.approx(2.0, abs=0.3)
        assert state.vel_ned_mps[1] == pytest.approx(-1.0, abs=0.3)
        assert state.alt_m == pytest.approx(hold_alt_m, abs=1.0)
        assert state.mode == VELOCITY_MODE[autopilot]
        await vehicle.land()
        assert not vehicle.velocity_control
        state = await vehicle.wait_for(lambda s: not s.armed, 60, "landed and disarmed")
        assert state.relative_alt_m < 0.5

    _flown(proc, fly)


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
@pytest.mark.parametrize("down_to", ["2 m", "touchdown"])
def test_takeoff_sent_while_landing_climbs_back(sim, autopilot, down_to):
    """A takeoff sent while the vehicle lands climbs from where it is (ArduCopter refuses its
    takeoff command in the air), one sent after touchdown takes off again from the ground."""
    proc = sim(autopilot, speedup=SPEEDUP)

    async def fly(vehicle):
        await _fly_up(vehicle)
        await vehicle.land()
        if down_to == "2 m":
            await vehicle.wait_for(lambda s: s.relative_alt_m < 2.0, 60, "down to 2 m")
            assert vehicle.state.landed_state == LandedState.LANDING
        else:
            await vehicle.wait_for(lambda s: not s.in_air, 60, "landed")
        await vehicle.takeoff(5.0, timeout_s=60.0)
        state = vehicle.state
        assert state.armed and state.in_air and state.relative_alt_m == pytest.approx(5.0, abs=0.6)
        # and it stays up, not landing on: its positions over the next 2 s of vehicle time
        heights: list[tuple[int, float]] = []
        vehicle.link.add_handler("GLOBAL_POSITION_INT", lambda msg: heights.append(
            (msg.time_boot_ms, msg.relative_alt * 1e-3)) if msg.get_srcSystem() == vehicle.sysid else None)
        state = await vehicle.wait_for(
            lambda s: len(heights) > 1 and heights[-1][0] - heights[0][0] > 2000, 20, "2 s on")
        assert all(h == pytest.approx(5.0, abs=0.6) for _, h in heights), heights
        assert state.landed_state == LandedState.IN_AIR

    _flown(proc, fly)


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_streaming_keeps_velocity_control_alive_past_the_timeouts(sim, autopilot):
    """Streaming for three times ArduCopter's 3 s GUIDED timeout (nine times PX4's 1 s
    offboard loss) between rare control updates keeps the vehicle moving in its velocity mode;
    when streaming stops the autopilot's own timeout takes over."""
    proc = sim(autopilot, speedup=SPEEDUP)

    async def fly(vehicle):
        await _fly_up(vehicle)
        await vehicle.start_velocity_control()
        vehicle.set_velocity_ned((1.5, 0.0, 0.0), alt_m=vehicle.state.alt_m)  # one update, then none
        modes = _mode_log(vehicle)
        t0 = vehicle.state.position_stamp_s
        span_wall_s = 9.0 / SPEEDUP
        state = await vehicle.wait_for(lambda s: s.position_stamp_s > t0 + span_wall_s, 30, "9 s of streaming")
        assert len(modes) >= 5 and set(modes) == {VELOCITY_MODE[autopilot]}
        assert state.vel_ned_mps[0] == pytest.approx(1.5, abs=0.3)  # still flying the setpoint
        assert vehicle.setpoints_sent >= 9 * 10  # >= 10 Hz in vehicle time

        await vehicle.stop_velocity_control()
        if autopilot == "px4":
            state = await vehicle.wait_for(lambda s: s.mode != "OFFBOARD", 10, "PX4 leaving OFFBOARD")
            assert state.mode == "AUTO.LOITER"
        else:
            state = await vehicle.wait_for(lambda s: abs(s.vel_ned_mps[0]) < 0.2, 10, "GUIDED timeout stop")
            assert state.mode == "GUIDED"  # ArduCopter holds, still in GUIDED

    _flown(proc, fly)


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_altitude_given_with_the_velocity_is_reached_and_held(sim, autopilot):
    """PX4 takes it as local z (converted from AMSL through LOCAL_POSITION_NED's origin),
    ArduCopter, which cannot mix z with x/y velocity, through a vertical-speed correction."""
    proc = sim(autopilot, speedup=SPEEDUP)

    async def fly(vehicle):
        await _fly_up(vehicle)
        await vehicle.start_velocity_control()
        target_alt_m = vehicle.state.alt_m + 4.0
        vehicle.set_velocity_ned((1.0, 0.0, 0.0), alt_m=target_alt_m)
        await vehicle.wait_for(lambda s: abs(s.alt_m - target_alt_m) < 0.3, 30, "target altitude")
        t0 = vehicle.state.position_stamp_s
        state = await vehicle.wait_for(lambda s: s.position_stamp_s > t0 + 5.0 / SPEEDUP, 20, "5 s later")
        assert state.alt_m == pytest.approx(target_alt_m, abs=0.3)
        assert abs(state.vel_ned_mps[2]) < 0.2 and state.vel_ned_mps[0] == pytest.approx(1.0, abs=0.2)

    _flown(proc, fly)


def test_px4_offboard_entered_only_after_setpoints_stream(sim):
    proc = sim("px4", speedup=SPEEDUP)

    async def run():
        vehicle = await Vehicle.connect(_url(proc), speedup=SPEEDUP, timeout_s=20)
        loop = asyncio.get_running_loop()
        sent: list[tuple[float, str, object]] = []
        original_send = vehicle.link.send

        def recording_send(msg):
            sent.append((loop.time(), msg.get_type(), msg))
            return original_send(msg)

        vehicle.link.send = recording_send
        try:
            await _fly_up(vehicle)
            # the real PX4 refuses OFFBOARD without a setpoint stream, and so does the sim
            with pytest.raises(CommandRejected):
                await vehicle.set_mode("OFFBOARD")
            sent.clear()
            await vehicle.start_velocity_control()
            assert vehicle.state.mode == "OFFBOARD"
            setpoints = [t for t, kind, _ in sent if kind == "SET_POSITION_TARGET_LOCAL_NED"]
            mode_cmds = [t for t, kind, m in sent if kind == "COMMAND_LONG" and m.command == 176
                         and m.param2 == 6]
            assert setpoints and mode_cmds
            lead_wall_s = mode_cmds[0] - setpoints[0]
            assert lead_wall_s * SPEEDUP >= 1.0  # over a second of vehicle time of setpoints first
            before = [t for t in setpoints if t < mode_cmds[0]]
            assert len(before) >= 10  # well above PX4's 2 Hz
            # PX4 drifts in altitude on velocity-only setpoints: the altitude rides along in z
            masks = {m.type_mask for _, kind, m in sent if kind == "SET_POSITION_TARGET_LOCAL_NED"}
            assert all(mask & 4 == 0 for mask in masks)
            await vehicle.hold()
            assert vehicle.state.mode == "AUTO.LOITER"
        finally:
            await vehicle.close()

    asyncio.run(run())


def test_px4_arms_again_after_a_flight_that_ended_in_offboard(sim):
    """After a disarm PX4 goes back to its previous mode, and arming in OFFBOARD without a
    stream fails: takeoff goes through AUTO.LOITER first."""
    proc = sim("px4", speedup=SPEEDUP)

    async def fly(vehicle):
        await _fly_up(vehicle)
        await vehicle.start_velocity_control()
        await vehicle.land()
        await vehicle.wait_for(lambda s: not s.armed, 60, "landed and disarmed")
        await _fly_up(vehicle, 4.0)

    _flown(proc, fly)


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_hold_and_rtl(sim, autopilot):
    speedup = 10.0  # RTL climbs, returns and descends slowly: a long flight in vehicle time
    proc = sim(autopilot, speedup=speedup)

    async def fly(vehicle):
        await _fly_up(vehicle)
        await vehicle.start_velocity_control()
        vehicle.set_velocity_ned((3.0, 0.0, 0.0), alt_m=vehicle.state.alt_m)
        await vehicle.wait_for(lambda s: swarm_position_ned(s, HOME)[0] > 10.0, 30, "10 m north")
        await vehicle.hold()
        assert vehicle.state.mode == vehicle.autopilot.hold_modes[0]
        await vehicle.wait_for(lambda s: math.hypot(*s.vel_ned_mps[:2]) < 0.2, 20, "stopped")
        # a low return altitude keeps the flight short (PX4 climbs to 60 m by default)
        if autopilot == "px4":
            await vehicle.set_param("RTL_RETURN_ALT", 8.0)
        else:
            await vehicle.set_param("RTL_ALT", 800)  # cm
        await vehicle.rtl()
        state = await vehicle.wait_for(lambda s: not s.armed, 90, "home and disarmed")
        assert np.linalg.norm(swarm_position_ned(state, HOME)[:2]) < 2.0

    _flown(proc, fly, speedup=speedup)


def test_a_mode_change_from_elsewhere_ends_velocity_control(sim):
    """A ground station (another client of the vehicle) switches to LOITER: the agent stops
    streaming and does not put GUIDED back."""
    proc = sim("ardupilot", speedup=SPEEDUP)

    async def run():
        vehicle = await Vehicle.connect(_url(proc), speedup=SPEEDUP, timeout_s=20)
        gcs = MavlinkLink(_url(proc), source_system=255, source_component=190)
        await gcs.open()
        try:
            await _fly_up(vehicle)
            await vehicle.start_velocity_control()
            gcs_commands = CommandSender(gcs, lambda: (vehicle.sysid, vehicle.compid))
            await gcs_commands.long(176, (1, 5))  # DO_SET_MODE LOITER
            await vehicle.wait_for(lambda s: s.mode == "LOITER", 10, "LOITER")
            assert not vehicle.velocity_control
            sent = vehicle.setpoints_sent
            t0 = vehicle.state.position_stamp_s
            await vehicle.wait_for(lambda s: s.position_stamp_s > t0 + 4.0 / SPEEDUP, 20, "4 s")
            assert vehicle.setpoints_sent == sent and vehicle.state.mode == "LOITER"
        finally:
            await gcs.close()
            await vehicle.close()

    asyncio.run(run())


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_parameters_under_old_and_new_names(sim, autopilot):
    proc = sim(autopilot, sysid=5, speedup=SPEEDUP)

    async def fly(vehicle):
        # simvehicle's ArduCopter has the new name MAV_SYSID; old-name callers still get it
        name = "SYSID_THISMAV" if autopilot == "ardupilot" else "MAV_SYS_ID"
        assert await vehicle.read_param(name) == 5  # PX4's int32 comes bytewise
        assert await vehicle.read_param("sysid") == 5
        timeout_name = "setpoint_timeout_s"
        old = await vehicle.read_param(timeout_name)
        assert await vehicle.set_param(timeout_name, old + 0.5) == pytest.approx(old + 0.5)
        assert await vehicle.read_param(timeout_name) == pytest.approx(old + 0.5)

    _flown(proc, fly)


def test_adsb_traffic_reaches_the_agent(sim):
    proc = sim("ardupilot", speedup=SPEEDUP)

    async def run():
        vehicle = await Vehicle.connect(_url(proc), speedup=SPEEDUP, timeout_s=20)
        feed = MavlinkLink(_url(proc), source_system=200)  # a receiver feeding the autopilot
        await feed.open()
        seen = []
        vehicle.on_adsb(seen.append)
        try:
            lat, lon = int(HOME[0] * 1e7) + 900, int(HOME[1] * 1e7)
            msg = feed.mav.adsb_vehicle_encode(0x00C0FFEE, lat, lon, 0, 620_000, 18000, 800, 0,
                                               b"INTRUDER", 1, 0, 1 | 2 | 4 | 8 | 16, 7000)
            deadline = asyncio.get_running_loop().time() + 10
            while not seen and asyncio.get_running_loop().time() < deadline:
                feed.send(msg)
                await asyncio.sleep(0.1)  # re-sent like a receiver's periodic reports
            assert seen, "no ADSB_VEHICLE forwarded"
            track = vehicle.adsb_tracks[0x00C0FFEE]
            assert track.callsign == "INTRUDER"
            assert track.lat_deg == pytest.approx(HOME[0] + 9e-5, abs=1e-6)
            assert track.vel_ned_mps[0] == pytest.approx(-8.0, abs=0.1)  # heading 180: south
        finally:
            await feed.close()
            await vehicle.close()

    asyncio.run(run())


def test_reconnect_after_the_vehicle_process_restarts(sim):
    """udpout: the vehicle vanishes, state says link lost, a new vehicle process on the same
    port gets our heartbeats, answers, and streams and mode come back."""
    first = sim("ardupilot", speedup=SPEEDUP)

    async def run():
        vehicle = await Vehicle.connect(_url(first), speedup=SPEEDUP, timeout_s=20)
        try:
            await vehicle.wait_for(lambda s: s.has_position, 10, "position")
            await vehicle.wait_for(lambda s: s.ready_to_arm, 10, "GPS fix")  # GUIDED needs a position
            await vehicle.set_mode("GUIDED")
            first.stop()
            await vehicle.wait_for(lambda s: not s.link_alive, 10, "link lost")
            lost_at = vehicle.state.position_stamp_s
            second = sim("ardupilot", port=first.port, speedup=SPEEDUP)
            assert second.port == first.port
            state = await vehicle.wait_for(lambda s: s.link_alive and s.position_stamp_s > lost_at, 20,
                                           "link and streams back")
            # the new vehicle boots in STABILIZE; only the agent's restore puts it in GUIDED
            state = await vehicle.wait_for(lambda s: s.mode == "GUIDED", 20, "mode restored")
            assert state.link_alive
        finally:
            await vehicle.close()

    asyncio.run(run())


def test_udpin_link_to_a_pushing_vehicle_survives_its_restart(sim):
    """PX4's offboard-port style: we listen, the vehicle sends to us (--gcs) from wherever it
    runs; after a restart it comes from a new source port and we follow it."""
    our_port = free_udp_port()
    first = sim("px4", speedup=SPEEDUP, gcs_port=our_port)

    async def run():
        vehicle = await Vehicle.connect(f"udpin://127.0.0.1:{our_port}", speedup=SPEEDUP, timeout_s=20)
        try:
            assert vehicle.autopilot.name == "px4"
            await vehicle.wait_for(lambda s: s.has_position, 10, "position")
            assert await vehicle.read_param("sysid") == 1  # commands reach it: we answer its address
            first.stop()
            await vehicle.wait_for(lambda s: not s.link_alive, 10, "link lost")
            lost_at = vehicle.state.position_stamp_s
            sim("px4", speedup=SPEEDUP, gcs_port=our_port)
            await vehicle.wait_for(lambda s: s.link_alive and s.position_stamp_s > lost_at, 20, "back")
            assert await vehicle.read_param("sysid") == 1
            assert vehicle.link.stats().reconnects >= 1
        finally:
            await vehicle.close()

    asyncio.run(run())


KEY = bytes(range(100, 132))


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "uav.key"
    path.write_bytes(KEY)
    path.chmod(0o600)
    return path


def test_signed_vehicle_flies_with_the_right_key(sim, key_file):
    proc = sim("ardupilot", speedup=SPEEDUP, signing_key_file=key_file)

    async def run():
        vehicle = await Vehicle.connect(_url(proc), signing_key=KEY, speedup=SPEEDUP, timeout_s=20)
        try:
            await vehicle.wait_for(lambda s: s.has_position, 10, "position")  # our stream requests took
            await vehicle.arm()  # and so do our commands
            assert vehicle.link.stats().refused_signature == 0
            await vehicle.disarm()
        finally:
            await vehicle.close()

    asyncio.run(run())


def test_signed_vehicle_refuses_an_agent_without_the_key(sim, key_file):
    proc = sim("ardupilot", speedup=SPEEDUP, signing_key_file=key_file)

    async def run():
        await (await Vehicle.connect(_url(proc), signing_key=KEY, timeout_s=20)).close()  # it is up
        # a wrong key: the vehicle takes none of the agent's frames, so it never makes the
        # agent a client (only validly signed MAVLink does) and the agent hears nothing
        with pytest.raises(ConnectTimeout, match="no HEARTBEAT"):
            await Vehicle.connect(_url(proc), signing_key=bytes(32), speedup=SPEEDUP, timeout_s=2)
        # no key: the same, an unsigned sender is nobody's client
        with pytest.raises(ConnectTimeout, match="no HEARTBEAT"):
            await Vehicle.connect(_url(proc), speedup=SPEEDUP, timeout_s=2)
        # and the keyed agent still flies it
        vehicle = await Vehicle.connect(_url(proc), signing_key=KEY, speedup=SPEEDUP, timeout_s=20)
        await vehicle.close()

    asyncio.run(run())


def test_agent_requiring_signing_refuses_an_unsigned_vehicle(sim):
    proc = sim("ardupilot", speedup=SPEEDUP)

    async def run():
        await (await Vehicle.connect(_url(proc), timeout_s=20)).close()  # it is up
        with pytest.raises(ConnectTimeout, match="signature"):
            await Vehicle.connect(_url(proc), signing_key=KEY, speedup=SPEEDUP, timeout_s=2)

    asyncio.run(run())
