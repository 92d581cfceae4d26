"""Versioned, validated payloads of the swarm bus: typed frozen dataclasses and their JSON form.

Wire format: one JSON object ``{"v": 1, "type": TYPE, "sender": SENDER, ...fields}``.
``encode(obj) -> bytes``; ``decode(key, payload) -> obj`` checks everything that can be
checked without the maths: size, JSON syntax (no NaN/Infinity, no duplicate names), version,
type against the key, sender against the key, field names, field types, finite numbers, vector
sizes, ranges and id sets. Anything wrong raises PayloadError. Whether a setting is *sound*
(phi's summing to 1, gains stable for the topology, ...) is checked by the maths when the
setting is applied, not here.

Constructing a payload locally runs the same checks (``__post_init__``), so a ground station
cannot even build a malformed setting. Sequences may be given as lists, tuples or numpy arrays;
they are stored as tuples of Python floats / ints. Fields are keyword-only.

Senders: a ``UavState`` / ``UavStats`` is sent by agent ``id`` (envelope sender ``str(id)``,
which must match the id in the key). Settings and intruder tracks carry a ``sender`` name (the
ground station or sensor that issued them); a setting served back by an agent to a late
joiner keeps its original sender and revision.
"""

from __future__ import annotations

import json
import math
import time
import types
import typing
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from typing import Any, ClassVar, Union

import numpy as np

from agent.bus import keys
from agent.errors import AgentError
from agent.slots import DEFAULT_DELTA_FRACTION

#: The velocity-loop lag the shield allows for by default: simvehicle's first-order lag (its
#: velocity time constant); a multirotor's velocity loop is of that order.
DEFAULT_SHIELD_LAG_S = 0.35

WIRE_VERSION = 1
#: Larger payloads are refused unread. The biggest legitimate one is a topology with
#: MAX_EDGES edges (about 12 bytes per edge in JSON).
MAX_PAYLOAD_BYTES = 256 * 1024
MAX_EDGES = 8192
MAX_WAYPOINTS = 1000
MAX_TEXT_LEN = 256
DEFAULT_SENDER = "groundstation"

CONTROLLER_MODES = ("idle", "takeoff", "formation", "avoid", "hold", "land", "rtl")
AUTOPILOTS = ("unknown", "simvehicle", "ardupilot", "px4")
LINK_SCHEDULES = ("none", "assumption1")
FLIGHT_ACTIONS = ("arm", "takeoff", "hold", "land", "rtl", "start", "pause")


class PayloadError(AgentError, ValueError):
    """A payload (received or being built) that is not a valid message of the swarm bus."""


def new_revision() -> int:
    """A setting revision: nanoseconds of issue time, so later settings compare newer."""
    return time.time_ns()


# --- field specifications ----------------------------------------------------------------


def spec(default: Any = MISSING, *, factory: Any = MISSING, **checks: Any) -> Any:
    """A dataclass field with the structural checks the generic validator applies.

    checks: ``lo``/``hi`` (inclusive bounds), ``gt`` (strict lower bound), ``choices``,
    ``max_len`` (strings), ``name`` (a key-space name), ``len`` (exact item count, or a tuple
    of allowed counts), ``min_items``, ``max_items``, ``item`` (the checks of each element), ``uav_id``.
    """
    if factory is not MISSING:
        return field(default_factory=factory, metadata=checks)
    return field(default=default, metadata=checks)


_NONE = type(None)
# Integers on the wire fit int64 (revisions are int64 nanoseconds), as other languages read them.
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1
# Per class: (name, validator, path) of each field, and the init field names and required
# ones; built once. A validator is compiled from the field's type and checks, so that a
# decode does not walk the type hints again for every value (it did: 150 us a UavState,
# and every agent decodes every other's state each slot).
_SCHEMAS: dict[type, tuple[tuple[str, Any, str], ...]] = {}
_FIELDS: dict[type, tuple[frozenset[str], tuple[str, ...]]] = {}
_CHECKERS: dict[type, Callable[[Any], None]] = {}

Validator = Callable[[Any, str], Any]


def _schema(cls: type) -> tuple[tuple[str, Validator, str], ...]:
    """(name, validator, path) of each field of ``cls``, compiled once per class."""
    schema = _SCHEMAS.get(cls)
    if schema is None:
        hints = typing.get_type_hints(cls)
        schema = _SCHEMAS[cls] = tuple(
            (f.name, _compile(hints[f.name], dict(f.metadata)), f"{cls.__name__}.{f.name}") for f in fields(cls)
        )
    return schema


def _fail(path: str, msg: str) -> typing.NoReturn:
    raise PayloadError(f"{path}: {msg}")


