"""The safety shield (agent.maths.shield) in the lock-step intruder scenario and harder
variants, over many seeds, shield off (the paper's controllers alone) and on, side by side.

Usage: python bench/bench_shield.py [--seeds N] [--steps T] [--variants a,b] [--workers 2]

Variants: the paper's V of 11 over knn with a 4 m/s intruder; 25 and 50 UAVs; an intruder at
6 m/s; 30 % per-slot link loss; a formation change that makes UAVs cross (each starts at the
slot mirrored across the V's axis, so the arms swap through each other while the intruder
comes). Per variant and mode: runs with a UAV pair below the safety distance (1 m, the
collision distance), runs with a UAV touching the intruder, the smallest separation of all
runs, runs not formed by the end and the median time to form (re-form after the intruder, which
crosses at a quarter of the run), the median final formation error, mean shield interventions (UAV-steps changed) and infeasible steps per run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import replace
from multiprocessing import Pool

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_intruder_seeds import intruder_config  # noqa: E402

from agent.maths.shield import ShieldParams  # noqa: E402
from groundstation.sim import run_lockstep  # noqa: E402

VARIANTS = {  # name -> intruder_config keywords (and "cross")
    "v11": {},
    "v25": {"n": 25},
    "v50": {"n": 50},
    "fast6": {"intruder_speed_mps": 6.0},
    "loss30": {"loss_p": 0.3},
    "cross": {"cross": True},
}


def crossing(cfg):
    """Each UAV starts at the V slot mirrored across its axis (east -> west)."""
    f = cfg.offsets
    mirrored = f * np.array([1.0, -1.0] + [1.0] * (f.shape[1] - 2))
    slot = np.argmin(np.linalg.norm(f[:, None] - mirrored[None], axis=2), axis=1)
    return replace(cfg, x0=cfg.x0[slot])


def run_one(task):
    variant, seed, steps, on = task
    kwargs = dict(VARIANTS[variant])
    cross = kwargs.pop("cross", False)
    cfg = intruder_config(seed, steps, shield=ShieldParams() if on else None, **kwargs)
    if cross:
        cfg = crossing(cfg)
    s = run_lockstep(cfg).summary()
    return variant, on, s, cfg.sigma


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    variants = args.variants.split(",")
    unknown = set(variants) - set(VARIANTS)
    if unknown:
        p.error(f"unknown variants {sorted(unknown)}; known: {', '.join(VARIANTS)}")
    print(f"load average at start: {os.getloadavg()[0]:.2f}", flush=True)
    tasks = [(v, seed, args.steps, on) for v in variants for seed in range(args.seeds) for on in (False, True)]
    start = time.monotonic()
    with Pool(args.workers) as pool:
        results = pool.map(run_one, tasks, chunksize=1)
    wall = time.monotonic() - start
    print(f"{len(tasks)} runs ({args.seeds} seeds x {len(variants)} variants x shield off/on, "
          f"{args.steps} steps) in {wall:.0f} s on {args.workers} workers; "
          f"load average at end: {os.getloadavg()[0]:.2f}")
    header = ("| variant | shield | runs with a pair < 1 m | runs touching the intruder | min separation m "
              "| not formed | median time to form s | median final formation error m | interventions/run "
              "| infeasible steps/run |")
    print(header)
    print("|---" * 10 + "|")
    for v in variants:
        for on in (False, True):
            runs = [(s, sigma) for vv, o, s, sigma in results if vv == v and o == on]
            formed = [s["converged_step"] * sigma for s, sigma in runs if s["converged_step"] is not None]
            print(f"| {v} | {'on' if on else 'off'} "
                  f"| {sum(bool(s['uav_collisions']) for s, _ in runs)} "
                  f"| {sum(bool(s['intruder_collisions']) for s, _ in runs)} "
                  f"| {min(s['min_separation_m'] for s, _ in runs):.2f} "
                  f"| {len(runs) - len(formed)} "
                  f"| {statistics.median(formed) if formed else float('nan'):.1f} "
                  f"| {statistics.median(s['final_formation_error'] for s, _ in runs):.3f} "
                  f"| {statistics.mean(s['shield_interventions'] for s, _ in runs):.1f} "
                  f"| {statistics.mean(s['shield_infeasible_steps'] for s, _ in runs):.2f} |")


if __name__ == "__main__":
    main()
