"""Lock-step swarm simulator: N UAVs in one process, one Algorithm 1 step for all per slot.

This is the reference the distributed stack is compared against: it calls the same
``agent.maths.algorithm1.control_step`` as every agent, on the whole swarm at once, with the
paper's model (1): x(t+1) = x(t) + sigma v(t), v(t+1) = the clamped v(t) + sigma u(t).
W(t) comes from the link model (a pure function of seed, link and slot, as in the agents).
Everything random derives from the seed, so a run is reproducible.

Scenarios (Section IV):
- ``fixed`` (IV-A): random initial positions and velocities, fixed W.
- ``switching`` (IV-B): the same over an Assumption-1 schedule (T = 4 slots, kappa = 2).
- ``intruder`` (IV-C): the swarm flies north in formation; an obstacle crosses its path from
  east to west; UAVs within c switch to avoidance, then re-form.

With ``SimConfig.shield`` set, every step's command passes through the safety shield
(agent.maths.shield) after Algorithm 1, as on every agent; ``shield=None`` flies (17) alone,
the paper's behaviour. The shield predicts one period ahead under model (1) (x(t+1) is
already decided) and none under "commanded" (x(t+1) depends on the command); it brakes within
the config's limits, or agent.settings.DEFAULT_LIMITS where the scenario has none (IV-A, IV-B).

Each step builds one neighbour index of the positions (agent.maths.neighbours): one k-d tree
whose pair search, out to where a shield constraint or a crowding threat can count at the
swarm's velocity spread, serves the controller, the shield and the metrics. The cost per
UAV-step stays flat with the swarm's size (bench/bench_lockstep.py).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy import sparse

from agent.maths import metrics
from agent.maths.algorithm1 import Gains, Obstacles, control_step
from agent.maths.avoidance import AvoidanceParams
from agent.maths.limits import VehicleLimits
from agent.maths.links import LinkProfile, masked_adjacency
from agent.maths.neighbours import NeighbourIndex
from agent.maths.shield import ShieldParams, pair_search_radius_m, shield
from agent.maths.stability import MODELS, laplacian_spectrum, spectral_radius
from agent.maths.topology import edges as topology_edges
from agent.maths.topology import validate_adjacency
from agent.settings import DEFAULT_LIMITS
from groundstation.errors import GroundStationError

SCENARIOS = ("fixed", "switching", "intruder")
DEFAULT_TOLERANCE_M = 0.1
SPARSE_FROM_N = 64  # larger swarms step with a sparse W (same numbers, far fewer operations)


class SimError(GroundStationError, ValueError):
    """A simulation that cannot be set up from the options given."""


@dataclass(frozen=True)
class ScenarioDefaults:
    steps: int
    sigma: float
    gains: str  # "K1,K2" or "auto"
    topology: str
    knn_k: int = 4


# The paper's settings (sigma = 0.5, K = [0.4, 0.39], the V over the Fig. 4 graph) for IV-A and
# IV-B. For IV-C the paper's path graph folds: once the intruder has split an arm, UAVs whose
# slots lie through each other are held apart by a_i3 and the chain cannot unfold (formation
# error stalls near 8 m in most seeds); over the 4-nearest-neighbour graph of the V with
# designed gains the swarm re-forms. The paper's sigma = 1 with K = [0.4, 0.39] is unstable on
# the path graph (exact radius 1.019; the paper's own condition sigma k1 < k2 fails too).
SCENARIO_DEFAULTS = {
    "fixed": ScenarioDefaults(steps=1500, sigma=0.5, gains="0.4,0.39", topology="paper"),
    "switching": ScenarioDefaults(steps=2000, sigma=0.5, gains="0.4,0.39", topology="paper"),
    "intruder": ScenarioDefaults(steps=600, sigma=0.5, gains="auto", topology="knn"),
}


@dataclass(frozen=True, eq=False)
class Intruder:
    """An obstacle flying a straight line: position start_m + vel_mps * t (t in seconds)."""

    start_m: np.ndarray
    vel_mps: np.ndarray
    radius_m: float = 1.0


@dataclass(frozen=True, eq=False)
class SimConfig:
    offsets: np.ndarray  # (N, dim) formation offsets f
    w: np.ndarray  # (N, N) adjacency of the configured topology
    x0: np.ndarray  # (N, dim) initial positions
    v0: np.ndarray  # (N, dim) initial velocities
    sigma: float
    gains: Gains
    steps: int
    seed: int = 0
    links: LinkProfile = field(default_factory=LinkProfile)
    avoidance: AvoidanceParams | None = None
    limits: VehicleLimits | None = None
    intruders: tuple[Intruder, ...] = ()
    tolerance_m: float = DEFAULT_TOLERANCE_M  # formation error counted as converged
    collision_distance_m: float = 1.0  # UAV-UAV centre distance counted as a collision
    body_radius_m: float = 0.5  # UAV radius, for UAV-intruder collisions
    scenario: str = "custom"
    # "paper": x(t+1) = x(t) + sigma v(t), model (1); "commanded": x(t+1) = x(t) + sigma v(t+1),
    # what a vehicle flying each velocity setpoint for a period does (agent.maths.stability)
    model: str = "paper"
    shield: ShieldParams | None = None  # None: Algorithm 1's command flies as it is

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise SimError(f"model must be one of {MODELS}, got {self.model!r}")
        f = np.asarray(self.offsets, dtype=float)
        if f.ndim != 2 or f.shape[0] < 1 or f.shape[1] not in (2, 3):
            raise SimError(f"offsets must be (N, 2) or (N, 3), got shape {f.shape}")
        for name in ("x0", "v0"):
            if np.shape(getattr(self, name)) != f.shape:
                raise SimError(f"{name} must have the offsets' shape {f.shape}")
        if not (self.sigma > 0 and math.isfinite(self.sigma)):
            raise SimError(f"sigma must be positive, got {self.sigma}")
        if isinstance(self.steps, bool) or not isinstance(self.steps, (int, np.integer)) or self.steps < 0:
            raise SimError(f"steps must be a whole number >= 0, got {self.steps!r}")
        for name in ("tolerance_m", "collision_distance_m", "body_radius_m"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise SimError(f"{name} must be positive, got {value}")


@dataclass(frozen=True, eq=False)
class SimResult:
    config: SimConfig
    time_s: np.ndarray  # (T+1,)
    positions: np.ndarray  # (T+1, N, dim)
    velocities: np.ndarray  # (T+1, N, dim)
    avoid: np.ndarray  # (T+1, N) bool: the controller each UAV ran at that step (last: none)
    intruder_pos: np.ndarray  # (T+1, M, dim)
    formation_error: np.ndarray  # (T+1,) metres
    velocity_disagreement: np.ndarray  # (T+1,) m/s
    aggregation: np.ndarray  # (T+1,) metres, C(t) of Section III-B
    min_separation: np.ndarray  # (T+1,) metres, UAV-UAV centre distance
    min_intruder_distance: np.ndarray  # (T+1,) metres, UAV centre to intruder surface
    links_up_fraction: np.ndarray  # (T,) share of W's links up at each slot
    collision_pairs: int  # distinct UAV-UAV pairs that ever came within collision_distance_m
    intruder_collisions: int  # distinct UAV-intruder pairs that ever touched
    shield_active: np.ndarray  # (T+1, N) bool: the shield changed that UAV's command (last: none)
    shield_infeasible: np.ndarray  # (T+1, N) bool: ... and could not meet its constraints: braked
    safety_pairs: int  # distinct UAV-UAV pairs that ever came within the shield's safety distance

    def converged_step(self) -> int | None:
        """First step after which the formation error stays below the tolerance."""
        below = self.formation_error < self.config.tolerance_m
        if not below[-1]:
            return None
        above = np.flatnonzero(~below)
        return int(above[-1] + 1) if len(above) else 0

    def summary(self) -> dict:
        cfg = self.config

        def finite(value: float) -> float | None:
            return None if not math.isfinite(value) else float(value)

        return {
            "scenario": cfg.scenario,
            "vehicles": int(cfg.offsets.shape[0]),
            "dim": int(cfg.offsets.shape[1]),
            "steps": int(cfg.steps),
            "sigma": float(cfg.sigma),
            "gains": [float(cfg.gains.k1), float(cfg.gains.k2)],
            "seed": int(cfg.seed),
            "model": cfg.model,
            "tolerance_m": float(cfg.tolerance_m),
            "converged_step": self.converged_step(),
            "final_formation_error": float(self.formation_error[-1]),
            "final_velocity_disagreement": float(self.velocity_disagreement[-1]),
            "min_separation_m": finite(float(np.min(self.min_separation))),
            "min_intruder_distance_m": finite(float(np.min(self.min_intruder_distance)))
            if cfg.intruders else None,
            "collisions": int(self.collision_pairs + self.intruder_collisions),
            "uav_collisions": int(self.collision_pairs),
            "intruder_collisions": int(self.intruder_collisions),
            "max_aggregation": float(np.max(self.aggregation)),
            "avoiding_steps": int(np.count_nonzero(self.avoid.any(axis=1))),
            "shield": "on" if cfg.shield is not None else "off",
            "safety_distance_m": float(cfg.shield.safety_distance_m) if cfg.shield is not None else None,
            "pairs_below_safety_distance": int(self.safety_pairs) if cfg.shield is not None else None,
            "shield_interventions": int(np.count_nonzero(self.shield_active)),
            "shield_infeasible_steps": int(np.count_nonzero(self.shield_infeasible.any(axis=1))),
            "mean_links_up": float(np.mean(self.links_up_fraction)) if len(self.links_up_fraction) else 1.0,
        }


def _intruder_state(intruders: tuple[Intruder, ...], t_s: float, dim: int) -> Obstacles:
    if not intruders:
        return Obstacles.none(dim)
    pos = np.array([np.asarray(i.start_m, float) + np.asarray(i.vel_mps, float) * t_s for i in intruders])
    vel = np.array([np.asarray(i.vel_mps, float) for i in intruders])
    return Obstacles(pos, vel, np.array([i.radius_m for i in intruders]))


def run_lockstep(config: SimConfig, w_of_slot=None) -> SimResult:
    """Run ``config.steps`` lock-step slots. ``w_of_slot(slot) -> W(t)`` overrides the link
    model (tests use it to impose a schedule)."""
    f = np.asarray(config.offsets, dtype=float)
    n, dim = f.shape
    w = validate_adjacency(config.w, n)
    link_i, link_j = topology_edges(w).T if n > 1 else (np.zeros(0, int), np.zeros(0, int))
    links_total = max(np.count_nonzero(w), 1)
    w_run = sparse.csr_matrix(w) if n >= SPARSE_FROM_N else w
    rng = np.random.default_rng(config.seed)
    steps = int(config.steps)

    x = np.array(config.x0, dtype=float).reshape(n, dim)
    v = np.array(config.v0, dtype=float).reshape(n, dim)
    positions = np.empty((steps + 1, n, dim))
    velocities = np.empty((steps + 1, n, dim))
    avoid_log = np.zeros((steps + 1, n), dtype=bool)
    m = len(config.intruders)
    intruder_pos = np.empty((steps + 1, m, dim))
    err = np.empty(steps + 1)
    vdis = np.empty(steps + 1)
    agg = np.empty(steps + 1)
    sep = np.empty(steps + 1)
    idist = np.full(steps + 1, np.inf)
    links_up = np.empty(steps)
    close_codes: list[np.ndarray] = []  # i * n + j of each pair closer than the collision distance
    safety_codes: list[np.ndarray] = []  # ... closer than the shield's safety distance
    shield_active = np.zeros((steps + 1, n), dtype=bool)
    shield_infeasible = np.zeros((steps + 1, n), dtype=bool)
    shield_params = config.shield
    if shield_params is not None and shield_params.latency_s is None:
        shield_params = replace(shield_params, latency_s=config.sigma if config.model == "paper" else 0.0)
    shield_limits = config.limits if config.limits is not None else DEFAULT_LIMITS
    hit_intruder = np.zeros((n, m), dtype=bool)
    avoid = np.zeros(n, dtype=bool)

    def record(t: int, obstacles: Obstacles, neighbours: NeighbourIndex) -> None:
        positions[t], velocities[t] = x, v
        intruder_pos[t] = obstacles.pos_m
        err[t] = metrics.formation_error(x, f)
        vdis[t] = metrics.velocity_disagreement(v)
        agg[t] = metrics.aggregation_coefficient(x)
        sep[t] = metrics.min_separation(x, neighbours)
        pairs = metrics.close_pairs(x, config.collision_distance_m, neighbours)
        close_codes.append(pairs[:, 0] * n + pairs[:, 1])
        if shield_params is not None:
            pairs = metrics.close_pairs(x, shield_params.safety_distance_m, neighbours)
            safety_codes.append(pairs[:, 0] * n + pairs[:, 1])
        if m:
            surface = np.linalg.norm(x[:, None, :] - obstacles.pos_m[None], axis=2) - obstacles.radius_m
            idist[t] = surface.min()
            hit_intruder[:] |= surface < config.body_radius_m

    for t in range(steps):
        obstacles = _intruder_state(config.intruders, t * config.sigma, dim)
        # one k-d tree a step, for the controller, the shield and the metrics
        neighbours = NeighbourIndex(x)
        if shield_params is not None:  # the shield's pairs reach farthest: one search serves all
            neighbours.pairs(pair_search_radius_m(v, shield_params, shield_limits, config.sigma,
                                                  neighbours=neighbours))
        if w_of_slot is not None:
            w_t = np.asarray(w_of_slot(t), dtype=float)
        else:
            w_t = masked_adjacency(config.links, w_run, link_i, link_j, t, x)
        links_up[t] = (w_t.count_nonzero() if sparse.issparse(w_t) else np.count_nonzero(w_t)) / links_total
        step = control_step(x, v, f, w_t, avoid, obstacles, config.gains, config.avoidance,
                            config.limits, config.sigma, rng, neighbours=neighbours)
        avoid = step.avoid
        avoid_log[t] = avoid
        v_cmd = step.v_cmd
        if shield_params is not None:
            safe = shield(x, v, v_cmd, obstacles.pos_m, obstacles.vel_mps, obstacles.radius_m,
                          shield_params, shield_limits, config.sigma, neighbours=neighbours)
            v_cmd, shield_active[t], shield_infeasible[t] = safe.v_cmd, safe.intervened, safe.infeasible
        record(t, obstacles, neighbours)  # x(t), v(t), with the pairs the step searched
        x = x + config.sigma * (v if config.model == "paper" else v_cmd)
        v = v_cmd
    record(steps, _intruder_state(config.intruders, steps * config.sigma, dim), NeighbourIndex(x))

    return SimResult(
        config=config, time_s=np.arange(steps + 1) * config.sigma, positions=positions,
        velocities=velocities, avoid=avoid_log, intruder_pos=intruder_pos, formation_error=err,
        velocity_disagreement=vdis, aggregation=agg, min_separation=sep,
        min_intruder_distance=idist, links_up_fraction=links_up,
        collision_pairs=len(np.unique(np.concatenate(close_codes))),
        intruder_collisions=int(np.count_nonzero(hit_intruder)),
        shield_active=shield_active, shield_infeasible=shield_infeasible,
        safety_pairs=len(np.unique(np.concatenate(safety_codes))) if safety_codes else 0,
    )


def random_start(offsets: np.ndarray, rng: np.random.Generator,
                 speed_mps: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Orderless initial states (Section IV-A: "randomly generated"): positions uniform in a box
    twice the formation's size (at least 10 m across) about the origin, velocities uniform in
    [-speed, speed] per axis."""
    n, dim = offsets.shape
    half = max(float(np.max(np.abs(offsets - offsets.mean(axis=0)))) * 2.0, 5.0)
    x0 = rng.uniform(-half, half, size=(n, dim))
    v0 = rng.uniform(-speed_mps, speed_mps, size=(n, dim))
    return x0, v0