def _compile(tp: Any, checks: dict[str, Any]) -> Validator:
    """A function ``(value, path)`` giving ``value`` as a canonical instance of type ``tp``
    satisfying ``checks``, or raising PayloadError naming ``path``."""
    origin = typing.get_origin(tp)
    ranged = any(c in checks for c in ("lo", "hi", "gt"))
    if origin in (Union, types.UnionType):
        inner = _compile([a for a in typing.get_args(tp) if a is not _NONE][0], checks)

        def optional(value: Any, path: str) -> Any:
            if value is None:
                return None
            # NaN as "no value yet" (what an empty rolling window gives) becomes None locally;
            # on the wire a NaN never gets this far (the JSON reader refuses it).
            if isinstance(value, float | np.floating) and math.isnan(value):
                return None
            return inner(value, path)
        return optional
    if tp is float:
        def number(value: Any, path: str) -> float:
            if type(value) is not float:  # what JSON gives is a float: the common case first
                if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
                    _fail(path, f"expected a number, got {type(value).__name__}")
                value = float(value)
            if not math.isfinite(value):
                _fail(path, f"must be finite, got {value}")
            return _range(value, checks, path) if ranged else value
        return number
    if tp is int:
        uav_id = bool(checks.get("uav_id"))

        def integer(value: Any, path: str) -> int:
            if type(value) is not int:
                if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
                    _fail(path, f"expected an integer, got {type(value).__name__}")
                value = int(value)
            if not _INT64_MIN <= value <= _INT64_MAX:
                _fail(path, "integer out of the 64-bit range")
            if uav_id:
                try:
                    keys.check_uav_id(value)
                except keys.BusKeyError as exc:
                    _fail(path, str(exc))
            return _range(value, checks, path) if ranged else value
        return integer
    if tp is bool:
        def boolean(value: Any, path: str) -> bool:
            if not isinstance(value, bool | np.bool_):
                _fail(path, f"expected true or false, got {type(value).__name__}")
            return bool(value)
        return boolean
    if tp is str:
        max_len = checks.get("max_len", MAX_TEXT_LEN)
        choices = checks.get("choices")
        name = bool(checks.get("name"))

        def text(value: Any, path: str) -> str:
            if not isinstance(value, str):
                _fail(path, f"expected a string, got {type(value).__name__}")
            if len(value) > max_len:
                _fail(path, f"longer than {max_len} characters")
            if choices is not None and value not in choices:
                _fail(path, f"{value!r} is not one of {', '.join(choices)}")
            if name:
                try:
                    keys.check_name(value, path)
                except keys.BusKeyError as exc:
                    _fail(path, str(exc))
            return value
        return text
    if origin is tuple:
        return _compile_tuple(typing.get_args(tp), checks)
    if origin is dict:
        key_tp, val_tp = typing.get_args(tp)
        key_of = _compile(key_tp, {"choices": checks["keys"]} if "keys" in checks else {})
        value_of = _compile(val_tp, checks.get("item", {}))
        max_items = checks.get("max_items", 64)

        def mapping(value: Any, path: str) -> dict:
            if not isinstance(value, dict):
                _fail(path, f"expected an object, got {type(value).__name__}")
            if len(value) > max_items:
                _fail(path, "too many entries")
            out = {}
            for k, v in value.items():
                k = key_of(k, f"{path} key")
                out[k] = value_of(v, f"{path}[{k!r}]")
            return out
        return mapping
    if isinstance(tp, type) and is_dataclass(tp):
        def nested(value: Any, path: str) -> Any:
            if isinstance(value, tp):
                return value
            if not isinstance(value, dict):
                _fail(path, f"expected an object, got {type(value).__name__}")
            return _from_fields(tp, value, path)
        return nested
    raise TypeError(f"payload field type {tp!r} is not supported")  # a bug here, not bad input


def _compile_tuple(args: tuple[Any, ...], checks: dict[str, Any]) -> Validator:
    allowed = checks.get("len")
    min_items = checks.get("min_items", 0)
    max_items = checks.get("max_items", keys.MAX_UAV_ID)
    item_checks = checks.get("item", {})
    homogeneous = len(args) == 2 and args[1] is Ellipsis
    items = [_compile(args[0], item_checks)] if homogeneous else [_compile(a, item_checks) for a in args]
    # Vectors of plain floats (positions, velocities), what JSON gives: checked in one pass.
    floats = not item_checks and all(a is float for a in (args[:1] if homogeneous else args))

    def sequence(value: Any, path: str) -> tuple:
        if isinstance(value, str | bytes | dict) or not isinstance(value, list | tuple | np.ndarray) or (
            isinstance(value, np.ndarray) and value.ndim == 0
        ):
            _fail(path, f"expected a list, got {type(value).__name__}")
        n = len(value)
        if isinstance(allowed, int) and n != allowed:
            _fail(path, f"expected {allowed} items, got {n}")
        if isinstance(allowed, tuple) and n not in allowed:
            _fail(path, f"expected {' or '.join(map(str, allowed))} items, got {n}")
        if n < min_items:
            _fail(path, f"needs at least {min_items} item(s)")
        if n > max_items:
            _fail(path, f"more than {max_items} items")
        if floats and (homogeneous or n == len(items)) and all(type(v) is float for v in value) \
                and all(map(math.isfinite, value)):
            return tuple(value)
        if homogeneous:
            item = items[0]
            return tuple(item(v, f"{path}[{i}]") for i, v in enumerate(value))
        if n != len(items):
            _fail(path, f"expected {len(items)} items, got {n}")
        return tuple(item(v, f"{path}[{i}]") for i, (v, item) in enumerate(zip(value, items)))
    return sequence


