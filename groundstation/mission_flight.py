"""Starting, pausing and clearing the mission on one vehicle, the way each autopilot wants it.

- start: MAV_CMD_MISSION_START. ArduCopter switches itself to AUTO on it; PX4 to AUTO.MISSION.
- pause: ArduCopter pauses in AUTO with MAV_CMD_DO_PAUSE_CONTINUE(0); PX4 has no pause
  inside a mission, so it is switched to AUTO.LOITER (hold), which is what QGC does.
- clear: MISSION_CLEAR_ALL, then a download to see that nothing is left.
"""

from __future__ import annotations

from typing import Awaitable, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.errors import GroundStationError
from groundstation.mission_protocol import clear, download, flown_items
from groundstation.vehicle_link import VehicleLink

PX4_MAIN_AUTO = 4
PX4_SUB_LOITER = 3


async def start(link: VehicleLink) -> str:
    await link.command(mavlink2.MAV_CMD_MISSION_START, 0, 0)
    return "mission started"


async def pause(link: VehicleLink) -> str:
    if link.is_ardupilot:
        await link.command(mavlink2.MAV_CMD_DO_PAUSE_CONTINUE, 0)
    else:
        await link.command(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        PX4_MAIN_AUTO, PX4_SUB_LOITER)
    return "mission paused (holding)"


async def clear_mission(link: VehicleLink) -> str:
    await clear(link)
    left = flown_items(await download(link), link.is_ardupilot)
    if left:
        raise GroundStationError(f"vehicle still holds {len(left)} item(s) after MISSION_CLEAR_ALL")
    return "mission cleared"


ACTIONS: dict[str, Callable[[VehicleLink], Awaitable[str]]] = {
    "start": start,
    "pause": pause,
    "clear": clear_mission,
}
