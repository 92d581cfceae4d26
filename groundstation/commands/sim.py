"""`groundstation sim`: the paper's experiments in the lock-step simulator."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace

from groundstation.errors import GroundStationError

HELP = "run the paper's experiments (fixed, switching, intruder) in the lock-step simulator"


def add_swarm_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared with `groundstation check`: shape, topology, sigma, gains."""
    parser.add_argument("--vehicles", "-n", type=int, default=None, help="number of UAVs (default 11)")
    parser.add_argument("--shape", default="v",
                        help="formation shape: v, line, circle, grid, wedge, or a .json/.csv file of offsets (default v)")
    parser.add_argument("--spacing", type=float, default=4.0,
                        help="distance between neighbouring UAVs of the shape in metres (default 4, the paper's V)")
    parser.add_argument("--dim", type=int, choices=(2, 3), default=2, help="2-D (north, east) or 3-D (NED)")
    parser.add_argument("--topology", default=None,
                        help="paper, chain, ring, complete, knn, disk, or a .json/.csv file "
                             "(default: the scenario's; paper for check)")
    parser.add_argument("--knn", type=int, default=4, dest="knn_k", help="k of the knn topology (default 4)")
    parser.add_argument("--radius", type=float, default=None, dest="radius_m",
                        help="link range of the disk topology in metres (default 1.5 x spacing)")
    parser.add_argument("--sigma", type=float, default=None, help="control period sigma in seconds (default 0.5)")
    parser.add_argument("--gains", default=None,
                        help="K1,K2 or auto (designed to minimise the spectral radius); default: the scenario's")
    parser.add_argument("--gain-max", type=float, default=1.0,
                        help="upper bound of both gains for --gains auto (default 1, as in the paper)")
    parser.add_argument("--model", choices=("paper", "commanded"), default="paper",
                        help="position update: paper x(t+1) = x + sigma v(t) (model (1)), or commanded "
                             "x(t+1) = x + sigma v(t+1) (a vehicle flying each velocity setpoint); default paper")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object (sim: converged_step is the first step after which the "
                             "formation error stays below --tolerance, null if never; distances in metres, "
                             "min_intruder_distance_m to the intruder's surface)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from groundstation.sim import DEFAULT_TOLERANCE_M, SCENARIOS

    parser.add_argument("--scenario", choices=SCENARIOS, default="fixed",
                        help="fixed (IV-A: random start, 1500 steps, K = 0.4,0.39 over the paper graph), "
                             "switching (IV-B: the same with Assumption-1 link failures, 2000 steps) or "
                             "intruder (IV-C: an obstacle crosses the flying V, 600 steps, designed gains "
                             "over the 4-nearest-neighbour graph); default fixed")
    add_swarm_arguments(parser)
    parser.add_argument("--loss", type=float, default=0.0, help="per-slot Bernoulli link loss probability")
    parser.add_argument("--interval", type=int, default=4, help="switching: interval T in slots (default 4)")
    parser.add_argument("--kappa", type=int, default=2, help="switching: longest failure per interval in slots (default 2)")
    parser.add_argument("--steps", type=int, default=None, help="number of control steps (default: the scenario's)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    parser.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE_M,
                        help=f"formation error (m) below which the formation counts as reached (default {DEFAULT_TOLERANCE_M})")
    parser.add_argument("--intruder-speed", type=float, default=4.0, help="intruder speed in m/s (default 4)")
    parser.add_argument("--intruder-radius", type=float, default=1.0, help="intruder radius in m (default 1)")
    parser.add_argument("--c", type=float, default=None, dest="c_m",
                        help="external safe distance c in m (default 12)")
    parser.add_argument("--c0", type=float, default=None, dest="c0_m",
                        help="internal safe distance c0 in m (default 2.5)")
    parser.add_argument("--shield", choices=("on", "off"), default="on",
                        help="the safety shield after Algorithm 1 (agent.maths.shield); off flies the "
                             "paper's controllers alone, as in its figures (default on)")
    parser.add_argument("--safety-distance", type=float, default=None, dest="safety_distance_m",
                        help="UAV-UAV centre distance the shield keeps, in m (default: the collision "
                             "distance, twice the UAV body radius: 1)")
    parser.add_argument("--out", default=None, help="directory for run.npz, metrics.csv, summary.json and PNG figures")


def parse_gains(text: str) -> tuple[float, float] | None:
    """(k1, k2) from "K1,K2", or None for "auto"."""
    if text.strip().lower() == "auto":
        return None
    parts = text.split(",")
    try:
        k1, k2 = (float(p) for p in parts)
    except ValueError:
        raise GroundStationError(f"--gains must be K1,K2 or auto, got {text!r}") from None
    if not (math.isfinite(k1) and math.isfinite(k2)):
        raise GroundStationError(f"--gains must be finite, got {text!r}")
    return k1, k2


def resolve_swarm(args, topology_default: str):
    """(offsets, W) from the shared options; maths errors become GroundStationErrors."""
    from agent.errors import AgentError
    from agent.maths.shapes import resolve_shape
    from agent.maths.topology import load_topology, resolve_topology

    topology = args.topology or topology_default
    try:
        n = args.vehicles
        if n is None and str(topology).lower().endswith((".json", ".csv")):
            n = load_topology(topology).shape[0]
        n = 11 if n is None else n
        offsets = resolve_shape(args.shape, n, args.spacing, args.dim)
        radius = args.radius_m if args.radius_m is not None else 1.5 * args.spacing
        w = resolve_topology(topology, n, positions=offsets, k=args.knn_k, radius_m=radius)
    except AgentError as exc:
        raise GroundStationError(str(exc)) from exc
    return offsets, w


def choose_gains(text: str, ws, sigma: float, gain_max: float, model: str = "paper") -> tuple[float, float, bool]:
    """(k1, k2, designed?) for --gains over the graph(s) ws."""
    import numpy as np

    from agent.errors import AgentError
    from agent.maths.stability import design_gains

    given = parse_gains(text)
    if given is not None:
        return given[0], given[1], False
    if not any(np.any(np.asarray(w) != 0) for w in ws):
        return 0.4, 0.39, False  # without links the gains act on nothing: the paper's will do
    try:
        k1, k2, _ = design_gains(ws, sigma, bounds=((1e-3, gain_max), (1e-3, gain_max)), model=model)
    except AgentError as exc:
        raise GroundStationError(str(exc)) from exc
    return k1, k2, True


def run(args) -> int:
    from agent.errors import AgentError
    from agent.maths.algorithm1 import Gains
    from agent.maths.avoidance import AvoidanceParams
    from agent.maths.links import LinkProfile, link_mask
    from agent.maths.shield import ShieldParams
    from groundstation.sim import SCENARIO_DEFAULTS, IntruderScenario, build_config, run_lockstep, write_run

    defaults = SCENARIO_DEFAULTS[args.scenario]
    offsets, w = resolve_swarm(args, defaults.topology)
    sigma = args.sigma if args.sigma is not None else defaults.sigma
    steps = args.steps if args.steps is not None else defaults.steps
    if steps < 1:
        raise GroundStationError(f"--steps must be at least 1, got {steps}")
    if not (sigma > 0 and math.isfinite(sigma)):
        raise GroundStationError(f"--sigma must be positive, got {sigma}")
    if not (args.tolerance > 0 and math.isfinite(args.tolerance)):
        raise GroundStationError(f"--tolerance must be positive, got {args.tolerance}")
    try:
        links = LinkProfile(loss_p=args.loss, seed=args.seed,
                            schedule="assumption1" if args.scenario == "switching" else "none",
                            interval_slots=args.interval, kappa_slots=args.kappa)
        ws = [w]
        if args.scenario == "switching" or args.loss > 0:
            ws += [link_mask(links, w, t) for t in range(64)]  # design for the graphs it will fly
        k1, k2, _ = choose_gains(args.gains or defaults.gains, ws, sigma, args.gain_max, args.model)
        avoidance = None
        if args.scenario == "intruder":
            base = AvoidanceParams()
            avoidance = replace(base, c_m=base.c_m if args.c_m is None else args.c_m,
                                c0_m=base.c0_m if args.c0_m is None else args.c0_m)
        shield = None
        if args.shield == "on":
            safety = args.safety_distance_m
            shield = ShieldParams(safety_distance_m=2 * AvoidanceParams().body_radius_m if safety is None else safety)
        config = build_config(args.scenario, offsets, w, sigma, Gains(k1, k2), steps, args.seed,
                              links=links, avoidance=avoidance, tolerance_m=args.tolerance, model=args.model,
                              shield=shield,
                              intruder=IntruderScenario(intruder_speed_mps=args.intruder_speed,
                                                        intruder_radius_m=args.intruder_radius))
        result = run_lockstep(config)
    except AgentError as exc:
        raise GroundStationError(str(exc)) from exc
    summary = result.summary()
    if args.out:
        try:
            summary["files"] = [str(p) for p in write_run(result, args.out)]
        except OSError as exc:
            raise GroundStationError(f"cannot write to {args.out}: {exc}") from exc
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            if key != "files":
                print(f"{key:>28}: {value}")
        for path in summary.get("files", []):
            print(f"{'wrote':>28}: {path}")
    return 0