def _fast(tp: Any, checks: dict[str, Any], names: dict[str, Any], v: str = "v") -> tuple[str, str] | None:
    """``(test, value)``: Python expressions over the variable ``v``; when ``test`` is true,
    ``value`` is what the validator of ``(tp, checks)`` would give (the common case of a
    well-formed payload, cheaply). None when there is no such cheap test. Constants they need
    go into ``names``."""
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        inner = _fast([a for a in typing.get_args(tp) if a is not _NONE][0], checks, names, v)
        if inner is None:
            return None
        test, value = inner
        return f"({v} is None or ({test}))", (value if value == v else f"(None if {v} is None else {value})")

    def const(value: Any) -> str:
        name = f"c{len(names)}"
        names[name] = value
        return name

    bounds = [f"{const(checks['lo'])} <= {v}" if "lo" in checks else "",
              f"{v} <= {const(checks['hi'])}" if "hi" in checks else "",
              f"{v} > {const(checks['gt'])}" if "gt" in checks else ""]
    if tp is float:  # v - v == 0.0: finite (inf - inf and nan - nan are nan)
        return " and ".join([f"type({v}) is float", f"{v} - {v} == 0.0", *filter(None, bounds)]), v
    if tp is int:
        limits = (keys.MIN_UAV_ID, keys.MAX_UAV_ID) if checks.get("uav_id") else (_INT64_MIN, _INT64_MAX)
        return " and ".join([f"type({v}) is int", f"{const(limits[0])} <= {v} <= {const(limits[1])}",
                             *filter(None, bounds)]), v
    if tp is bool:
        return f"({v} is True or {v} is False)", v
    if tp is str and not checks.get("name"):
        if checks.get("choices") is not None:
            return f"type({v}) is str and {v} in {const(frozenset(checks['choices']))}", v
        return f"type({v}) is str and len({v}) <= {const(checks.get('max_len', MAX_TEXT_LEN))}", v
    if origin is tuple and len(typing.get_args(tp)) == 2 and typing.get_args(tp)[1] is Ellipsis:
        item_tp, item_checks = typing.get_args(tp)[0], checks.get("item", {})
        item = _fast(item_tp, item_checks, names, "x")
        if item is None or item[1] != "x":
            return None
        size = checks.get("len")
        if isinstance(size, int):  # a vector: its items unrolled
            tests = [_fast(item_tp, item_checks, names, f"{v}[{i}]")[0] for i in range(size)]
            sized = " and ".join([f"len({v}) == {size}", *tests])
        elif size is None:
            sized = (f"{const(checks.get('min_items', 0))} <= len({v}) <= "
                     f"{const(checks.get('max_items', keys.MAX_UAV_ID))} and all({item[0]} for x in {v})")
        else:
            return None
        return f"(type({v}) is tuple or type({v}) is list) and {sized}", f"tuple({v})"
    if origin is dict:
        key_tp, val_tp = typing.get_args(tp)
        key = _fast(key_tp, {"choices": checks["keys"]} if "keys" in checks else {}, names, "k")
        value = _fast(val_tp, checks.get("item", {}), names, "x")
        if key is None or value is None or (key[1], value[1]) != ("k", "x"):
            return None
        return (f"type({v}) is dict and len({v}) <= {const(checks.get('max_items', 64))} and "
                f"all({key[0]} and {value[0]} for k, x in {v}.items())", f"dict({v})")
    if isinstance(tp, type) and is_dataclass(tp):
        return f"type({v}) is {const(tp)}", v
    return None


def _checker(cls: type) -> Callable[[Any], None]:
    """``cls``'s field checks as one function, compiled once per class: each field's cheap
    test (:func:`_fast`) first, its validator only when that fails. It gives the same fields
    and the same errors as calling every validator: a decode spent more on the calls (50 us
    a UavState) than on the checks."""
    names: dict[str, Any] = {}
    hints = typing.get_type_hints(cls)
    lines = ["def check(self):", "    d = self.__dict__"]  # frozen: the fields are set in place
    for i, (f, (name, validate, path)) in enumerate(zip(fields(cls), _schema(cls))):
        names[f"val{i}"], names[f"path{i}"] = validate, path
        fast = _fast(hints[f.name], dict(f.metadata), names)
        lines.append(f"    v = d[{name!r}]")
        if fast is None:
            lines.append(f"    d[{name!r}] = val{i}(v, path{i})")
            continue
        test, value = fast
        lines += [f"    if {test}:"] + ([f"        d[{name!r}] = {value}"] if value != "v" else ["        pass"]) + [
            "    else:", f"        d[{name!r}] = val{i}(v, path{i})"]
    source = "\n".join(lines)
    exec(source, names)  # noqa: S102 (built above from the class's own fields)
    names["check"].source = source
    return names["check"]


def _range(value: float | int, checks: dict[str, Any], path: str) -> float | int:
    if "lo" in checks and value < checks["lo"]:
        _fail(path, f"must be >= {checks['lo']}, got {value}")
    if "hi" in checks and value > checks["hi"]:
        _fail(path, f"must be <= {checks['hi']}, got {value}")
    if "gt" in checks and not value > checks["gt"]:
        _fail(path, f"must be > {checks['gt']}, got {value}")
    return value


def _from_fields(cls: type, data: dict[str, Any], path: str) -> Any:
    known = _FIELDS.get(cls)
    if known is None:
        known = _FIELDS[cls] = (
            frozenset(f.name for f in fields(cls) if f.init),
            tuple(f.name for f in fields(cls)
                  if f.init and f.default is MISSING and f.default_factory is MISSING))
    names, required = known
    if not names.issuperset(data):
        _fail(path, f"unknown field(s) {', '.join(map(repr, sorted(set(data) - names)))}")
    missing = sorted(name for name in required if name not in data)
    if missing:
        _fail(path, f"missing field(s) {', '.join(missing)}")
    return cls(**data)


class _Checked:
    """Mixin: validate and canonicalise every field at construction."""

    def __post_init__(self) -> None:
        check = _CHECKERS.get(type(self))
        if check is None:
            check = _CHECKERS[type(self)] = _checker(type(self))
        check(self)
        self._check()

    def _check(self) -> None:
        """Checks across fields (subclasses)."""


