"""The lock-step intruder scenario (Section IV-C) over many seeds: how often the avoidance
controller (17) lets UAVs touch, and how often the V has re-formed by the end.

Usage: python bench/bench_intruder_seeds.py [--seeds N] [--steps T]

Prints, per seed that is not clean, its figures, then the counts the docstring of
agent.maths.avoidance quotes. The runs are chaotic (which seeds fail moves with rounding),
so only the counts mean something. bench_shield.py reuses :func:`intruder_config` and
:func:`failures` for its variants.
"""

from __future__ import annotations

import argparse

from agent.maths.algorithm1 import Gains
from agent.maths.links import LinkProfile
from agent.maths.shapes import resolve_shape
from agent.maths.stability import design_gains
from agent.maths.topology import make_topology
from groundstation.sim import SCENARIO_DEFAULTS, IntruderScenario, SimConfig, build_config

_SWARMS: dict[int, tuple] = {}  # n -> (offsets, W, gains): the gains design is the slow part


def intruder_config(seed: int, steps: int, n: int = 11, intruder_speed_mps: float = 4.0,
                    loss_p: float = 0.0, shield=None) -> SimConfig:
    """The intruder scenario over the knn graph of an n-UAV V with designed gains."""
    d = SCENARIO_DEFAULTS["intruder"]
    if n not in _SWARMS:
        f = resolve_shape("v", n, 4.0)
        w = make_topology(d.topology, n, positions=f, k=d.knn_k)
        _SWARMS[n] = (f, w, Gains(*design_gains(w, d.sigma)[:2]))
    f, w, gains = _SWARMS[n]
    return build_config("intruder", f, w, d.sigma, gains, steps, seed,
                        links=LinkProfile(loss_p=loss_p, seed=seed),
                        intruder=IntruderScenario(intruder_speed_mps=intruder_speed_mps), shield=shield)


def failures(cfg: SimConfig, s: dict) -> list[str]:
    """What went wrong in a run's summary s, one phrase each."""
    bad = []
    if s["uav_collisions"]:
        bad.append(f"UAV pair within {cfg.collision_distance_m} m (min {s['min_separation_m']:.2f} m)")
    if s["intruder_collisions"]:
        bad.append(f"touched the intruder (min {s['min_intruder_distance_m']:.2f} m)")
    if s["converged_step"] is None:
        bad.append("not re-formed")
    return bad


def main() -> None:
    from groundstation.sim import run_lockstep

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=64)
    p.add_argument("--steps", type=int, default=400)
    args = p.parse_args()
    close_pairs = touched = not_reformed = 0
    for seed in range(args.seeds):
        cfg = intruder_config(seed, args.steps)
        s = run_lockstep(cfg).summary()
        close_pairs += bool(s["uav_collisions"])
        touched += bool(s["intruder_collisions"])
        not_reformed += s["converged_step"] is None
        bad = failures(cfg, s)
        if bad:
            print(f"seed {seed}: " + "; ".join(bad))
    print(f"{args.seeds} seeds, {args.steps} steps: {close_pairs} with a UAV pair too close, "
          f"{touched} with a UAV touching the intruder, {not_reformed} not re-formed")


if __name__ == "__main__":
    main()
