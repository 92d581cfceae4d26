"""Scenario files: a scripted flight for ``groundstation up --scenario NAME|FILE``.

A scenario is a JSON object (see ``scenarios/demo.json``)::

    name, description                 text
    vehicles                          the swarm size it was written for (``up --vehicles``
                                      must match when the formation or topology lists UAVs)
    origin                            {lat_deg, lon_deg, alt_m}: the swarm frame's origin
    takeoff_alt_m                     altitude above the origin the UAVs climb to and fly at
    formation                         {shape, spacing_m, heading_deg} with a shape of
                                      agent.maths.shapes, or {offsets_ned_m: [[n, e], ...]}
    topology                          {name} of agent.maths.topology, or {edges: [[id, id], ...]}
                                      over UAV ids 1..N
    gains, avoidance, links           fields of the bus's Gains/Avoidance/LinksSetting (each
                                      optional: absent means what the agents already run)
    route                             {waypoints_ned_m: [[n, e], ...], speed_mps}: the path of
                                      the formation's centre, flown after the V has formed
    intruders                         [{name, start_s, pos_ned_m | cross_after_s,
                                      vel_ned_mps, radius_m, duration_s}]: straight tracks;
                                      start_s counts from the start of the route, in
                                      simulated seconds; cross_after_s aims the track at the
                                      formation (see IntruderPlan)
    durations                         simulated seconds: the most each phase may take
                                      (takeoff_s, form_s, route_s, reform_s, land_s), and
                                      hover_s, the time held in formation before the route
    formed_error_m                    formation error (agent.maths.metrics) under which the
                                      shape counts as formed
    collision_distance_m              two UAVs (or a UAV and an intruder's surface) closer
                                      than this count as a collision

Every mistake is reported with the file and the field (``demo.json: route.speed_mps: must be
> 0``), and nothing is flown.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from agent.bus import payloads as pl
from agent.maths import shapes, topology
from agent.maths.avoidance import AvoidanceParams
from agent.maths.errors import MathsError
from groundstation.errors import GroundStationError

PHASES = ("takeoff_s", "form_s", "route_s", "reform_s", "land_s")
_TOP_LEVEL = {"name", "description", "vehicles", "origin", "takeoff_alt_m", "formation",
              "topology", "gains", "avoidance", "links", "route", "intruders", "durations",
              "formed_error_m", "collision_distance_m"}


class ScenarioError(GroundStationError, ValueError):
    """A scenario that cannot be found, read or flown; the message names file and field."""


@dataclass(frozen=True)
class IntruderPlan:
    """A straight intruder track, ``start_s`` simulated seconds after the route starts.

    Either ``pos_ned_m`` (where it starts) is given, or ``cross_after_s``: then it starts
    where it reaches the formation's centre that many seconds later, the formation keeping
    its velocity of that moment, so it crosses the formation however the swarm flies.
    """

    name: str
    start_s: float
    vel_ned_mps: tuple[float, float, float]
    radius_m: float
    duration_s: float
    pos_ned_m: tuple[float, float, float] | None = None
    cross_after_s: float | None = None

    def placed(self, centre_ned_m, formation_vel_ned_mps) -> "IntruderPlan":
        """This plan with its start position fixed (aimed plans: from the formation's centre
        and velocity at the start time)."""
        if self.pos_ned_m is not None:
            return self
        start = (np.asarray(centre_ned_m, dtype=float)
                 + (np.asarray(formation_vel_ned_mps, dtype=float)
                    - np.asarray(self.vel_ned_mps)) * self.cross_after_s)
        return dataclasses.replace(self, pos_ned_m=tuple(float(c) for c in start))

    def position_at(self, t_s: float) -> np.ndarray:
        """Position ``t_s`` simulated seconds after the track starts (placed plans only)."""
        return np.asarray(self.pos_ned_m) + t_s * np.asarray(self.vel_ned_mps)


@dataclass(frozen=True)
class Durations:
    takeoff_s: float
    form_s: float
    route_s: float
    reform_s: float
    land_s: float
    hover_s: float = 0.0

    @property
    def total_s(self) -> float:
        return sum(getattr(self, p) for p in PHASES) + self.hover_s


@dataclass(frozen=True)
class Scenario:
    """A validated scenario; the settings it sends are built (and checked) here."""

    name: str
    description: str
    source: str
    vehicles: int
    takeoff_alt_m: float
    origin: pl.OriginSetting
    formation: dict[str, Any]
    topology: dict[str, Any]
    gains: pl.GainsSetting | None
    avoidance: pl.AvoidanceSetting | None
    links: pl.LinksSetting | None
    route: pl.RouteSetting
    intruders: tuple[IntruderPlan, ...]
    durations: Durations
    formed_error_m: float
    collision_distance_m: float

    def formation_setting(self, n: int) -> pl.FormationSetting:
        """The formation for ``n`` UAVs (2-D offsets; the altitude is the takeoff altitude)."""
        return _formation(self.formation, n, self.takeoff_alt_m, self.source)

    def topology_setting(self, n: int) -> pl.TopologySetting:
        return _topology(self.topology, n, self.source)

    def with_shield(self, on: bool) -> "Scenario":
        """The scenario with the safety shield on or off (its avoidance setting, or the
        defaults, otherwise unchanged)."""
        if self.avoidance is not None:
            avoidance = dataclasses.replace(self.avoidance, shield=on)
        else:
            defaults = dataclasses.asdict(AvoidanceParams())
            avoidance = pl.AvoidanceSetting(shield=on, **{f.name: defaults[f.name] for f in
                                                          dataclasses.fields(pl.AvoidanceSetting)
                                                          if f.name in defaults})
        return dataclasses.replace(self, avoidance=avoidance)

    def settings(self, n: int) -> list[pl.Setting]:
        """Every setting to send before the flight, in the order agents should apply them."""
        out: list[pl.Setting] = [self.origin, self.formation_setting(n), self.topology_setting(n)]
        out += [s for s in (self.gains, self.avoidance, self.links) if s is not None]
        return out


def _err(source: str, path: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{source}: {path}: {msg}" if path else f"{source}: {msg}")


def _number(data: dict, key: str, source: str, path: str, *, gt: float | None = None,
            lo: float | None = None, default: float | None = None) -> float:
    value = data.get(key, default)
    where = f"{path}.{key}" if path else key
    if value is None:
        raise _err(source, where, "missing")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise _err(source, where, f"must be a finite number, got {value!r}")
    if gt is not None and not value > gt:
        raise _err(source, where, f"must be > {gt}, got {value}")
    if lo is not None and value < lo:
        raise _err(source, where, f"must be >= {lo}, got {value}")
    return float(value)


def _object(data: dict, key: str, source: str, required: bool = True) -> dict | None:
    value = data.get(key)
    if value is None and not required:
        return None
    if not isinstance(value, dict):
        raise _err(source, key, "missing" if value is None else "must be an object")
    return value


def _payload(cls: type, fields: dict, source: str, path: str, **extra: Any):
    """Build a bus payload from a scenario section: its own validation names the field."""
    try:
        return cls(**fields, **extra)
    except TypeError as exc:  # unknown or missing keyword
        raise _err(source, path, str(exc).replace("__init__() ", "")) from None
    except pl.PayloadError as exc:
        raise _err(source, path, str(exc)) from None


def _formation(spec: dict, n: int, alt_m: float, source: str) -> pl.FormationSetting:
    unknown = set(spec) - {"shape", "spacing_m", "heading_deg", "offsets_ned_m"}
    if unknown:
        raise _err(source, "formation", f"unknown field(s) {', '.join(sorted(unknown))}")
    heading = _number(spec, "heading_deg", source, "formation", default=0.0)
    try:
        if "offsets_ned_m" in spec:
            offsets = shapes.parse_offsets(spec["offsets_ned_m"])
            if len(offsets) != n:
                raise _err(source, "formation.offsets_ned_m",
                           f"lists {len(offsets)} UAVs, the swarm has {n}")
            shape, spacing = "custom", None
        else:
            shape = spec.get("shape")
            spacing = _number(spec, "spacing_m", source, "formation", gt=0.0)
            offsets = shapes.make_shape(str(shape), n, spacing)
    except MathsError as exc:
        raise _err(source, "formation", str(exc)) from None
    offsets = shapes.rotate_heading(offsets, heading)
    return _payload(pl.FormationSetting, {}, source, "formation", offsets_ned_m=offsets,
                    shape=shape, spacing_m=spacing, heading_deg=heading, alt_m=alt_m)


def _topology(spec: dict, n: int, source: str) -> pl.TopologySetting:
    unknown = set(spec) - {"name", "edges"}
    if unknown or len(spec) != 1:
        raise _err(source, "topology", "needs exactly one of 'name' or 'edges'")
    if "name" in spec:
        try:
            w = topology.make_topology(str(spec["name"]), n)
        except MathsError as exc:
            raise _err(source, "topology.name", str(exc)) from None
        edges = [(int(i) + 1, int(j) + 1) for i, j in topology.edges(w)]
        name = str(spec["name"])
    else:
        edges, name = spec["edges"], "custom"
    setting = _payload(pl.TopologySetting, {}, source, "topology", n=n, edges=edges, name=name)
    w = np.zeros((n, n))
    for a, b in setting.edges:
        w[a - 1, b - 1] = w[b - 1, a - 1] = 1.0
    if not topology.is_connected(w):
        raise _err(source, "topology", f"the graph over {n} UAVs is not connected: the "
                   "formation cannot converge")
    return setting


def _intruders(items: Any, source: str) -> tuple[IntruderPlan, ...]:
    if items is None:
        return ()
    if not isinstance(items, list):
        raise _err(source, "intruders", "must be a list")
    out = []
    for i, item in enumerate(items):
        path = f"intruders[{i}]"
        if not isinstance(item, dict):
            raise _err(source, path, "must be an object")
        unknown = set(item) - {"name", "start_s", "pos_ned_m", "cross_after_s", "vel_ned_mps",
                               "radius_m", "duration_s"}
        if unknown:
            raise _err(source, path, f"unknown field(s) {', '.join(sorted(unknown))}")
        if ("pos_ned_m" in item) == ("cross_after_s" in item):
            raise _err(source, path, "give exactly one of pos_ned_m (a fixed start) or "
                       "cross_after_s (aimed at the formation)")
        # the bus payload checks name, vectors and radius the way agents will
        track = _payload(pl.IntruderTrack, {}, source, path, name=item.get("name"),
                         pos_ned_m=item.get("pos_ned_m", (0.0, 0.0, 0.0)),
                         vel_ned_mps=item.get("vel_ned_mps"),
                         radius_m=item.get("radius_m", 0.0), stamp_s=0.0)
        cross = (None if "cross_after_s" not in item
                 else _number(item, "cross_after_s", source, path, gt=0.0))
        out.append(IntruderPlan(
            name=track.name, start_s=_number(item, "start_s", source, path, lo=0.0),
            vel_ned_mps=track.vel_ned_mps, radius_m=track.radius_m,
            duration_s=_number(item, "duration_s", source, path, gt=0.0),
            pos_ned_m=track.pos_ned_m if cross is None else None, cross_after_s=cross))
        if cross is not None and not np.any(track.vel_ned_mps):
            raise _err(source, f"{path}.vel_ned_mps", "an aimed intruder must move")
    names = [p.name for p in out]
    if len(set(names)) != len(names):
        raise _err(source, "intruders", "names must be unique")
    return tuple(out)


def parse_scenario(data: Any, source: str = "<scenario>") -> Scenario:
    """Validate a scenario's JSON object; ScenarioError names the first bad field."""
    if not isinstance(data, dict):
        raise _err(source, "", "a scenario is a JSON object")
    unknown = set(data) - _TOP_LEVEL
    if unknown:
        raise _err(source, "", f"unknown field(s) {', '.join(sorted(unknown))}")
    vehicles = data.get("vehicles")
    if isinstance(vehicles, bool) or not isinstance(vehicles, int) or not 1 <= vehicles <= 254:
        raise _err(source, "vehicles", f"must be an integer 1..254, got {vehicles!r}")
    alt_m = _number(data, "takeoff_alt_m", source, "", gt=0.0)
    origin = _payload(pl.OriginSetting, _object(data, "origin", source), source, "origin")
    formation = _object(data, "formation", source)
    topo = _object(data, "topology", source)
    optional = {}
    for key, cls in (("gains", pl.GainsSetting), ("avoidance", pl.AvoidanceSetting),
                     ("links", pl.LinksSetting)):
        section = _object(data, key, source, required=False)
        optional[key] = None if section is None else _payload(cls, section, source, key)
    route_spec = _object(data, "route", source)
    route = _payload(pl.RouteSetting, route_spec, source, "route")
    if not route.waypoints_ned_m:
        raise _err(source, "route.waypoints_ned_m", "needs at least one waypoint")
    if not route.speed_mps > 0:
        raise _err(source, "route.speed_mps", f"must be > 0, got {route.speed_mps}")
    dur = _object(data, "durations", source)
    unknown = set(dur) - set(PHASES) - {"hover_s"}
    if unknown:
        raise _err(source, "durations", f"unknown field(s) {', '.join(sorted(unknown))}")
    durations = Durations(**{p: _number(dur, p, source, "durations", gt=0.0) for p in PHASES},
                          hover_s=_number(dur, "hover_s", source, "durations", lo=0.0,
                                          default=0.0))
    scenario = Scenario(
        name=str(data.get("name", Path(source).stem)), description=str(data.get("description", "")),
        source=source, vehicles=vehicles, takeoff_alt_m=alt_m, origin=origin,
        formation=formation, topology=topo, route=route, intruders=_intruders(
            data.get("intruders"), source), durations=durations,
        formed_error_m=_number(data, "formed_error_m", source, "", gt=0.0),
        collision_distance_m=_number(data, "collision_distance_m", source, "", gt=0.0),
        **optional)
    # build the swarm-size dependent settings once now, so their mistakes show before a flight
    scenario.settings(vehicles)
    return scenario


def builtin_names() -> list[str]:
    """Scenarios shipped with the package (``groundstation/scenarios/*.json``)."""
    folder = resources.files("groundstation") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".json"))


def load_scenario(name_or_path: str) -> Scenario:
    """A shipped scenario by name (``demo``) or a scenario file by path."""
    text_path = str(name_or_path)
    if text_path in builtin_names():
        resource = resources.files("groundstation") / "scenarios" / f"{text_path}.json"
        text, source = resource.read_text(), f"{text_path}.json"
    else:
        path = Path(text_path)
        if not path.is_file():
            raise ScenarioError(f"no scenario {text_path!r}: not a file, and the shipped ones "
                                f"are {', '.join(builtin_names())}")
        try:
            text, source = path.read_text(), str(path)
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"cannot read scenario {path}: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{source}: not valid JSON: line {exc.lineno} column {exc.colno}: "
                            f"{exc.msg}") from None
    return parse_scenario(data, source)