def _same_dims(vectors: tuple[tuple[float, ...], ...], path: str) -> None:
    if len({len(v) for v in vectors}) > 1:
        _fail(path, "all vectors must have the same dimension (2 or 3)")


def _vec3(**checks: Any) -> Any:
    return spec(len=3, **checks)


def _vectors(max_items: int, **checks: Any) -> Any:
    return spec(max_items=max_items, item={"len": (2, 3)}, **checks)


# --- UAV messages -----------------------------------------------------------------------


#: AMSL altitudes a vehicle can report: below the Dead Sea shore to far above any UAV.
ALT_AMSL_RANGE_M = (-1000.0, 100_000.0)
#: GPS_FIX_TYPE of GPS_RAW_INT: 0 no GPS, 1 no fix, 2 2-D, 3 3-D, 4 DGPS, 5 RTK float,
#: 6 RTK fixed, 7 static, 8 PPP.
GPS_FIX_TYPE_MAX = 8


@dataclass(frozen=True, kw_only=True)
class GeoPoint(_Checked):
    """A global position: WGS84 latitude/longitude, altitude above mean sea level."""

    lat_deg: float = spec(lo=-90.0, hi=90.0)
    lon_deg: float = spec(lo=-180.0, hi=180.0)
    alt_amsl_m: float = spec(lo=ALT_AMSL_RANGE_M[0], hi=ALT_AMSL_RANGE_M[1])


@dataclass(frozen=True, kw_only=True)
class UavState(_Checked):
    """One agent's state, published every control period from its vehicle's first HEARTBEAT on.

    What needs no swarm origin is always there: ``global_position`` (None until the vehicle
    reports a position), ``home`` (None until it reports one), ``relative_alt_m`` (above
    home, as the autopilot says), ``autopilot``, ``flight_mode`` (the autopilot's own mode
    name, e.g. "GUIDED", "OFFBOARD"), ``armed``, ``gps_fix_type`` (GPS_RAW_INT's
    GPS_FIX_TYPE) and ``ekf_ready`` (the autopilot's position estimate has an absolute
    horizontal position; None for both while the vehicle does not say), and ``revisions``,
    which maps each setting kind the agent runs to the revision it applied (so a ground
    station sees who runs what, origin or not).

    ``pos_ned_m`` is the position in the swarm frame: None until the agent knows the swarm
    origin (or while its vehicle reports no position). A state without it makes no formation
    neighbour. ``vel_ned_mps`` is NED (zeros while unknown). ``mode`` is the agent's
    controller mode (CONTROLLER_MODES); ``neighbours`` are the UAV ids whose states went into
    the last control step. ``cmd_vel_ned_mps`` is the velocity setpoint the agent just sent
    its vehicle (None when it flies none): where the UAV is heading, a vehicle lag ahead of
    ``vel_ned_mps``. ``slot`` is the synchronous step's slot k this state describes: position
    and velocity moved on to the slot's instant ``stamp_s`` (agent.slots); None from a sender
    that runs no slot grid. ``shielded``: the safety shield changed the last step's command
    (the UAV is being held off another).
    """

    TYPE: ClassVar[str] = "state"
    id: int = spec(uav_id=True)
    seq: int = spec(lo=0)
    stamp_s: float = spec(lo=0.0)
    pos_ned_m: tuple[float, ...] | None = spec(None, len=3)
    vel_ned_mps: tuple[float, ...] = _vec3()
    global_position: GeoPoint | None = None
    home: GeoPoint | None = None
    relative_alt_m: float | None = spec(None, lo=-ALT_AMSL_RANGE_M[1], hi=ALT_AMSL_RANGE_M[1])
    gps_fix_type: int | None = spec(None, lo=0, hi=GPS_FIX_TYPE_MAX)
    ekf_ready: bool | None = None
    mode: str = spec("idle", choices=CONTROLLER_MODES)
    armed: bool = False
    flight_mode: str = spec("", max_len=32)
    autopilot: str = spec("unknown", choices=AUTOPILOTS)
    healthy: bool = True
    neighbours: tuple[int, ...] = spec((), item={"uav_id": True})
    revisions: dict[str, int] = spec(factory=dict, keys=keys.SETTING_KINDS, item={"lo": 0})
    cmd_vel_ned_mps: tuple[float, ...] | None = spec(None, len=3)
    slot: int | None = spec(None)
    shielded: bool = False

    def _check(self) -> None:
        if self.id in self.neighbours:
            _fail("UavState.neighbours", "must not contain the UAV's own id")


@dataclass(frozen=True, kw_only=True)
class LinkStat(_Checked):
    """Outcome counts of one neighbour link since the agent started (agent.stats.LinkCounters)."""

    peer_id: int = spec(uav_id=True)
    used: int = spec(0, lo=0)
    late: int = spec(0, lo=0)
    stale: int = spec(0, lo=0)
    dropped: int = spec(0, lo=0)
    out_of_range: int = spec(0, lo=0)


