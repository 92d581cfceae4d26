"""Bus settings -> one validated controller configuration; a bad setting never replaces a good one.

The ground station publishes each kind of setting separately (origin, formation, topology,
gains, avoidance, links, route, flight). An agent runs one :class:`ControllerConfig` built from
the newest accepted setting of every kind plus defaults for the kinds nobody has set yet.

A setting is checked twice:

1. on its own: everything the payload validator cannot know (a topology that is not
   connected, phi's that do not sum to 1, a route that cannot be flown, ...). A setting that
   fails is rejected for good.
2. together with everything else the agent would then run: offsets for this agent's id, the
   topology and the formation over the same UAVs, gains stable for the topology (the exact
   spectral radius of the closed loop, Theorem III.1's test made exact), flight commands that
   name known UAVs. A setting that fails is rejected now, but kept as *pending*: the ground
   station changes related kinds one message at a time (a formation of 7 then a topology of 7),
   so the next setting that makes the combination sound brings it in.

A rejection is logged with its reason and counted; the agent keeps flying on what it ran.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from agent.bus.payloads import (
    DEFAULT_SHIELD_LAG_S,
    AvoidanceSetting,
    FlightSetting,
    FormationSetting,
    GainsSetting,
    LinksSetting,
    OriginSetting,
    RouteSetting,
    Setting,
    TopologySetting,
)
from agent.errors import AgentError
from agent.maths.algorithm1 import Gains
from agent.maths.avoidance import AvoidanceParams
from agent.maths.errors import MathsError
from agent.maths.formation import formation_input
from agent.maths.limits import VehicleLimits
from agent.maths.links import LinkProfile
from agent.maths.shield import ShieldParams
from agent.maths.stability import analyse, laplacian_spectrum, spectral_radius
from agent.maths.topology import is_connected, make_topology
from agent.route import Route, RouteError
from agent.slots import DEFAULT_DELTA_FRACTION

log = logging.getLogger(__name__)

#: The paper's formation gains and period (Section IV-A) until the ground station sets others.
DEFAULT_GAINS = Gains(0.4, 0.39)
DEFAULT_SIGMA_S = 0.5
#: The shield flies unless an avoidance setting turns it off: the collision distance of two
#: default body radii, the lag of the payload's default.
DEFAULT_SHIELD = ShieldParams(safety_distance_m=2 * AvoidanceParams().body_radius_m,
                              lag_s=DEFAULT_SHIELD_LAG_S)
#: Weight of the virtual route leader in every UAV's row of W (a pinning gain): small, so
#: the formation's own links dominate, and checked for stability with the topology.
LEADER_WEIGHT = 0.2
#: What a multirotor of this stack can fly (simvehicle's and typical ArduCopter defaults).
DEFAULT_LIMITS = VehicleLimits(max_speed_mps=8.0, max_accel_mps2=3.0, max_climb_mps=2.5,
                               max_descent_mps=1.5, geofence_radius_m=2000.0, min_alt_m=2.0)


class SettingRejected(AgentError, ValueError):
    """A setting this agent will not run, with the reason."""


@dataclass(frozen=True, eq=False)
class ControllerConfig:
    """Everything one agent's control step needs, already checked to be sound together.

    ``offsets_m`` row i is UAV id i+1 (docs/architecture.md); ``w`` is over the same ids.
    ``origin`` is None until the ground station sets one (the agent cannot fly formation
    before: positions on the bus are relative to it). ``formation_alt_m`` is the altitude
    above the origin a 2-D formation flies at (None: keep the altitude formation flight began
    at). ``links_epoch_s`` is when slot 0 of the link model began (wall seconds);
