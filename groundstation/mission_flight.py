"""Starting, pausing and clearing the mission on one vehicle, the way each autopilot wants it.

- start: MAV_CMD_MISSION_START. ArduCopter switches itself to AUTO on it; PX4 to AUTO.MISSION.
- pause: ArduCopter (4.1 on) pauses in AUTO with MAV_CMD_DO_PAUSE_CONTINUE(0); where that is
  refused, and on PX4, which has no pause inside a mission, the vehicle is switched to its
  hold mode (LOITER, else BRAKE; PX4 AUTO.LOITER), as QGC does. ``mission start`` resumes.
- clear: MISSION_CLEAR_ALL, then a download to see that nothing is left (``verified_clear``).
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Awaitable, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.vehicle.autopilots import autopilot_for
from groundstation.errors import GroundStationError
from agent.vehicle.mission import verified_clear
from groundstation.vehicle_link import CommandRefused, VehicleLink, VehicleLinkError

READY_WAIT_S = 15.0
READY_POLL_S = 0.5


async def _until_ready(link: VehicleLink, command: int, *params: float) -> None:
    """A command that a vehicle still getting ready (no GPS fix yet) refuses as TEMPORARILY
    REJECTED is tried again, for a while, as an operator would."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + READY_WAIT_S
    while True:
        try:
            await link.command(command, *params)
            return
        except CommandRefused as exc:
            if exc.result != mavlink2.MAV_RESULT_TEMPORARILY_REJECTED or loop.time() > deadline:
                raise
        await asyncio.sleep(READY_POLL_S)


async def start(link: VehicleLink) -> str:
    await _until_ready(link, mavlink2.MAV_CMD_MISSION_START, 0, 0)
    if link.is_ardupilot:
        # a mission paused in AUTO stays paused through MISSION_START: continue it
        with contextlib.suppress(VehicleLinkError):
            await link.command(mavlink2.MAV_CMD_DO_PAUSE_CONTINUE, 1)
    return "mission started"


async def pause(link: VehicleLink) -> str:
    if link.is_ardupilot:
        try:
            await link.command(mavlink2.MAV_CMD_DO_PAUSE_CONTINUE, 0)
            return "mission paused"
        except VehicleLinkError:
            pass  # older firmware, or not in AUTO: hold instead
    autopilot = autopilot_for(link.autopilot or 0)
    refused = []
    for mode in autopilot.hold_modes:
        try:
            await _until_ready(link, mavlink2.MAV_CMD_DO_SET_MODE, *autopilot.do_set_mode_params(mode))
            return f"holding in {mode}"
        except VehicleLinkError as exc:
            refused.append(str(exc))
    raise GroundStationError("cannot pause: " + "; ".join(refused))


async def clear_mission(link: VehicleLink) -> str:
    await verified_clear(link)
    return "mission cleared"


ACTIONS: dict[str, Callable[[VehicleLink], Awaitable[str]]] = {
    "start": start,
    "pause": pause,
    "clear": clear_mission,
}