@dataclass(frozen=True, kw_only=True)
class UavStats(_Checked):
    """One agent's link statistics and loop timing, published about once a second.

    Percentile fields are None until there is a sample (a NaN given locally becomes None).
    The synchronous step's timing (agent.slots): ``step_delay_s`` is delta; ``arrival_*`` is
    when the neighbours' states came in after their slot's instant (a negative minimum: a
    sender's clock ahead of this one); ``compute_lateness_p99_ms`` how late after t_k + delta
    steps began; ``missed_deadlines`` the slots skipped; ``other_slot_states`` the sensed
    UAVs placed from a state of another slot. Per link, ``late`` counts slot-k states not in by
    t_k + delta. ``shield_*``: steps the safety shield changed the command, and of those the
    ones it could not meet its constraints in and braked.
    """

    TYPE: ClassVar[str] = "stats"
    id: int = spec(uav_id=True)
    stamp_s: float = spec(lo=0.0)
    period_s: float = spec(gt=0.0)
    steps: int = spec(0, lo=0)
    missed_deadlines: int = spec(0, lo=0)
    loop_latency_p50_ms: float | None = spec(None, lo=0.0)
    loop_latency_p99_ms: float | None = spec(None, lo=0.0)
    neighbour_age_p50_s: float | None = spec(None, lo=0.0)
    neighbour_age_p99_s: float | None = spec(None, lo=0.0)
    bad_payloads: int = spec(0, lo=0)
    bus_shed: int = spec(0, lo=0)  # samples the agent's loop never took: replaced by newer ones, or overflowed
    applied_settings: int = spec(0, lo=0)
    rejected_settings: int = spec(0, lo=0)
    last_rejection: str = spec("", max_len=MAX_TEXT_LEN)
    setpoints_sent: int = spec(0, lo=0)
    vehicle_link_up: bool = True
    vehicle_unhealthy_steps: int = spec(0, lo=0)
    links: tuple[LinkStat, ...] = spec(())
    step_delay_s: float | None = spec(None, gt=0.0)
    arrival_p50_ms: float | None = spec(None)
    arrival_p99_ms: float | None = spec(None)
    arrival_min_ms: float | None = spec(None)
    compute_lateness_p99_ms: float | None = spec(None, lo=0.0)
    other_slot_states: int = spec(0, lo=0)
    shield_interventions: int = spec(0, lo=0)
    shield_infeasible_steps: int = spec(0, lo=0)
    states_heard: int = spec(0, lo=0)  # UavStates its agent was handed (its interest), since start

    def _check(self) -> None:
        peers = [link.peer_id for link in self.links]
        if len(set(peers)) != len(peers):
            _fail("UavStats.links", "one entry per peer")


@dataclass(frozen=True, kw_only=True)
class IntruderTrack(_Checked):
    """A dynamic obstacle (not a swarm member) in the swarm frame; ``name`` is its key."""

    TYPE: ClassVar[str] = "intruder"
    name: str = spec(name=True)
    pos_ned_m: tuple[float, ...] = _vec3()
    vel_ned_mps: tuple[float, ...] = _vec3()
    radius_m: float = spec(0.0, lo=0.0)
    stamp_s: float = spec(lo=0.0)
    sender: str = spec(DEFAULT_SENDER, name=True)


# --- missions carried by an agent (queryable swarm/<s>/uav/<id>/mission) ------------------

#: What a ground station may ask an agent to do with its vehicle's mission. Starting and
#: pausing the route are flight settings (the agents fly it in formation), not these.
MISSION_OPS = ("upload", "download", "clear")
#: Items in one request or reply: about 130 bytes each in JSON, so the biggest stays well
#: under MAX_PAYLOAD_BYTES.
MAX_MISSION_ITEMS = 1000
_INT32 = {"lo": -(2**31), "hi": 2**31 - 1}


@dataclass(frozen=True, kw_only=True)
class MissionItemPayload(_Checked):
    """One mission item as MISSION_ITEM_INT carries it (``x``/``y`` degrees x 1e7 for a
    position). A parameter None is NaN on the wire to the vehicle (JSON has no NaN), "no
    value" to PX4 and ArduPilot; every parameter is given."""

    frame: int = spec(lo=0, hi=255)
    command: int = spec(lo=0, hi=65535)
    param1: float | None = spec()
    param2: float | None = spec()
    param3: float | None = spec()
    param4: float | None = spec()
    x: int = spec(**_INT32)
    y: int = spec(**_INT32)
    z: float = spec()
    autocontinue: int = spec(1, lo=0, hi=1)


def _check_home(home: tuple[float, ...] | None, path: str) -> None:
    if home is not None and not (-90.0 <= home[0] <= 90.0 and -180.0 <= home[1] <= 180.0):
        _fail(path, "latitude must be in [-90, 90] and longitude in [-180, 180]")


@dataclass(frozen=True, kw_only=True)
class MissionRequest(_Checked):
    """What the ground station asks agent ``id`` to do with its vehicle's mission.

    ``upload``: install ``items`` (what the vehicle flies; ``home`` lat, lon, alt AMSL goes
    into ArduPilot's slot 0), read back and compare. ``download``: the vehicle's mission.
    ``clear``: delete it, read back to see it is gone.
    """

    TYPE: ClassVar[str] = "mission_request"
    id: int = spec(uav_id=True)
    op: str = spec(choices=MISSION_OPS)
    items: tuple[MissionItemPayload, ...] = spec((), max_items=MAX_MISSION_ITEMS)
    home: tuple[float, ...] | None = spec(None, len=3)
    sender: str = spec(DEFAULT_SENDER, name=True)

    def _check(self) -> None:
        if self.op == "upload" and not self.items:
            _fail("MissionRequest.items", "an upload needs at least one item")
        if self.op != "upload" and (self.items or self.home is not None):
            _fail("MissionRequest.items", f"a {self.op} carries no items or home")
        _check_home(self.home, "MissionRequest.home")


