"""The swarm bus key space: every Zenoh key string of the project is built and parsed here.

::

    swarm/<swarm>/uav/<id>/state     UavState, every control period       (agent <id>)
    swarm/<swarm>/uav/<id>/stats     UavStats, 1 Hz                        (agent <id>)
    swarm/<swarm>/uav/<id>           liveliness token: presence            (agent <id>)
    swarm/<swarm>/uav/<id>/mission   queryable: MissionRequest -> MissionReply (agent <id> answers)
    swarm/<swarm>/cmd/<kind>         a setting of that kind                (ground station)
    swarm/<swarm>/intruder/<name>    IntruderTrack; a delete clears it     (ground station, sensors)
    swarm/<swarm>/region/<cell>/<id> liveliness token: the cell UAV <id> is in (agent <id>)

A region cell is a ``REGION_CELL_M`` square of the swarm frame's north-east plane (every
altitude), named ``<i>_<j>`` for north in [i, i+1) x REGION_CELL_M and east in [j, j+1) x
REGION_CELL_M. An agent moves its token as its UAV crosses cells, so that a process can
subscribe to the states of the UAVs near its own by id (agent.interest) instead of to all.

Names (swarm, intruder, sender) are one Zenoh chunk of letters, digits, ``_`` and ``-`` so
that no user input can smuggle a wildcard or an extra level into a key. UAV ids are MAVLink
system ids of vehicles, 1..254 (255 is conventionally a ground station).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from agent.errors import AgentError

ROOT = "swarm"
DEFAULT_SWARM = "default"
MIN_UAV_ID = 1
MAX_UAV_ID = 254
MAX_NAME_LEN = 64

SETTING_KINDS: tuple[str, ...] = (
    "origin",
    "formation",
    "topology",
    "gains",
    "avoidance",
    "links",
    "route",
    "flight",
)

#: Side of a region cell (m). Any value is correct (a subscriber takes every cell within its
#: reach); 25 m is about a sensing radius, so a UAV's reach spans a few cells.
REGION_CELL_M = 25.0
#: Cells farther than this from the origin (about 25,000 km) are not in the key space.
MAX_CELL_INDEX = 1_000_000

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")


class BusKeyError(AgentError, ValueError):
    """A swarm name, UAV id, setting kind or key that is not part of the key space."""


def check_name(name: str, what: str = "name") -> str:
    """``name`` if it is a valid swarm / intruder / sender name, else BusKeyError."""
    if not isinstance(name, str) or len(name) > MAX_NAME_LEN or not _NAME_RE.fullmatch(name):
        raise BusKeyError(
            f"invalid {what} {name!r}: use 1-{MAX_NAME_LEN} letters, digits, '_' or '-', "
            "starting with a letter or digit"
        )
    return name


def check_uav_id(uav_id: int) -> int:
    """``uav_id`` if it is an int in 1..254, else BusKeyError."""
    if isinstance(uav_id, bool) or not isinstance(uav_id, int) or not (
        MIN_UAV_ID <= uav_id <= MAX_UAV_ID
    ):
        raise BusKeyError(f"invalid UAV id {uav_id!r}: must be an integer {MIN_UAV_ID}..{MAX_UAV_ID}")
    return uav_id


def check_kind(kind: str) -> str:
    if kind not in SETTING_KINDS:
        raise BusKeyError(f"unknown setting kind {kind!r}; known: {', '.join(SETTING_KINDS)}")
    return kind


def _swarm(swarm: str) -> str:
    return f"{ROOT}/{check_name(swarm, 'swarm name')}"


# --- builders of concrete keys ---------------------------------------------------------


def state_key(swarm: str, uav_id: int) -> str:
    return f"{_swarm(swarm)}/uav/{check_uav_id(uav_id)}/state"


def stats_key(swarm: str, uav_id: int) -> str:
    return f"{_swarm(swarm)}/uav/{check_uav_id(uav_id)}/stats"


def mission_key(swarm: str, uav_id: int) -> str:
    """The queryable through which agent ``uav_id`` carries missions to its vehicle."""
    return f"{_swarm(swarm)}/uav/{check_uav_id(uav_id)}/mission"


def presence_key(swarm: str, uav_id: int) -> str:
    return f"{_swarm(swarm)}/uav/{check_uav_id(uav_id)}"


def region_key(swarm: str, cell: tuple[int, int], uav_id: int) -> str:
    """The liveliness token saying that UAV ``uav_id`` is in region ``cell``."""
    return f"{_swarm(swarm)}/region/{_cell_chunk(cell)}/{check_uav_id(uav_id)}"


def cell_of(pos_ned_m) -> tuple[int, int]:
    """The region cell of a swarm-frame position (north, east[, down]) in metres."""
    n, e = (float(c) / REGION_CELL_M for c in pos_ned_m[:2])
    if not (abs(n) <= MAX_CELL_INDEX and abs(e) <= MAX_CELL_INDEX):  # NaN fails too
        raise BusKeyError(f"no region cell for position {tuple(pos_ned_m)!r}")
    return math.floor(n), math.floor(e)


def _check_cell(cell: tuple[int, int]) -> tuple[int, int]:
    if len(cell) != 2 or not all(isinstance(c, int) and abs(c) <= MAX_CELL_INDEX for c in cell):
        raise BusKeyError(f"invalid region cell {cell!r}: two integers within +-{MAX_CELL_INDEX}")
    return cell


def _cell_chunk(cell: tuple[int, int]) -> str:
    i, j = _check_cell(cell)
    return f"{i}_{j}"


def cmd_key(swarm: str, kind: str) -> str:
    return f"{_swarm(swarm)}/cmd/{check_kind(kind)}"


def intruder_key(swarm: str, name: str) -> str:
    return f"{_swarm(swarm)}/intruder/{check_name(name, 'intruder name')}"


# --- wildcards for subscribers, queryables and queries -----------------------------------


def all_states(swarm: str) -> str:
    return f"{_swarm(swarm)}/uav/*/state"


def all_stats(swarm: str) -> str:
    return f"{_swarm(swarm)}/uav/*/stats"


def all_presence(swarm: str) -> str:
    # `*` is exactly one chunk, so this matches the tokens and not .../state or .../stats.
    return f"{_swarm(swarm)}/uav/*"


def all_regions(swarm: str) -> str:
    return f"{_swarm(swarm)}/region/*/*"


def own_regions(swarm: str, uav_id: int) -> str:
    """Every region token UAV ``uav_id`` can hold (an ACL's grant)."""
    return f"{_swarm(swarm)}/region/*/{check_uav_id(uav_id)}"


def all_cmds(swarm: str) -> str:
    return f"{_swarm(swarm)}/cmd/**"


def all_intruders(swarm: str) -> str:
    return f"{_swarm(swarm)}/intruder/*"


def all_swarm(swarm: str) -> str:
    """Everything of one swarm (a recorder's subscription)."""
    return f"{_swarm(swarm)}/**"


# --- parsing ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ParsedKey:
    """A concrete key taken apart. ``topic`` is state, stats, mission, presence, cmd,
    intruder or region; ``uav_id`` is set for the first four and region, ``kind`` for cmd,
    ``name`` for intruder, ``cell`` for region."""

    swarm: str
    topic: str
    uav_id: int | None = None
    kind: str | None = None
    name: str | None = None
    cell: tuple[int, int] | None = None


def parse_key(key: str) -> ParsedKey:
    """Take a concrete key of the key space apart; BusKeyError for anything else."""
    parts = str(key).split("/")
    if len(parts) < 4 or parts[0] != ROOT:
        raise BusKeyError(f"not a swarm bus key: {key!r}")
    swarm = check_name(parts[1], "swarm name")
    section, rest = parts[2], parts[3:]
    if section == "uav" and len(rest) in (1, 2):
        uav_id = _parse_uav_id(rest[0], key)
        if len(rest) == 1:
            return ParsedKey(swarm, "presence", uav_id=uav_id)
        if rest[1] in ("state", "stats", "mission"):
            return ParsedKey(swarm, rest[1], uav_id=uav_id)
    elif section == "cmd" and len(rest) == 1:
        return ParsedKey(swarm, "cmd", kind=check_kind(rest[0]))
    elif section == "intruder" and len(rest) == 1:
        return ParsedKey(swarm, "intruder", name=check_name(rest[0], "intruder name"))
    elif section == "region" and len(rest) == 2:
        return ParsedKey(swarm, "region", uav_id=_parse_uav_id(rest[1], key),
                         cell=_parse_cell(rest[0], key))
    raise BusKeyError(f"not a swarm bus key: {key!r}")


def _parse_cell(text: str, key: str) -> tuple[int, int]:
    parts = text.split("_")
    # canonical decimals only, as for ids: one key per cell
    if len(parts) != 2 or not all(re.fullmatch(r"-?(0|[1-9][0-9]{0,6})", p) and p != "-0" for p in parts):
        raise BusKeyError(f"invalid region cell {text!r} in key {key!r}")
    try:
        return _check_cell((int(parts[0]), int(parts[1])))
    except BusKeyError as exc:
        raise BusKeyError(f"{exc} in key {key!r}") from None


def _parse_uav_id(text: str, key: str) -> int:
    # Canonical decimal only: "01" or "+1" would give a second key for the same UAV.
    if not text.isdigit() or (len(text) > 1 and text[0] == "0") or not text.isascii():
        raise BusKeyError(f"invalid UAV id {text!r} in key {key!r}")
    return check_uav_id(int(text))
