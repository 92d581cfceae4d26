"""Steps per second of the lock-step simulator's step, N = 11, 100, 1000, 5000 UAVs.

Usage: python bench/bench_lockstep.py [--seconds S] [--sizes 11,100,1000,5000]

"formation" is one Algorithm 1 step for every UAV (control_step without avoidance) plus the
double-integrator update; "avoidance" adds the avoidance parameters and an intruder crossing
the swarm (every UAV checks its distance to the intruder and its look-ahead crowding; the UAVs
within c run (17) with the projection term over the UAVs they sense), all through one
neighbour index per step (agent.maths.neighbours), never all pairs; "+ shield" passes that
command through the safety shield (agent.maths.shield) with the same index, as run_lockstep
does; "all avoiding" runs (17) for every UAV; "full run" is run_lockstep of the intruder
scenario with its per-step metrics (N >= 64 steps with a sparse W), shield off and on.
"us/UAV" is the avoidance-with-shield step's CPU time per UAV. Rates are per second of this
process's CPU time, so a loaded machine slows the run, not the figures (but a busy machine's
caches and the cores' other hyper-threads still slow them somewhat: read them next to the load
average). The step rates are the best of 5 windows (see rate), "(mean)" the mean over all five
for the avoidance step with the shield; the full runs are one run of 50 steps each.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy import sparse

from agent.maths.algorithm1 import Gains, Obstacles, control_step
from agent.maths.avoidance import AvoidanceParams, avoidance_input
from agent.maths.limits import VehicleLimits
from agent.maths.neighbours import NeighbourIndex
from agent.maths.shapes import make_shape
from agent.maths.shield import ShieldParams, pair_search_radius_m, shield
from agent.maths.stability import design_gains
from agent.maths.topology import make_topology
from groundstation.sim import SPARSE_FROM_N, build_config, run_lockstep


WINDOWS = 5


def rate(fn, seconds: float) -> tuple[float, float]:
    """Calls per second of this process's CPU time (other load on the machine does not count):
    the best of WINDOWS windows of seconds / WINDOWS each, and the whole time's mean. A CPU
    second on a shared machine still varies (the other processes share the caches and the
    cores' other hyper-threads): the best window is the least disturbed, as timeit takes the
    minimum of its repeats."""
    fn()  # warm up
    best, total_count, total_s = 0.0, 0, 0.0
    for _ in range(WINDOWS):
        count, start = 0, time.process_time()
        while True:
            fn()
            count += 1
            elapsed = time.process_time() - start
            if elapsed >= seconds / WINDOWS and count >= 3:
                break
        best = max(best, count / elapsed)
        total_count, total_s = total_count + count, total_s + elapsed
    return best, total_count / total_s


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

    limits = VehicleLimits(max_speed_mps=8.0, max_accel_mps2=4.0)  # the intruder scenario's
    shield_params = ShieldParams(safety_distance_m=2 * params.body_radius_m, latency_s=0.5)

    def avoidance(with_shield: bool):
        neighbours = NeighbourIndex(x)
        if with_shield:  # as run_lockstep: the shield's pairs first, the controller's nearer ones from them
            neighbours.pairs(pair_search_radius_m(v, shield_params, limits, 0.5, neighbours=neighbours))
        step = control_step(x, v, f, w_step, state["avoid"], intruder, gains, params, limits, 0.5, rng,
                            neighbours=neighbours)
        state["avoid"] = step.avoid
        state["n_avoid"] = int(step.avoid.sum())
        if with_shield:
            safe = shield(x, v, step.v_cmd, intruder.pos_m, intruder.vel_mps, intruder.radius_m,
                          shield_params, limits, 0.5, neighbours=neighbours)
            state["n_held"] = int(safe.intervened.sum())

    def all_avoiding():
        avoidance_input(x, v, w_step, intruder.pos_m, intruder.vel_mps, intruder.radius_m, params, rng, sigma=0.5)

    out = {"formation": rate(formation, seconds)[0]}
    state["x"], state["v"] = x, v
    out["avoidance"] = rate(lambda: avoidance(False), seconds)[0]
    out["+ shield"], out["+ shield mean"] = rate(lambda: avoidance(True), seconds)
    out["avoiding_uavs"], out["held_uavs"] = state["n_avoid"], state["n_held"]
    out["all avoiding"] = rate(all_avoiding, seconds)[0]
    steps = 50
    for name, with_shield in (("full run", False), ("full run + shield", True)):
        cfg = build_config("intruder", f, w, 0.5, gains, steps, seed=0,
                           shield=shield_params if with_shield else None)
        start = time.process_time()
        run_lockstep(cfg)
        out[name] = steps / (time.process_time() - start)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    parser.add_argument("--sizes", default="11,100,1000,5000", help="swarm sizes, comma-separated")
    args = parser.parse_args()
    try:
        sizes = [int(s) for s in args.sizes.split(",")]
    except ValueError:
        parser.error(f"--sizes must be whole numbers separated by commas, got {args.sizes!r}")
    if any(n < 2 for n in sizes) or not args.seconds > 0:
        parser.error("every size must be at least 2 and --seconds positive")
    print(f"load average at start: {' '.join(f'{a:.2f}' for a in os.getloadavg())}")
    print(f"{'N':>6} {'formation':>10} {'avoidance':>10} {'+ shield':>9} {'(mean)':>7} {'(avoiding':>9} "
          f"{'held)':>6} {'all avoiding':>13} {'full run':>9} {'+ shield':>9} {'us/UAV':>7}   steps/s")
    for n in sizes:
        r = bench(n, args.seconds)
        print(f"{n:>6} {r['formation']:>10.0f} {r['avoidance']:>10.0f} {r['+ shield']:>9.0f} "
              f"{r['+ shield mean']:>7.0f} {r['avoiding_uavs']:>9} {r['held_uavs']:>6} "
              f"{r['all avoiding']:>13.0f} {r['full run']:>9.0f} {r['full run + shield']:>9.0f} "
              f"{1e6 / (r['+ shield'] * n):>7.1f}", flush=True)
    print(f"load average at end: {' '.join(f'{a:.2f}' for a in os.getloadavg())}")


if __name__ == "__main__":
    main()