@dataclass(frozen=True, kw_only=True)
class MissionReply(_Checked):
    """Agent ``id``'s answer to a MissionRequest.

    ``ok`` with ``verified`` (upload, clear: the read-back matched) and ``count``, the items
    the vehicle now flies; a download also carries them in ``items`` (and ArduPilot's home).
    Not ``ok``: ``error`` says why; ``transient`` when trying again may work (no answer
    from the vehicle), false when it refused.
    """

    TYPE: ClassVar[str] = "mission_reply"
    id: int = spec(uav_id=True)
    op: str = spec(choices=MISSION_OPS)
    ok: bool
    verified: bool = False
    count: int = spec(0, lo=0)
    items: tuple[MissionItemPayload, ...] = spec((), max_items=MAX_MISSION_ITEMS)
    home: tuple[float, ...] | None = spec(None, len=3)
    error: str = spec("", max_len=MAX_TEXT_LEN)
    transient: bool = False

    def _check(self) -> None:
        _check_home(self.home, "MissionReply.home")


# --- settings (one kind per key swarm/<s>/cmd/<kind>) ------------------------------------


@dataclass(frozen=True, kw_only=True)
class _Setting(_Checked):
    """Common part: ``revision`` (int ns, newer wins) and the issuing ``sender``."""

    KIND: ClassVar[str] = ""
    revision: int = spec(factory=new_revision, lo=0)
    sender: str = spec(DEFAULT_SENDER, name=True)

    def body(self, exclude: tuple[str, ...] = ()) -> dict[str, Any]:
        """The setting's own fields as plain JSON-like values (no revision, sender or
        ``exclude``d ones): what the maths constructors take."""
        skip = {"revision", "sender", *exclude}
        return {f.name: _wire(getattr(self, f.name)) for f in fields(self) if f.name not in skip}


@dataclass(frozen=True, kw_only=True)
class OriginSetting(_Setting):
    """The swarm frame's origin (AMSL altitude), the NED origin of every position on the bus."""

    KIND: ClassVar[str] = "origin"
    lat_deg: float = spec(lo=-90.0, hi=90.0)
    lon_deg: float = spec(lo=-180.0, hi=180.0)
    alt_m: float = spec()


@dataclass(frozen=True, kw_only=True)
class FormationSetting(_Setting):
    """Formation offsets h_i in NED metres: ``offsets_ned_m[i-1]`` belongs to UAV id i.

    All offsets have the same dimension, 2 (north, east) or 3. ``shape``, ``spacing_m``,
    ``heading_deg`` and ``alt_m`` say how they were made, for display.
    """

    KIND: ClassVar[str] = "formation"
    offsets_ned_m: tuple[tuple[float, ...], ...] = _vectors(keys.MAX_UAV_ID, min_items=1)
    shape: str = spec("custom", max_len=64)
    spacing_m: float | None = spec(None, gt=0.0)
    heading_deg: float = spec(0.0)
    alt_m: float | None = spec(None)

    def _check(self) -> None:
        _same_dims(self.offsets_ned_m, "FormationSetting.offsets_ned_m")


@dataclass(frozen=True, kw_only=True)
class TopologySetting(_Setting):
    """An undirected graph over UAV ids 1..n; edges are stored as sorted (low, high) pairs."""

    KIND: ClassVar[str] = "topology"
    n: int = spec(lo=1, hi=keys.MAX_UAV_ID)
    edges: tuple[tuple[int, int], ...] = spec(max_items=MAX_EDGES, item={"uav_id": True})
    name: str = spec("custom", max_len=64)

    def _check(self) -> None:
        canon = []
        for a, b in self.edges:
            if a == b:
                _fail("TopologySetting.edges", f"self-loop at UAV {a}")
            if max(a, b) > self.n:
                _fail("TopologySetting.edges", f"edge ({a}, {b}) names a UAV beyond n={self.n}")
            canon.append((min(a, b), max(a, b)))
        if len(set(canon)) != len(canon):
            _fail("TopologySetting.edges", "duplicate edge")
        object.__setattr__(self, "edges", tuple(canon))


@dataclass(frozen=True, kw_only=True)
class GainsSetting(_Setting):
    """Formation controller gains k1, k2, the control period sigma_s, and when in each period
    the synchronous step is computed: ``step_delay_fraction`` of it after the slot's states
    are published (agent.slots). The setting's revision time is the slot grid's epoch."""

    KIND: ClassVar[str] = "gains"
    k1: float = spec()
    k2: float = spec()
    sigma_s: float = spec(gt=0.0)
    step_delay_fraction: float = spec(DEFAULT_DELTA_FRACTION, gt=0.0, hi=0.9)


