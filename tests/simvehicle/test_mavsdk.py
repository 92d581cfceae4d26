"""Real MAVSDK 4.x clients flying a real ``simvehicle`` process, for both autopilot flavours."""

from __future__ import annotations

import asyncio
import math

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from agent.maths.geodesy import global_to_ned, ned_to_global
from tests.simvehicle.helpers import SimProcess

HOME = (47.397742, 8.545594, 488.0)
STEP_TIMEOUT_S = 60.0
pytestmark = pytest.mark.timeout(180)


async def _connect(port: int, autopilot: str):
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
    system = await sdk.first_autopilot(timeout_s=20.0)
    assert system is not None, "MAVSDK did not discover the vehicle"
    telemetry = TelemetryAsync(system)
    if autopilot == "ardupilot":
        # ArduCopter streams nothing until asked, as MAVSDK users of real ArduPilot know.
        for set_rate in (telemetry.set_rate_position, telemetry.set_rate_gps_info,
                         telemetry.set_rate_battery, telemetry.set_rate_health,
                         telemetry.set_rate_landed_state, telemetry.set_rate_in_air):
            await set_rate(5.0)
    return sdk, system, telemetry


async def _first(aiter, cond, timeout_s: float = STEP_TIMEOUT_S):
    async def scan():
        async for item in aiter:
            if cond(item):
                return item
    return await asyncio.wait_for(scan(), timeout_s)


async def _ready(telemetry: TelemetryAsync) -> None:
    await _first(telemetry.subscribe_health(),
                 lambda h: h.is_global_position_ok and h.is_home_position_ok)


def _north_east(position) -> tuple[float, float]:
    ned = global_to_ned(position.latitude_deg, position.longitude_deg, position.absolute_altitude_m, HOME)
    return float(ned[0]), float(ned[1])


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_arm_takeoff_offboard_velocity_and_land(autopilot):
    async def fly(port):
        sdk, system, telemetry = await _connect(port, autopilot)
        try:
            action, offboard = ActionAsync(system), OffboardAsync(system)
            await _ready(telemetry)
            await action.set_takeoff_altitude(8.0)
            await action.arm()
            await _first(telemetry.subscribe_armed(), bool)
            await action.takeoff()
            top = await _first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 7.5)
            assert top.relative_altitude_m < 8.6, "overshot the takeoff altitude"
            if autopilot == "ardupilot":
                # GUIDED takes setpoints only once the takeoff has finished.
                await _first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 7.8)
            start_n, start_e = _north_east(top)
            await offboard.set_velocity_ned(VelocityNedYaw(3.0, 0.0, 0.0, 0.0))
            await offboard.start()
            moved = await _first(telemetry.subscribe_position(),
                                 lambda p: _north_east(p)[0] - start_n > 15.0)
            north, east = _north_east(moved)
            assert abs(east - start_e) < 1.0, "flew sideways under a northward setpoint"
            assert 6.5 < moved.relative_altitude_m < 9.5, "lost altitude under a level setpoint"
            await offboard.stop()
            await action.land()
            await _first(telemetry.subscribe_armed(), lambda armed: not armed)
            landed = await telemetry.position()
            assert landed.relative_altitude_m < 0.3
            assert _north_east(landed)[0] - start_n > 15.0, "landed somewhere it never flew"
        finally:
            await sdk.destroy() if asyncio.iscoroutinefunction(sdk.destroy) else sdk.destroy()

    with SimProcess("--autopilot", autopilot, "--home", ",".join(map(str, HOME)), "--speedup", "2") as sim:
        asyncio.run(asyncio.wait_for(fly(sim.port), 150))
        assert sim.alive()


def _mission(autopilot: str) -> list[MissionItem]:
    """Takeoff to 10 m, two waypoints 30 m apart, a speed change, land at the second."""
    wp1 = ned_to_global([30.0, 0.0, 0.0], HOME)
    wp2 = ned_to_global([30.0, 30.0, 0.0], HOME)
    rel = 6  # MAV_FRAME_GLOBAL_RELATIVE_ALT_INT

    def item(command, frame, lat=0.0, lon=0.0, alt=0.0, p1=0.0, p2=0.0):
        return dict(frame=frame, command=command, current=0, autocontinue=1, param1=p1, param2=p2,
                    param3=0.0, param4=math.nan if command == 16 else 0.0,
                    x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=alt, mission_type=0)

    items = [item(22, rel, alt=10.0),
             item(16, rel, float(wp1[0]), float(wp1[1]), 10.0),
             item(178, 2, p1=1.0, p2=4.0),
             item(16, rel, float(wp2[0]), float(wp2[1]), 10.0),
             item(21, rel, float(wp2[0]), float(wp2[1]), 0.0)]
    if autopilot == "ardupilot":
        items.insert(0, item(16, 0, HOME[0], HOME[1], HOME[2]))  # ArduPilot's item 0 is home
    items[0]["current"] = 1  # MAVSDK wants exactly one current item
    return [MissionItem(seq=i, **it) for i, it in enumerate(items)]


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_mission_upload_download_and_flown_in_auto_to_its_end(autopilot):
    async def fly(port):
        sdk, system, telemetry = await _connect(port, autopilot)
        try:
            action, mission = ActionAsync(system), MissionRawAsync(system)
            await _ready(telemetry)
            items = _mission(autopilot)
            await mission.upload_mission(items)
            back = await mission.download_mission()
            assert [(i.seq, i.command, i.frame, i.x, i.y) for i in back][1:] == \
                   [(i.seq, i.command, i.frame, i.x, i.y) for i in items][1:]
            assert abs(back[0].x - items[0].x) <= 1 and back[0].command == items[0].command
            await action.arm()  # ArduCopter: in STABILIZE, its boot mode (AUTO is not armable)
            await mission.start_mission()
            total = len(items)
            await _first(mission.subscribe_mission_progress(), lambda p: p.current >= total - 2,
                         timeout_s=120.0)
            await _first(telemetry.subscribe_armed(), lambda armed: not armed, timeout_s=120.0)
            end = await telemetry.position()
            north, east = _north_east(end)
            assert abs(north - 30.0) < 1.5 and abs(east - 30.0) < 1.5, (north, east)
            assert end.relative_altitude_m < 0.3
        finally:
            await sdk.destroy() if asyncio.iscoroutinefunction(sdk.destroy) else sdk.destroy()

    with SimProcess("--autopilot", autopilot, "--home", ",".join(map(str, HOME)), "--speedup", "10") as sim:
        asyncio.run(asyncio.wait_for(fly(sim.port), 170))
        assert sim.alive()