@dataclass(frozen=True)
class IntruderScenario:
    """Knobs of the intruder scenario (IV-C)."""

    cruise_mps: float = 2.0  # the formation's speed, heading north
    intruder_speed_mps: float = 4.0  # crossing east -> west
    intruder_radius_m: float = 1.0
    cross_fraction: float = 0.25  # when (share of the run) the intruder crosses the path

    def __post_init__(self) -> None:
        for name in ("cruise_mps", "intruder_speed_mps", "intruder_radius_m", "cross_fraction"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise SimError(f"intruder scenario {name} must be a number >= 0, got {value!r}")
        if self.intruder_speed_mps <= 0:
            raise SimError("the intruder must move (intruder_speed_mps > 0)")


def build_config(scenario: str, offsets: np.ndarray, w: np.ndarray, sigma: float, gains: Gains,
                 steps: int, seed: int, links: LinkProfile | None = None,
                 avoidance: AvoidanceParams | None = None, limits: VehicleLimits | None = None,
                 intruder: IntruderScenario = IntruderScenario(),
                 tolerance_m: float = DEFAULT_TOLERANCE_M, model: str = "paper",
                 shield: ShieldParams | None = None) -> SimConfig:
    """A SimConfig for one of the paper's scenarios (see the module docstring)."""
    offsets = np.asarray(offsets, dtype=float)
    n, dim = offsets.shape
    rng = np.random.default_rng([seed, 1])  # initial states: a stream apart from the run's
    links = links if links is not None else LinkProfile(seed=seed)
    if scenario in ("fixed", "switching"):
        x0, v0 = random_start(offsets, rng)
        if scenario == "switching" and links.schedule == "none":
            links = replace(links, schedule="assumption1", interval_slots=4, kappa_slots=2)
        return SimConfig(offsets=offsets, w=w, x0=x0, v0=v0, sigma=sigma, gains=gains,
                         steps=steps, seed=seed, links=links, avoidance=avoidance,
                         limits=limits, tolerance_m=tolerance_m, scenario=scenario, model=model,
                         shield=shield)
    if scenario == "intruder":
        heading = np.zeros(dim)
        heading[0] = 1.0
        v0 = np.tile(heading * intruder.cruise_mps, (n, 1))
        x0 = offsets - offsets.mean(axis=0)
        t_cross = intruder.cross_fraction * steps * sigma
        crossing = heading * intruder.cruise_mps * t_cross  # where the formation's centre will be
        west = np.zeros(dim)
        west[1] = -1.0
        start = crossing - west * intruder.intruder_speed_mps * t_cross
        body = Intruder(start_m=start, vel_mps=west * intruder.intruder_speed_mps,
                        radius_m=intruder.intruder_radius_m)
        avoidance = avoidance if avoidance is not None else AvoidanceParams()
        limits = limits if limits is not None else VehicleLimits(max_speed_mps=8.0, max_accel_mps2=4.0)
        return SimConfig(offsets=offsets, w=w, x0=x0, v0=v0, sigma=sigma, gains=gains,
                         steps=steps, seed=seed, links=links, avoidance=avoidance,
                         limits=limits, intruders=(body,), tolerance_m=tolerance_m,
                         body_radius_m=avoidance.body_radius_m,
                         collision_distance_m=2 * avoidance.body_radius_m, scenario=scenario,
                         model=model, shield=shield)
    raise SimError(f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")


def write_run(result: SimResult, out_dir) -> list[Path]:
    """Write a run to ``out_dir``: ``run.npz`` (every array), ``metrics.csv`` (one row per step),
    ``summary.json`` and the PNG figures; returns the paths written."""
    from groundstation import plots  # matplotlib only when figures are wanted

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = result.config
    summary = result.summary()
    radius = spectral_radius(laplacian_spectrum(cfg.w), cfg.sigma, cfg.gains.k1, cfg.gains.k2, cfg.model)
    summary["predicted_spectral_radius"] = radius
    links = np.stack(np.nonzero(np.triu(cfg.w, k=1)), axis=1)
    written = [out / "run.npz", out / "metrics.csv", out / "summary.json"]
    np.savez_compressed(
        written[0], time_s=result.time_s, positions=result.positions,
        velocities=result.velocities, avoid=result.avoid, intruder_pos=result.intruder_pos,
        intruder_radius_m=np.array([i.radius_m for i in cfg.intruders]),
        offsets=cfg.offsets, w=cfg.w, formation_error=result.formation_error,
        velocity_disagreement=result.velocity_disagreement, aggregation=result.aggregation,
        min_separation=result.min_separation, min_intruder_distance=result.min_intruder_distance,
        links_up_fraction=result.links_up_fraction)
    with open(written[1], "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["step", "time_s", "formation_error_m", "velocity_disagreement_mps",
                         "aggregation_m", "min_separation_m", "min_intruder_distance_m",
                         "avoiding", "links_up_fraction"])
        up = np.append(result.links_up_fraction, np.nan)
        for t in range(len(result.time_s)):
            writer.writerow([t, f"{result.time_s[t]:.3f}", f"{result.formation_error[t]:.6g}",
                             f"{result.velocity_disagreement[t]:.6g}", f"{result.aggregation[t]:.6g}",
                             f"{result.min_separation[t]:.6g}", f"{result.min_intruder_distance[t]:.6g}",
                             int(result.avoid[t].sum()), f"{up[t]:.4g}"])
    written[2].write_text(json.dumps(summary, indent=2) + "\n")

    label = {"fixed": " over a fixed topology", "switching": " over switching topologies",
             "intruder": " with a mobile obstacle"}.get(cfg.scenario, "")
    written.append(plots.plot_trajectories(out / "formation.png", result.positions, links,
                                           title=f"Formation process{label}"))
    written.append(plots.plot_velocities(out / "velocities.png", result.time_s, result.velocities,
                                         title=f"Velocities{label}"))
    # the fixed graph's radius predicts the decay only when no link ever fails
    written.append(plots.plot_formation_error(out / "formation_error.png", result.time_s,
                                              result.formation_error,
                                              radius if cfg.links.is_perfect else None,
                                              cfg.sigma, cfg.tolerance_m))
    written.append(plots.plot_aggregation(out / "aggregation.png", result.time_s,
                                          result.aggregation, result.avoid))
    if cfg.intruders:
        written.append(plots.plot_avoidance_frames(
            out / "avoidance.png", result.time_s, result.positions, result.velocities,
            result.avoid, result.intruder_pos, c_m=cfg.avoidance.c_m if cfg.avoidance else None))
    return written