@dataclass(frozen=True, kw_only=True)
class AvoidanceSetting(_Setting):
    """Collision avoidance (17) and Algorithm 1's switching parameters.

    The fields but NOT_PARAMS are those of ``agent.maths.avoidance.AvoidanceParams``
    (``AvoidanceParams(**setting.body(exclude=NOT_PARAMS))``); the maths checks
    them (phi's summing to 1, ...) when the setting is applied. ``sensing_range_m`` gates
    intruder tracks: farther ones are not sensed (None: every track counts).
    ``escape_speed_mps`` may be left out (AvoidanceParams' default: settings made before it
    existed still apply).

    The safety shield after Algorithm 1 (agent.maths.shield): ``shield`` on or off (off flies
    (17) as the paper has it), ``safety_distance_m`` the UAV-UAV centre distance it keeps (None:
    two body radii, the collision distance), ``shield_lag_s`` the vehicle's velocity-loop lag
    it allows for.
    """

    KIND: ClassVar[str] = "avoidance"
    c_m: float = spec(gt=0.0)
    c0_m: float = spec(gt=0.0)
    accel_mps2: float = spec(gt=0.0)
    phi_a: float = spec(lo=0.0, hi=1.0)
    phi_p: float = spec(lo=0.0, hi=1.0)
    phi_n: float = spec(lo=0.0, hi=1.0)
    hysteresis_m: float = spec(lo=0.0)
    sense_radius_m: float = spec(gt=0.0)
    body_radius_m: float = spec(gt=0.0)
    sensing_range_m: float | None = spec(None, gt=0.0)
    escape_speed_mps: float = spec(3.0, gt=0.0)
    shield: bool = True
    safety_distance_m: float | None = spec(None, gt=0.0)
    shield_lag_s: float = spec(DEFAULT_SHIELD_LAG_S, lo=0.0, hi=5.0)

    #: The fields that are not AvoidanceParams'.
    NOT_PARAMS: ClassVar[tuple[str, ...]] = ("sensing_range_m", "shield", "safety_distance_m", "shield_lag_s")


@dataclass(frozen=True, kw_only=True)
class BurstSetting(_Checked):
    """Gilbert-Elliott parameters, as ``agent.maths.links.BurstParams``."""

    p_good_bad: float = spec(lo=0.0, hi=1.0)
    p_bad_good: float = spec(lo=0.0, hi=1.0)
    loss_good: float = spec(0.0, lo=0.0, hi=1.0)
    loss_bad: float = spec(1.0, lo=0.0, hi=1.0)
    block_slots: int = spec(64, lo=1, hi=1_000_000)


@dataclass(frozen=True, kw_only=True)
class LinksSetting(_Setting):
    """The link model applied at receipt; fields as ``agent.maths.links.LinkProfile``
    (``LinkProfile.from_dict(setting.body(exclude=("slot_s",)))``), plus ``slot_s``, the
    slot length in seconds (None: the control period sigma). ``seed`` is shared by both ends
    of every link so they agree on its state.
    """

    KIND: ClassVar[str] = "links"
    loss_p: float = spec(0.0, lo=0.0, hi=1.0)
    burst: BurstSetting | None = None
    schedule: str = spec("none", choices=LINK_SCHEDULES)
    interval_slots: int = spec(4, lo=1, hi=1_000_000)
    kappa_slots: int = spec(2, lo=0, hi=1_000_000)
    range_m: float | None = spec(None, gt=0.0)
    delay_s: float = spec(0.0, lo=0.0, hi=3600.0)
    seed: int = spec(0, lo=0, hi=2**63 - 1)
    slot_s: float | None = spec(None, gt=0.0)


@dataclass(frozen=True, kw_only=True)
class RouteSetting(_Setting):
    """The formation centre's route: waypoints (NED m, all of one dimension) at ``speed_mps``."""

    KIND: ClassVar[str] = "route"
    waypoints_ned_m: tuple[tuple[float, ...], ...] = _vectors(MAX_WAYPOINTS)
    speed_mps: float = spec(lo=0.0)

    def _check(self) -> None:
        _same_dims(self.waypoints_ned_m, "RouteSetting.waypoints_ned_m")


@dataclass(frozen=True, kw_only=True)
class FlightSetting(_Setting):
    """A flight command for ``ids`` (empty: every UAV). ``alt_m`` is the takeoff altitude."""

    KIND: ClassVar[str] = "flight"
    action: str = spec(choices=FLIGHT_ACTIONS)
    alt_m: float | None = spec(None, gt=0.0)
    ids: tuple[int, ...] = spec((), item={"uav_id": True})

    def _check(self) -> None:
        if len(set(self.ids)) != len(self.ids):
            _fail("FlightSetting.ids", "duplicate id")
        if self.action == "takeoff" and self.alt_m is None:
            _fail("FlightSetting.alt_m", "takeoff needs an altitude")

    def applies_to(self, uav_id: int) -> bool:
        return not self.ids or uav_id in self.ids


Setting = Union[
    OriginSetting,
    FormationSetting,
    TopologySetting,
    GainsSetting,
    AvoidanceSetting,
    LinksSetting,
    RouteSetting,
    FlightSetting,
]
SETTING_TYPES: dict[str, type] = {cls.KIND: cls for cls in typing.get_args(Setting)}
assert tuple(SETTING_TYPES) == keys.SETTING_KINDS
Payload = Union[UavState, UavStats, IntruderTrack, Setting, MissionRequest, MissionReply]


# --- wire format ------------------------------------------------------------------------


_SCALARS = (float, int, str, bool, type(None))


def _field_names(tp: type) -> tuple[str, ...] | None:
    """The field names of dataclass type ``tp`` (None for any other type), looked up once:
    dataclasses.fields builds its tuple on every call."""
    names = _FIELD_NAMES.get(tp, _UNKNOWN)
    if names is _UNKNOWN:
        names = _FIELD_NAMES[tp] = tuple(f.name for f in fields(tp)) if is_dataclass(tp) else None
    return names


_FIELD_NAMES: dict[type, tuple[str, ...] | None] = {}
_UNKNOWN = object()


