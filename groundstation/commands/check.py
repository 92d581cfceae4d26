"""`groundstation check`: stability of the formation controller for a topology and gains."""

from __future__ import annotations

import argparse
import json
import math

from groundstation.commands.sim import add_swarm_arguments, choose_gains, resolve_swarm
from groundstation.errors import GroundStationError

HELP = ("analyse a topology and gains: Laplacian spectrum, the paper's condition, the exact "
        "spectral radius, predicted convergence and designed gains (exit 1 if unstable)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_swarm_arguments(parser)


def _steps(value) -> str:
    return "never" if value is None else f"{int(value)}"


def run(args) -> int:
    from agent.errors import AgentError
    from agent.maths.stability import analyse, design_gains, steps_to_shrink

    offsets, w = resolve_swarm(args, "paper")
    sigma = args.sigma if args.sigma is not None else 0.5
    if not (sigma > 0 and math.isfinite(sigma)):
        raise GroundStationError(f"--sigma must be positive, got {sigma}")
    gains_text = args.gains or "0.4,0.39"
    try:
        k1, k2, designed_now = choose_gains(gains_text, [w], sigma, args.gain_max, args.model)
        analysis = analyse(w, sigma, k1, k2, args.model)
        try:
            d1, d2, d_radius = design_gains(w, sigma, bounds=((1e-3, args.gain_max), (1e-3, args.gain_max)),
                                            model=args.model)
            designed = {"k1": d1, "k2": d2, "spectral_radius": d_radius,
                        "steps_to_1000x": None if d_radius >= 1 else steps_to_shrink(d_radius)}
        except AgentError:
            designed = None  # a graph without links: nothing to design
    except AgentError as exc:
        raise GroundStationError(str(exc)) from exc
    report = analysis.to_dict()
    report["gains_designed"] = designed_now
    report["designed"] = designed
    if args.json:
        print(json.dumps(report))
    else:
        eig = ", ".join(f"{e:.4f}" for e in analysis.eigenvalues)
        print(f"UAVs {analysis.n}, connected {analysis.connected} ({analysis.n_components} component(s))")
        print(f"Laplacian eigenvalues: {eig}")
        print(f"lambda_2 {analysis.lambda_2:.4f}, lambda_N {analysis.lambda_max:.4f}, "
              f"Lemma III.2 bound {analysis.lemma_iii2_bound:.4f}")
        print(f"sigma {sigma}, K = [{k1:.6g}, {k2:.6g}]{' (designed)' if designed_now else ''}")
        print(f"paper condition: Theorem III.1 {analysis.paper_condition}, Theorem III.2 "
              f"(lambda_m = {analysis.lemma_iii2_bound:.4g}) {analysis.paper_condition_switching}")
        print(f"exact spectral radius ({analysis.model} model) {analysis.spectral_radius:.6f}: stable {analysis.stable}, "
              f"steps to shrink the error 1000-fold {_steps(analysis.steps_to_1000x)}")
        if designed:
            print(f"designed gains K = [{designed['k1']:.6g}, {designed['k2']:.6g}]: radius "
                  f"{designed['spectral_radius']:.6f}, steps to 1000-fold {_steps(designed['steps_to_1000x'])}")
    return 0 if analysis.stable else 1
