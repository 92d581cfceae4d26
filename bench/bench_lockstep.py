"""Steps per second of the lock-step simulator's step, N = 11, 100, 1000 UAVs.

Usage: python bench/bench_lockstep.py [--seconds S]

"formation" is one Algorithm 1 step for every UAV (control_step without avoidance) plus the
double-integrator update; "avoidance" adds the avoidance parameters and an intruder crossing
the swarm (every UAV checks its distance to the intruder and its look-ahead crowding through a
k-d tree; the UAVs within c run (17) with the projection term over the UAVs they sense, again
through a k-d tree, never all pairs); "all avoiding" runs (17) for every UAV; "full run" is
run_lockstep with its per-step metrics (N >= 64 steps with a sparse W). Rates are per second
of this process's CPU time, so a loaded machine slows the run, not the figures.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy import sparse

from agent.maths.algorithm1 import Gains, Obstacles, control_step
from agent.maths.avoidance import AvoidanceParams, avoidance_input
from agent.maths.shapes import make_shape
from agent.maths.stability import design_gains
from agent.maths.topology import make_topology
from groundstation.sim import SPARSE_FROM_N, build_config, run_lockstep


def rate(fn, seconds: float) -> float:
    """Calls per second of this process's CPU time (other load on the machine does not count)."""
    fn()  # warm up
    count, start = 0, time.process_time()
    while True:
        fn()
        count += 1
        elapsed = time.process_time() - start
        if elapsed >= seconds and count >= 3:
            return count / elapsed


def bench(n: int, seconds: float) -> dict:
    rng = np.random.default_rng(0)
    f = make_shape("grid", n, 4.0)
    w = make_topology("knn", n, positions=f, k=4)
    w_step = sparse.csr_matrix(w) if n >= SPARSE_FROM_N else w  # as run_lockstep steps it
    gains = Gains(*design_gains(w, 0.5)[:2]) if n <= 100 else Gains(0.1, 0.5)
    x = f + rng.normal(0, 0.5, size=f.shape)
    v = np.tile([2.0, 0.0], (n, 1)) + rng.normal(0, 0.1, size=f.shape)
    params = AvoidanceParams()
    centre = f.mean(axis=0)
    intruder = Obstacles(np.array([centre + [0.0, 5.0]]), np.array([[0.0, -4.0]]), np.array([1.0]))
    state = {"x": x, "v": v, "avoid": np.zeros(n, bool)}

    def formation():
        step = control_step(state["x"], state["v"], f, w_step, None, None, gains, None, None, 0.5, rng)
        state["x"], state["v"] = state["x"] + 0.5 * state["v"], step.v_cmd

    def avoidance():
        step = control_step(x, v, f, w_step, state["avoid"], intruder, gains, params, None, 0.5, rng)
        state["avoid"] = step.avoid
        state["n_avoid"] = int(step.avoid.sum())

    def all_avoiding():
        avoidance_input(x, v, w_step, intruder.pos_m, intruder.vel_mps, intruder.radius_m, params, rng, sigma=0.5)

    out = {"formation": rate(formation, seconds)}
    state["x"], state["v"] = x, v
    out["avoidance"] = rate(avoidance, seconds)
    out["avoiding_uavs"] = state["n_avoid"]
    out["all avoiding"] = rate(all_avoiding, seconds)
    steps = 50
    cfg = build_config("intruder", f, w, 0.5, gains, steps, seed=0)
    start = time.process_time()
    run_lockstep(cfg)
    out["full run"] = steps / (time.process_time() - start)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    args = parser.parse_args()
    print(f"{'N':>6} {'formation':>12} {'avoidance':>12} {'(avoiding)':>11} {'all avoiding':>13} {'full run':>10}   steps/s")
    for n in (11, 100, 1000):
        r = bench(n, args.seconds)
        print(f"{n:>6} {r['formation']:>12.0f} {r['avoidance']:>12.0f} {r['avoiding_uavs']:>11} "
              f"{r['all avoiding']:>13.0f} {r['full run']:>10.0f}")


if __name__ == "__main__":
    main()
