"""The swarm bus key space: every Zenoh key string of the project is built and parsed here.

::

    swarm/<swarm>/uav/<id>/state     UavState, every control period       (agent <id>)
    swarm/<swarm>/uav/<id>/stats     UavStats, 1 Hz                        (agent <id>)
    swarm/<swarm>/uav/<id>           liveliness token: presence            (agent <id>)
    swarm/<swarm>/uav/<id>/mission   queryable: MissionRequest -> MissionReply (agent <id> answers)
    swarm/<swarm>/cmd/<kind>         a setting of that kind                (ground station)
    swarm/<swarm>/intruder/<name>    IntruderTrack; a delete clears it     (ground station, sensors)

Names (swarm, intruder, sender) are one Zenoh chunk of letters, digits, ``_`` and ``-`` so
that no user input can smuggle a wildcard or an extra level into a key. UAV ids are MAVLink
system ids of vehicles, 1..254 (255 is conventionally a ground station).
"""

from __future__ import annotations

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
    """A concrete key taken apart. ``topic`` is state, stats, mission, presence, cmd or
    intruder; ``uav_id`` is set for the first four, ``kind`` for cmd, ``name`` for intruder."""

    swarm: str
    topic: str
    uav_id: int | None = None
    kind: str | None = None
    name: str | None = None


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
    raise BusKeyError(f"not a swarm bus key: {key!r}")


def _parse_uav_id(text: str, key: str) -> int:
    # Canonical decimal only: "01" or "+1" would give a second key for the same UAV.
    if not text.isdigit() or (len(text) > 1 and text[0] == "0") or not text.isascii():
        raise BusKeyError(f"invalid UAV id {text!r} in key {key!r}")
    return check_uav_id(int(text))
