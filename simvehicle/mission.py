"""Mission items and the stored missions of one vehicle (mission, fence and rally lists).

Items are kept in MISSION_ITEM_INT form: for global frames x and y are degrees * 1e7.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})  # GLOBAL(_INT), RELATIVE_ALT(_INT), TERRAIN(_INT)
RELATIVE_FRAMES = frozenset({3, 6, 10, 11})        # terrain is flat here: terrain = relative
FRAME_MISSION = 2
ACCEPTED_FRAMES = GLOBAL_FRAMES | {FRAME_MISSION}

MISSION_TYPES = (mavlink2.MAV_MISSION_TYPE_MISSION, mavlink2.MAV_MISSION_TYPE_FENCE,
                 mavlink2.MAV_MISSION_TYPE_RALLY)
MAX_ITEMS = 700  # like a 4 KB-storage ArduPilot board; an upload beyond this gets NO_SPACE

NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TURNS = 18
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
CONDITION_DELAY = 112
DO_JUMP = 177
DO_CHANGE_SPEED = 178
DO_SET_HOME = 179
DO_SET_ROI = 201
NAV_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME,
                          NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF})
FENCE_COMMANDS = frozenset({5000, 5001, 5002, 5003, 5004})
RALLY_COMMANDS = frozenset({5100})
KNOWN_COMMANDS = {
    mavlink2.MAV_MISSION_TYPE_MISSION: NAV_COMMANDS | {CONDITION_DELAY, DO_JUMP, DO_CHANGE_SPEED,
                                                       DO_SET_HOME, DO_SET_ROI},
    mavlink2.MAV_MISSION_TYPE_FENCE: FENCE_COMMANDS,
    mavlink2.MAV_MISSION_TYPE_RALLY: RALLY_COMMANDS,
}


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0

    @property
    def is_global(self) -> bool:
        return self.frame in GLOBAL_FRAMES

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    def with_seq(self, seq: int) -> "MissionItem":
        return replace(self, seq=seq)


def item_from_int(msg) -> MissionItem:
    """A MissionItem from a MISSION_ITEM_INT message."""
    return MissionItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                       int(msg.autocontinue), float(msg.param1), float(msg.param2),
                       float(msg.param3), float(msg.param4), int(msg.x), int(msg.y),
                       float(msg.z), int(getattr(msg, "mission_type", 0)))


def _scaled_int(value: float, scale: float) -> int:
    # Out-of-range or NaN coordinates become INT32_MAX, which validate() then refuses.
    v = float(value) * scale
    return int(round(v)) if math.isfinite(v) and abs(v) < 2**31 - 1 else 2**31 - 1


def item_from_float(msg) -> MissionItem:
    """A MissionItem from the deprecated MISSION_ITEM (degrees as floats for global frames)."""
    scale = 1e7 if int(msg.frame) in GLOBAL_FRAMES else 1.0
    return MissionItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                       int(msg.autocontinue), float(msg.param1), float(msg.param2),
                       float(msg.param3), float(msg.param4), _scaled_int(msg.x, scale),
                       _scaled_int(msg.y, scale), float(msg.z), int(getattr(msg, "mission_type", 0)))


def float_xy(item: MissionItem) -> tuple[float, float]:
    """x and y as MISSION_ITEM carries them (degrees for global frames)."""
    scale = 1e-7 if item.is_global else 1.0
    return item.x * scale, item.y * scale


def validate(item: MissionItem) -> int:
    """MAV_MISSION_RESULT for one uploaded item: ACCEPTED or the reason it is refused."""
    if item.command not in KNOWN_COMMANDS.get(item.mission_type, ()):
        return mavlink2.MAV_MISSION_UNSUPPORTED
    if item.frame not in ACCEPTED_FRAMES:
        return mavlink2.MAV_MISSION_UNSUPPORTED_FRAME
    for i, p in enumerate((item.param1, item.param2, item.param3, item.param4)):
        if math.isinf(p):
            return mavlink2.MAV_MISSION_INVALID_PARAM1 + i
    if item.is_global and not (item.x == 0 and item.y == 0):
        if abs(item.x) > 900_000_000:
            return mavlink2.MAV_MISSION_INVALID_PARAM5_X
        if abs(item.y) > 1_800_000_000:
            return mavlink2.MAV_MISSION_INVALID_PARAM6_Y
    if item.is_global and not math.isfinite(item.z):
        return mavlink2.MAV_MISSION_INVALID_PARAM7
    return mavlink2.MAV_MISSION_ACCEPTED


class MissionStore:
    """The vehicle's stored lists, one per mission type, each replaced whole on upload."""

    def __init__(self) -> None:
        self._lists: dict[int, tuple[MissionItem, ...]] = {t: () for t in MISSION_TYPES}

    def items(self, mission_type: int = 0) -> tuple[MissionItem, ...]:
        return self._lists.get(mission_type, ())

    def replace(self, mission_type: int, items: list[MissionItem]) -> None:
        self._lists[mission_type] = tuple(it.with_seq(i) for i, it in enumerate(items))

    def clear(self, mission_type: int) -> None:
        if mission_type == mavlink2.MAV_MISSION_TYPE_ALL:
            for t in MISSION_TYPES:
                self._lists[t] = ()
        else:
            self._lists[mission_type] = ()