``step_epoch_s`` and ``step_delay_fraction`` place the synchronous step's slots
(agent.slots).
    """

    own_id: int
    origin: tuple[float, float, float] | None = None
    offsets_m: np.ndarray | None = None
    formation_alt_m: float | None = None
    w: np.ndarray | None = None
    topology_explicit: bool = False
    gains: Gains = DEFAULT_GAINS
    sigma_s: float = DEFAULT_SIGMA_S
    avoidance: AvoidanceParams = field(default_factory=AvoidanceParams)
    shield: ShieldParams | None = DEFAULT_SHIELD  # None: Algorithm 1's command flies as it is
    sensing_range_m: float | None = None  # intruders beyond are not sensed (None: all)
    links: LinkProfile = field(default_factory=LinkProfile)
    slot_s: float | None = None
    links_epoch_s: float = 0.0
    step_epoch_s: float = 0.0  # the slot grid's epoch: when the gains setting was made
    step_delay_fraction: float = DEFAULT_DELTA_FRACTION
    route: Route | None = None
    flight: FlightSetting | None = None
    limits: VehicleLimits = DEFAULT_LIMITS

    @property
    def n(self) -> int:
        return 0 if self.offsets_m is None else len(self.offsets_m)

    @property
    def dim(self) -> int:
        return 2 if self.offsets_m is None else self.offsets_m.shape[1]

    @property
    def row(self) -> int:
        return self.own_id - 1

    @property
    def can_fly_formation(self) -> bool:
        return self.origin is not None and self.offsets_m is not None and self.w is not None

    @property
    def slot_length_s(self) -> float:
        """Link-model slot in simulated seconds (the control period unless set)."""
        return self.slot_s if self.slot_s is not None else self.sigma_s


def _revision_s(setting: Setting) -> float:
    return setting.revision * 1e-9


# --- each kind on its own -----------------------------------------------------------------


def _origin(cfg: ControllerConfig, s: OriginSetting) -> ControllerConfig:
    return replace(cfg, origin=(s.lat_deg, s.lon_deg, s.alt_m))


def _formation(cfg: ControllerConfig, s: FormationSetting) -> ControllerConfig:
    offsets = np.array(s.offsets_ned_m, dtype=float)
    offsets.setflags(write=False)
    return replace(cfg, offsets_m=offsets, formation_alt_m=s.alt_m)


def _topology(cfg: ControllerConfig, s: TopologySetting) -> ControllerConfig:
    w = np.zeros((s.n, s.n))
    for a, b in s.edges:
        w[a - 1, b - 1] = w[b - 1, a - 1] = 1.0
    if not is_connected(w):
        raise SettingRejected(f"topology {s.name!r} over {s.n} UAVs is not connected: "
                              "the formation could never agree")
    w.setflags(write=False)
    return replace(cfg, w=w, topology_explicit=True)


def _gains(cfg: ControllerConfig, s: GainsSetting) -> ControllerConfig:
    if not (0.0 < s.k1 and 0.0 < s.k2):
        raise SettingRejected(f"gains k1={s.k1}, k2={s.k2}: both must be positive")
    return replace(cfg, gains=Gains(s.k1, s.k2), sigma_s=s.sigma_s, step_epoch_s=_revision_s(s),
                   step_delay_fraction=s.step_delay_fraction)


def _avoidance(cfg: ControllerConfig, s: AvoidanceSetting) -> ControllerConfig:
    params = AvoidanceParams(**s.body(exclude=s.NOT_PARAMS))  # checks the phi's
    if params.c0_m >= params.c_m:
        raise SettingRejected(f"avoidance c0={params.c0_m} m must be below c={params.c_m} m")
    shield = None
    if s.shield:
        shield = ShieldParams(safety_distance_m=s.safety_distance_m or 2 * params.body_radius_m,
                              lag_s=s.shield_lag_s)
    return replace(cfg, avoidance=params, sensing_range_m=s.sensing_range_m, shield=shield)


def _links(cfg: ControllerConfig, s: LinksSetting) -> ControllerConfig:
    profile = LinkProfile.from_dict(s.body(exclude=("slot_s",)))
    if profile.schedule == "assumption1" and not profile.meets_assumption1:
        log.warning("links: kappa=%d with T=%d (or extra loss) does not meet Assumption 1; "
                    "convergence is not guaranteed", profile.kappa_slots, profile.interval_slots)
    return replace(cfg, links=profile, slot_s=s.slot_s, links_epoch_s=_revision_s(s))


def _route(cfg: ControllerConfig, s: RouteSetting) -> ControllerConfig:
    if not s.waypoints_ned_m:
        return replace(cfg, route=None)  # an empty route withdraws the route
    try:
        route = Route(np.array(s.waypoints_ned_m), s.speed_mps, start_s=_revision_s(s))
    except RouteError as exc:
        raise SettingRejected(f"route: {exc}") from None
    return replace(cfg, route=route)


def _flight(cfg: ControllerConfig, s: FlightSetting) -> ControllerConfig:
    return replace(cfg, flight=s)


_APPLY = {
    "origin": _origin, "formation": _formation, "topology": _topology, "gains": _gains,
    "avoidance": _avoidance, "links": _links, "route": _route, "flight": _flight,
}


# --- the combination ----------------------------------------------------------------------


def check_config(cfg: ControllerConfig) -> ControllerConfig:
    """``cfg`` with its default topology filled in, or SettingRejected saying what is unsound."""
    if cfg.offsets_m is None:
        return cfg
    n = cfg.n
    if not 1 <= cfg.own_id <= n:
        raise SettingRejected(f"UAV id {cfg.own_id} has no offset in a formation of {n} UAVs")
    if cfg.dim == 3 and cfg.route is not None and cfg.route.waypoints_ned_m.shape[1] != 3:
        raise SettingRejected("a 3-D formation needs a 3-D route")
    if cfg.w is None or (not cfg.topology_explicit and len(cfg.w) != n):
        # Nobody set a topology: the paper's rule over the V's order (row 0 links rows 1 and
        # 2, row i links row i+2), connected for every n.
        w = make_topology("paper", n)
        w.setflags(write=False)
        cfg = replace(cfg, w=w)
    if len(cfg.w) != n:
        raise SettingRejected(f"topology is over {len(cfg.w)} UAVs but the formation has {n}")
    k1, k2 = cfg.gains
    if n > 1:
        a = analyse(cfg.w, cfg.sigma_s, k1, k2)
        if not a.stable:
            raise SettingRejected(
                f"gains k1={k1:g}, k2={k2:g}, sigma={cfg.sigma_s:g} s are unstable for this "
                f"topology: closed-loop spectral radius {a.spectral_radius:.4f} >= 1")
    if cfg.route is not None:
        # Pinning every UAV to the leader shifts the Laplacian's spectrum by LEADER_WEIGHT.
        eig = laplacian_spectrum(cfg.w) + LEADER_WEIGHT
        radius = spectral_radius(eig, cfg.sigma_s, k1, k2)
        if radius >= 1.0:
            raise SettingRejected(f"gains are unstable when following a route (radius {radius:.4f})")
    if cfg.flight is not None:
        unknown = sorted(i for i in cfg.flight.ids if i > n)
        if unknown:
            raise SettingRejected(f"flight command {cfg.flight.action!r} names unknown UAV id(s) "
                                  f"{unknown} (the formation has {n})")
    return cfg


def leader_input(cfg: ControllerConfig, x, v, leader_pos, leader_vel) -> np.ndarray:
    """The virtual leader's pull on this UAV: row 0 of (12) over {this UAV, leader}, the
    leader carrying the formation frame's origin (offset 0) and weight LEADER_WEIGHT."""
    # np.array of the two rows, not vstack: the same (2, dim) arrays at a third of the cost
    f = np.array([cfg.offsets_m[cfg.row], np.zeros(cfg.dim)])
    xs = np.array([x, leader_pos], dtype=float)
    vs = np.array([v, leader_vel], dtype=float)
    return formation_input(xs, vs, f, _LEADER_W, *cfg.gains)[0]


