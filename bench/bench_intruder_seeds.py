"""The lock-step intruder scenario (Section IV-C) over many seeds: how often the avoidance
controller (17) lets UAVs touch, and how often the V has re-formed by the end.

Usage: python bench/bench_intruder_seeds.py [--seeds N] [--steps T]

Prints, per seed that is not clean, its figures, then the counts the docstring of
agent.maths.avoidance quotes. The runs are chaotic (which seeds fail moves with rounding),
so only the counts mean something.
"""

from __future__ import annotations

import argparse

from agent.maths.algorithm1 import Gains
from agent.maths.shapes import paper_v
from agent.maths.stability import design_gains
from agent.maths.topology import make_topology
from groundstation.sim import SCENARIO_DEFAULTS, build_config, run_lockstep


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=64)
    p.add_argument("--steps", type=int, default=400)
    args = p.parse_args()
    d = SCENARIO_DEFAULTS["intruder"]
    f = paper_v()
    w = make_topology(d.topology, 11, positions=f, k=d.knn_k)
    gains = Gains(*design_gains(w, d.sigma)[:2])
    close_pairs = touched = not_reformed = 0
    for seed in range(args.seeds):
        cfg = build_config("intruder", f, w, d.sigma, gains, args.steps, seed)
        s = run_lockstep(cfg).summary()
        bad = []
        if s["uav_collisions"]:
            close_pairs += 1
            bad.append(f"UAV pair within {cfg.collision_distance_m} m (min {s['min_separation_m']:.2f} m)")
        if s["intruder_collisions"]:
            touched += 1
            bad.append(f"touched the intruder (min {s['min_intruder_distance_m']:.2f} m)")
        if s["converged_step"] is None:
            not_reformed += 1
            bad.append("not re-formed")
        if bad:
            print(f"seed {seed}: " + "; ".join(bad))
    print(f"{args.seeds} seeds, {args.steps} steps: {close_pairs} with a UAV pair too close, "
          f"{touched} with a UAV touching the intruder, {not_reformed} not re-formed")


if __name__ == "__main__":
    main()
