"""Mission files: loading, validation, and the per-vehicle offset copies of the centre's route.

A mission file holds the route of the formation centre. Two formats are read, each through
the library that already parses it:

- QGC WPL 110 (``.waypoints``, ``.txt``): pymavlink's ``mavwp.MAVWPLoader``, fed one line at
  a time so that an error names its line (the loader itself reports neither line nor field).
- QGroundControl ``.plan`` (JSON): MAVSDK's ``MissionRaw.import_qgroundcontrol_mission_from
  _string``, which also expands complex items (surveys, corridor scans) into their waypoints.
  MAVSDK turns a non-numeric latitude into 0 and NaN into INT32_MIN without complaint and names
  no item when it fails, so every item is checked here first, by its index in the file.

Both loaders agree with ArduPilot that the first item is home; it is kept apart from the
items (``Mission.home``), which are what the vehicle flies. Everything a file says is checked
(known MAV_CMD, supported frame, finite numbers, latitude/longitude/altitude in range) before
anything is sent to any vehicle.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from agent.maths.geodesy import global_to_ned, ned_to_global
from agent.vehicle.mission import (
    FRAME_ALIASES, FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_MISSION, MissionItem, has_location, home_item,
)
from groundstation.errors import GroundStationError

_TERRAIN_FRAMES = {10, 11}
SUPPORTED_FRAMES = (FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_RELATIVE_ALT)

MAV_CMD_DO_CHANGE_SPEED = 178

# Altitudes beyond these are typing mistakes, not flight plans.
MIN_ALT_M = -500.0
MAX_ALT_M = 10000.0
MAX_ITEMS = 10000


class MissionFileError(GroundStationError, ValueError):
    """A mission file that is malformed, empty or out of range; the message names the place."""


@dataclass(frozen=True)
class Mission:
    """A validated mission: the items to fly and, if the file gave one, its home position."""

    items: tuple[MissionItem, ...]
    home: tuple[float, float, float] | None = None  # lat_deg, lon_deg, alt_m AMSL
    source: str = ""

    def __len__(self) -> int:
        return len(self.items)


# ---------------------------------------------------------------------------------------
# loading


def load_mission(path: str | Path) -> Mission:
    """Read and validate a ``.plan`` or QGC WPL 110 file; raise :class:`MissionFileError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{path}: cannot read mission file: {exc}") from exc
    return parse_mission(text, source=str(path))


def parse_mission(text: str, source: str = "<string>") -> Mission:
    """Parse mission text, telling the format by its content (JSON or a "QGC WPL" header)."""
    stripped = text.lstrip()
    if not stripped:
        raise MissionFileError(f"{source}: the file is empty")
    if stripped.startswith("{"):
        mission = _parse_plan(text, source)
    elif stripped.startswith("QGC WPL"):
        mission = _parse_wpl(text, source)
    else:
        first = stripped.splitlines()[0][:60]
        raise MissionFileError(
            f"{source}: line 1: not a mission file (expected a QGroundControl .plan JSON "
            f"object or a 'QGC WPL 110' header, found {first!r})"
        )
    if not mission.items:
        raise MissionFileError(f"{source}: the mission has no items after home")
    if not any(item.has_position for item in mission.items):
        raise MissionFileError(f"{source}: the mission has no item with a position to fly to")
    return mission


def _parse_wpl(text: str, source: str) -> Mission:
    from pymavlink import mavwp

    lines = text.splitlines()
    header = lines[0].strip()
    if header != "QGC WPL 110":
        raise MissionFileError(f"{source}: line 1: unsupported format {header!r} (need QGC WPL 110)")
    loader = mavwp.MAVWPLoader()
    wheres: list[str] = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.startswith("#"):
            continue
        before = loader.count()
        try:
            # the loader's own per-line reader, one line at a time, so a failure has a line
            loader._read_waypoints_v110([line])
        except (mavwp.MAVWPError, ValueError) as exc:
            raise MissionFileError(
                f"{source}: line {number}: {exc} (need 12 tab-separated fields: INDEX CURRENT "
                f"FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE)"
            ) from exc
        if int(line.split()[0]) != before:
            raise MissionFileError(
                f"{source}: line {number}: index {line.split()[0]} out of sequence (expected {before})"
            )
        wheres.append(f"line {number}")
        if loader.count() > MAX_ITEMS:
            raise MissionFileError(f"{source}: more than {MAX_ITEMS} items")
    if loader.count() == 0:
        raise MissionFileError(f"{source}: no waypoint lines after the header")
    items = []
    for i in range(loader.count()):
        w = loader.wp(i)
        items.append(
            _checked_item(
                frame=w.frame, command=w.command, params=(w.param1, w.param2, w.param3, w.param4),
                lat=w.x, lon=w.y, alt=w.z, autocontinue=w.autocontinue,
                where=f"{source}: {wheres[i]}",
            )
        )
    return Mission(items=tuple(items[1:]), home=_home_of(items[0]), source=source)


def _home_of(item: MissionItem) -> tuple[float, float, float] | None:
    if item.x == 0 and item.y == 0:
        return None
    return (item.lat_deg, item.lon_deg, float(item.z))


def _parse_plan(text: str, source: str) -> Mission:
    try:
        plan = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionFileError(
            f"{source}: line {exc.lineno} column {exc.colno}: invalid JSON: {exc.msg}"
        ) from exc
    mission = plan.get("mission") if isinstance(plan, dict) else None
    if not isinstance(plan, dict) or plan.get("fileType") != "Plan" or not isinstance(mission, dict):
        raise MissionFileError(f"{source}: not a QGroundControl plan (need fileType 'Plan' and a 'mission' object)")
    raw_items = mission.get("items")
    if not isinstance(raw_items, list) or not raw_items:
        raise MissionFileError(f"{source}: mission.items is missing or empty")
    if len(raw_items) > MAX_ITEMS:
        raise MissionFileError(f"{source}: more than {MAX_ITEMS} items")
    for index, raw in enumerate(raw_items):
        _check_plan_item(raw, f"{source}: mission item {index}")
    home = mission.get("plannedHomePosition")
    if not (isinstance(home, list) and len(home) == 3 and all(_is_number(v) for v in home)):
        raise MissionFileError(f"{source}: mission.plannedHomePosition must be [lat, lon, alt]")
    check_position(home[0], home[1], home[2], f"{source}: plannedHomePosition")

    imported = _mavsdk_import_plan(text, source)
    # MAVSDK puts the planned home first (the ArduPilot layout, which the helper asks for);
    # without complex items the rest map one to one onto the file's items
    simple = all(raw.get("type") == "SimpleItem" for raw in raw_items)
    items = tuple(
        _checked_item(
            frame=it.frame, command=it.command,
            params=(it.param1, it.param2, it.param3, it.param4),
            lat=it.x / 1e7 if it.frame != FRAME_MISSION else it.x, lon=it.y / 1e7 if it.frame != FRAME_MISSION else it.y,
            alt=it.z, autocontinue=it.autocontinue,
            where=f"{source}: mission item {n - 1}" if simple else f"{source}: generated item {n}",
        )
        for n, it in enumerate(imported[1:], start=1)
    )
    return Mission(items=items, home=(float(home[0]), float(home[1]), float(home[2])), source=source)


def _check_plan_item(raw: object, where: str) -> None:
    """The checks MAVSDK's importer skips, on one entry of mission.items (by file index)."""
    if not isinstance(raw, dict):
        raise MissionFileError(f"{where}: not a JSON object")
    kind = raw.get("type")
    if kind == "ComplexItem":
        transect = raw.get("TransectStyleComplexItem")
        inner = transect.get("Items") if isinstance(transect, dict) else None
        if not isinstance(inner, list) or not inner:
            raise MissionFileError(f"{where}: complex item without TransectStyleComplexItem.Items")
        for k, sub in enumerate(inner):
            _check_plan_item(sub, f"{where} (sub-item {k})")
        return
    if kind != "SimpleItem":
        raise MissionFileError(f"{where}: unknown item type {kind!r} (need SimpleItem or ComplexItem)")
    for name in ("command", "frame", "params"):
        if name not in raw:
            raise MissionFileError(f"{where}: missing field {name!r}")
    params = raw["params"]
    if not isinstance(params, list) or len(params) != 7:
        raise MissionFileError(f"{where}: params must be a list of 7 values")
    for k, value in enumerate(params):
        if value is not None and not _is_number(value):
            raise MissionFileError(f"{where}: params[{k}] is {value!r}, not a number")
    if not (isinstance(raw["command"], int) and isinstance(raw["frame"], int)):
        raise MissionFileError(f"{where}: command and frame must be integers")
    if any(params[k] is None for k in (4, 5, 6)):
        raise MissionFileError(f"{where}: latitude, longitude and altitude (params[4:7]) must be numbers, not null")
    lat, lon, alt = params[4], params[5], params[6]
    _checked_item(
        frame=raw["frame"], command=raw["command"],
        params=tuple(math.nan if v is None else v for v in params[:4]),
        lat=lat, lon=lon, alt=alt, autocontinue=1, where=where,
    )


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


_IMPORT_LOCK = threading.Lock()
IMPORTER_START_TIMEOUT_S = 30.0


def _mavsdk_import_plan(text: str, source: str) -> list:
    """MAVSDK's QGC importer, run on a throw-away System.

    MAVSDK 4's Python binding reaches the importer only through a plugin of a connected
    System, so this opens a ``raw://`` connection and feeds it one ArduCopter HEARTBEAT: the
    importer then emits the ArduPilot layout (planned home as item 0) whatever the vehicles
    are. MAVSDK reports parse problems only in its log, so those lines go into the error.
    """
    import mavsdk
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw, MissionRawError
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    log: list[str] = []

    def keep(level, message, _file, _line) -> bool:
        if level >= mavsdk.LogLevel.ERROR and "Sending message failed" not in message:
            log.append(message)
        return True  # MAVSDK's own printing would interleave with ours

    with _IMPORT_LOCK:
        mavsdk.log_subscribe(keep)
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection("raw://")
            found = threading.Event()
            sdk.subscribe_on_new_system(lambda _user_data: found.set())
            mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
            heartbeat = mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0, 3
            )
            sdk.pass_received_raw_bytes(heartbeat.pack(mav))
            # the heartbeat is handled on MAVSDK's own thread; a loaded machine can take a while
            if not found.wait(IMPORTER_START_TIMEOUT_S) and sdk.system_count() == 0:
                raise GroundStationError(f"{source}: MAVSDK did not start its importer within "
                                       f"{IMPORTER_START_TIMEOUT_S:g} s")
            plugin = MissionRaw(sdk.get_systems()[0])
            try:
                return list(plugin.import_qgroundcontrol_mission_from_string(text).mission_items)
            except MissionRawError as exc:
                detail = "; ".join(log) or exc.result.name
                raise MissionFileError(f"{source}: MAVSDK cannot import the plan: {detail}") from exc
        finally:
            sdk.destroy()
            mavsdk.log_unsubscribe()


# ---------------------------------------------------------------------------------------
# validation


def _cmd_enum():
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    return mavlink2.enums["MAV_CMD"]


def _checked_item(*, frame, command, params, lat, lon, alt, autocontinue, where) -> MissionItem:
    commands = _cmd_enum()
    if command not in commands or commands[command].name.endswith("ENUM_END"):
        raise MissionFileError(f"{where}: unknown command {command} (not a MAV_CMD)")
    name = commands[command].name
    frame = FRAME_ALIASES.get(frame, frame)
    if frame in _TERRAIN_FRAMES:
        raise MissionFileError(f"{where}: {name}: terrain-relative altitude (frame {frame}) cannot be offset for a formation; use relative or AMSL altitude")
    if frame not in SUPPORTED_FRAMES:
        raise MissionFileError(f"{where}: {name}: frame {frame} not supported (use 0 AMSL, 3 relative to home, or 2 for commands without a position)")
    for k, value in enumerate(params, start=1):
        if math.isinf(value):
            raise MissionFileError(f"{where}: {name}: param{k} is infinite")
    if has_location(command):
        if frame == FRAME_MISSION:
            raise MissionFileError(f"{where}: {name} has a position but frame 2 (MISSION) has none")
        check_position(lat, lon, alt, f"{where}: {name}")
        x, y = int(round(lat * 1e7)), int(round(lon * 1e7))
    else:
        for label, value in (("x", lat), ("y", lon), ("z", alt)):
            if not math.isfinite(value):
                raise MissionFileError(f"{where}: {name}: {label} is not a finite number")
        # a command without a location keeps its x/y as plain integers (e.g. a jump count)
        x, y = (int(round(lat)), int(round(lon))) if frame == FRAME_MISSION else (int(round(lat * 1e7)), int(round(lon * 1e7)))
    return MissionItem(
        frame=frame, command=command,
        param1=float(params[0]), param2=float(params[1]), param3=float(params[2]), param4=float(params[3]),
        x=x, y=y, z=float(alt), autocontinue=int(bool(autocontinue)), where=where,
    )


def check_position(lat, lon, alt, where: str) -> None:
    for label, value in (("latitude", lat), ("longitude", lon), ("altitude", alt)):
        if not math.isfinite(value):
            raise MissionFileError(f"{where}: {label} is not a finite number ({value})")
    if not -90.0 <= lat <= 90.0:
        raise MissionFileError(f"{where}: latitude {lat} out of range [-90, 90]")
    if not -180.0 <= lon <= 180.0:
        raise MissionFileError(f"{where}: longitude {lon} out of range [-180, 180]")
    if not MIN_ALT_M <= alt <= MAX_ALT_M:
        raise MissionFileError(f"{where}: altitude {alt} m out of range [{MIN_ALT_M:g}, {MAX_ALT_M:g}]")


# ---------------------------------------------------------------------------------------
# the swarm frame


def _alt_to_down(item: MissionItem, origin) -> float:
    # Relative altitude is above each vehicle's home; the swarm takes off around its origin,
    # so home altitude is taken as the origin's.
    return -item.z if item.frame == FRAME_GLOBAL_RELATIVE_ALT else float(origin[2]) - item.z


def route_ned(mission: Mission, origin) -> np.ndarray:
    """(K, 3) NED metres about ``origin`` of the items that have a position, in order."""
    located = [it for it in mission.items if it.has_position]
    lat = np.array([it.lat_deg for it in located])
    lon = np.array([it.lon_deg for it in located])
    ned = global_to_ned(lat, lon, 0.0, origin)
    ned[:, 2] = [_alt_to_down(it, origin) for it in located]
    return ned


def mission_speed_mps(mission: Mission) -> float | None:
    """The ground speed of the first DO_CHANGE_SPEED with a positive speed, if any."""
    for it in mission.items:
        if it.command == MAV_CMD_DO_CHANGE_SPEED and math.isfinite(it.param2) and it.param2 > 0:
            return float(it.param2)
    return None


def offset_copy(mission: Mission, offset_ned_m, origin) -> Mission:
    """The mission of one vehicle: every position shifted by its formation offset.

    ``offset_ned_m`` is (2,) north-east or (3,) north-east-down metres from the formation
    centre; each located item moves by it in the swarm frame about ``origin``. Items without
    a position (and 0, 0 "here" positions) are kept as they are.
    """
    offset = np.zeros(3)
    given = np.asarray(offset_ned_m, dtype=float).ravel()
    if given.size not in (2, 3) or not np.all(np.isfinite(given)):
        raise MissionFileError(f"formation offset must be 2 or 3 finite numbers, got {offset_ned_m!r}")
    offset[: given.size] = given
    items = []
    for it in mission.items:
        if not it.has_position:
            items.append(it)
            continue
        ned = global_to_ned(it.lat_deg, it.lon_deg, 0.0, origin) + offset
        lat, lon, _ = ned_to_global(ned, origin)
        items.append(replace(it, x=int(round(float(lat) * 1e7)), y=int(round(float(lon) * 1e7)), z=float(it.z - offset[2])))
    return replace(mission, items=tuple(items))


def format_wpl(items: list[MissionItem], home: tuple[float, float, float] | None = None) -> str:
    """QGC WPL 110 text (home on line 0) that :func:`parse_mission` reads back to equal items."""

    def num(v: float) -> str:
        return repr(float(v))

    def row(seq: int, it: MissionItem) -> str:
        if it.frame == FRAME_MISSION:
            x, y = str(it.x), str(it.y)
        else:
            x, y = f"{it.x / 1e7:.8f}", f"{it.y / 1e7:.8f}"
        fields = [str(seq), "1" if seq == 0 else "0", str(it.frame), str(it.command),
                  num(it.param1), num(it.param2), num(it.param3), num(it.param4), x, y, num(it.z), str(it.autocontinue)]
        return "\t".join(fields)

    lines = ["QGC WPL 110", row(0, home_item(home))] + [row(n, it) for n, it in enumerate(items, start=1)]
    return "\n".join(lines) + "\n"


def route_setting(mission: Mission, origin, speed_mps: float):
    """The bus setting that gives the agents the formation centre's route (NED about origin)."""
    from agent.bus.payloads import PayloadError, RouteSetting

    try:
        return RouteSetting(waypoints_ned_m=tuple(tuple(float(v) for v in row) for row in route_ned(mission, origin)),
                            speed_mps=float(speed_mps))
    except PayloadError as exc:
        raise MissionFileError(f"{mission.source}: the route cannot go on the bus: {exc}") from exc