_LEADER_W = np.array([[0.0, LEADER_WEIGHT], [LEADER_WEIGHT, 0.0]])
_LEADER_W.flags.writeable = False


class SettingsApplier:
    """Holds the configuration the agent runs and turns incoming settings into it."""

    def __init__(self, own_id: int) -> None:
        self.config = check_config(ControllerConfig(own_id=own_id))
        self.running: dict[str, Setting] = {}
        self._pending: dict[str, Setting] = {}
        self.applied = 0
        self.rejected = 0
        self.last_rejection = ""

    def offer(self, setting: Setting) -> bool:
        """Apply ``setting`` if newer and sound (with what else is pending); True when it runs."""
        kind = setting.KIND
        current = self.running.get(kind)
        if current is not None and setting.revision <= current.revision:
            return False
        pending = self._pending.get(kind)
        if pending is not None and setting.revision <= pending.revision:
            return False
        try:
            _APPLY[kind](ControllerConfig(own_id=self.config.own_id), setting)
        except (SettingRejected, RouteError, MathsError) as exc:
            return self._reject(setting, str(exc), keep_pending=False)
        self._pending[kind] = setting
        # Everything pending together first (a formation of 7 waiting for its topology of 7),
        # then this setting alone, so one unsound pending setting never blocks sound ones.
        reason = ""
        for batch in (dict(self._pending), {kind: setting}):
            try:
                cfg = self.config
                for k in sorted(batch, key=lambda k: batch[k].revision):
                    cfg = _APPLY[k](cfg, batch[k])
                cfg = check_config(cfg)
            except (SettingRejected, RouteError, MathsError) as exc:
                reason = str(exc)
                continue
            self.config = cfg
            self.running.update(batch)
            for k in batch:
                self._pending.pop(k, None)
            self.applied += len(batch)
            log.info("applied settings %s", ", ".join(f"{k}@{batch[k].revision}" for k in batch))
            return True
        return self._reject(setting, reason, keep_pending=True)

    def _reject(self, setting: Setting, reason: str, *, keep_pending: bool) -> bool:
        if not keep_pending:
            self._pending.pop(setting.KIND, None)
        self.rejected += 1
        self.last_rejection = f"{setting.KIND}@{setting.revision} from {setting.sender}: {reason}"
        log.warning("rejected setting %s; still flying on the last good settings%s",
                    self.last_rejection, " (kept pending: a related setting may complete it)"
                    if keep_pending else "")
        return False

    def revisions(self) -> dict[str, int]:
        return {k: s.revision for k, s in self.running.items()}