def _wire(value: Any) -> Any:
    if type(value) in _SCALARS:  # most of a payload: no dataclass check for them
        return value
    if isinstance(value, tuple):
        return [_wire(v) for v in value]
    names = _field_names(type(value))
    if names is not None:
        return {name: _wire(getattr(value, name)) for name in names}
    return value


def _type_of(obj: Any) -> str:
    if isinstance(obj, _Setting):
        return obj.KIND
    if isinstance(obj, UavState | UavStats | IntruderTrack | MissionRequest | MissionReply):
        return obj.TYPE
    raise PayloadError(f"not a bus payload: {type(obj).__name__}")


# json.dumps with options builds an encoder per call
_JSON_OUT = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def encode(obj: Payload) -> bytes:
    """The wire form of ``obj`` (compact JSON, UTF-8)."""
    body = _wire(obj)
    if "sender" in body:
        sender = body.pop("sender")
    else:
        sender = str(obj.id)  # type: ignore[union-attr]
    msg = {"v": WIRE_VERSION, "type": _type_of(obj), "sender": sender, **body}
    data = _JSON_OUT.encode(msg).encode()
    if len(data) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"encoded {type(obj).__name__} is {len(data)} bytes, over {MAX_PAYLOAD_BYTES}")
    return data


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a valid number here")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):
        raise ValueError("duplicate field name")
    return out


# One decoder for every payload: json.loads with hooks builds a new one per call (a third of
# a UavState's parse). A number too large for a float (1e999) reads as inf, which every
# number field refuses as not finite: no parse_float hook, which was called for every number
# (a quarter of a UavState's parse).
_JSON = json.JSONDecoder(parse_constant=_no_constant, object_pairs_hook=_no_duplicates)


def _parse_json(data: bytes) -> Any:
    try:
        return _JSON.decode(data.decode())  # UTF-8, the wire's encoding
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise PayloadError(f"not valid JSON: {exc}") from None


def _as_bytes(payload: Any) -> bytes:
    if isinstance(payload, bytes):
        return payload
    if isinstance(payload, bytearray | memoryview):
        return bytes(payload)
    to_bytes = getattr(payload, "to_bytes", None)  # zenoh.ZBytes
    if to_bytes is not None:
        return bytes(to_bytes())
    raise PayloadError(f"payload must be bytes, got {type(payload).__name__}")


def decode(key: str, payload: Any, expected: type | None = None) -> Payload:
    """The validated payload object received on concrete ``key``; PayloadError if anything is wrong.

    A key that carries two types (a mission key: requests and replies) needs ``expected``.
    """
    try:
        parsed = keys.parse_key(str(key))
    except keys.BusKeyError as exc:
        raise PayloadError(str(exc)) from None
    data = _as_bytes(payload)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"payload of {len(data)} bytes is over the {MAX_PAYLOAD_BYTES} byte limit")
    msg = _parse_json(data)
    if not isinstance(msg, dict):
        raise PayloadError("payload is not a JSON object")
    if type(msg.get("v")) is not int or msg["v"] != WIRE_VERSION:
        raise PayloadError(f"unsupported payload version {msg.get('v')!r} (this stack speaks {WIRE_VERSION})")
    type_name = msg.pop("type", None)
    sender = msg.pop("sender", None)
    del msg["v"]
    if parsed.topic == "mission":
        if expected not in (MissionRequest, MissionReply):
            raise PayloadError(f"key {key} carries mission requests and replies only")
    else:
        expected = _expected_type(parsed)
    if type_name != (expected.KIND if issubclass(expected, _Setting) else expected.TYPE):
        raise PayloadError(f"payload type {type_name!r} does not belong on key {key}")
    if not isinstance(sender, str):
        raise PayloadError("payload has no sender")
    if expected in (UavState, UavStats, MissionReply):
        if sender != str(parsed.uav_id) or msg.get("id") != parsed.uav_id:
            raise PayloadError(f"sender {sender!r} / id {msg.get('id')!r} does not match key {key}")
    else:
        msg["sender"] = sender
    if expected is MissionRequest and msg.get("id") != parsed.uav_id:
        raise PayloadError(f"request for UAV {msg.get('id')!r} does not belong on key {key}")
    obj = _from_fields(expected, msg, expected.__name__)
    if isinstance(obj, IntruderTrack) and obj.name != parsed.name:
        raise PayloadError(f"intruder {obj.name!r} does not match key {key}")
    return obj


def _expected_type(parsed: keys.ParsedKey) -> type:
    if parsed.topic == "state":
        return UavState
    if parsed.topic == "stats":
        return UavStats
    if parsed.topic == "intruder":
        return IntruderTrack
    if parsed.topic == "cmd":
        return SETTING_TYPES[parsed.kind]  # type: ignore[index]
    raise PayloadError(f"key {parsed.swarm}/{parsed.topic} carries no payload")


def key_for(swarm: str, obj: Payload) -> str:
    """The key ``obj`` is published on in ``swarm``."""
    if isinstance(obj, UavState):
        return keys.state_key(swarm, obj.id)
    if isinstance(obj, UavStats):
        return keys.stats_key(swarm, obj.id)
    if isinstance(obj, IntruderTrack):
        return keys.intruder_key(swarm, obj.name)
    if isinstance(obj, _Setting):
        return keys.cmd_key(swarm, obj.KIND)
    if isinstance(obj, MissionRequest | MissionReply):
        return keys.mission_key(swarm, obj.id)
    raise PayloadError(f"not a bus payload: {type(obj).__name__}")
