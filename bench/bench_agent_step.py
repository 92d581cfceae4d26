"""CPU time of one agent control step (agent.loop.ControlStep.step), 11 UAVs, shield on.

Usage: python bench/bench_agent_step.py [--steps 200] [--windows 40]

Co-hosted agents (agent.host) compute their UAVs' steps one after another on one event loop,
so the last UAV's step of a slot starts the sum of the others' costs after the first: this is
that cost. The cases are UAV 4 of the paper's V: "random", the V spread by 1.5 and moved by
N(0, 3 m) with velocities N(0, 1 m/s) (seed 3; crowded: the shield and keep_clear act in
about half the steps), the profile tests/agent/test_loop_step.py's random_swarm gives;
"formed", exactly in the V at rest (what a flying swarm mostly computes); "3-D" and "3-D
formed", the same with heights N(0, 1.5 m) in the offsets. Each step is called with the same
inputs again and again (its hysteresis and velocity reference carry over, as in flight).
Figures are ms of this process's CPU time per step, the best and the median of the windows,
with the load average (a busy machine's caches and hyper-threads still slow them).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from agent.bus.payloads import FormationSetting, OriginSetting, UavState
from agent.loop import ControlStep
from agent.maths.shapes import paper_v
from agent.neighbours import NeighbourTable
from agent.settings import SettingsApplier

N = 11
OWN = 4
SLOT = 2_000
T_K = 1_000.0  # slot SLOT's start at the default 0.5 s period from epoch 0
AT = T_K + 0.2  # computed at t_k + delta


def case(name: str):
    """(config, own position, own velocity, neighbour table) of a named case."""
    rng = np.random.default_rng(3)
    offsets = paper_v()
    if name.startswith("3-D"):
        offsets = np.c_[offsets, rng.normal(0.0, 1.5, N)]
    applier = SettingsApplier(OWN)
    for setting in (OriginSetting(revision=1, lat_deg=47.0, lon_deg=8.0, alt_m=400.0),
                    FormationSetting(revision=2, offsets_ned_m=[tuple(r) for r in offsets], alt_m=10.0)):
        assert applier.offer(setting), applier.last_rejection
    dim = offsets.shape[1]
    x, v = offsets.astype(float), np.zeros((N, dim))
    if not name.endswith("formed"):
        spread = rng.normal(0.0, 3.0, (N, dim))
        x = x * 1.5 + spread if dim == 2 else x * [1.5, 1.5, 1.0] + spread * [1.0, 1.0, 0.3]
        v = rng.normal(0.0, 1.0, (N, dim)) * ([1.0, 1.0] if dim == 2 else [1.0, 1.0, 0.3])
    pos = np.c_[x, np.full(N, -10.0)] if dim == 2 else x + [0.0, 0.0, -10.0]
    vel = np.c_[v, np.zeros(N)] if dim == 2 else v
    table = NeighbourTable(OWN)
    for j in range(1, N + 1):
        if j != OWN:
            table.offer(j, UavState(id=j, seq=1, stamp_s=T_K, slot=SLOT, pos_ned_m=list(pos[j - 1]),
                                    vel_ned_mps=list(vel[j - 1]), armed=True, mode="formation",
                                    healthy=True))
    return applier.config, list(pos[OWN - 1]), list(vel[OWN - 1]), table


def measure(name: str, steps: int, windows: int) -> tuple[float, float]:
    cfg, pos, vel, table = case(name)
    step = ControlStep(OWN)
    for _ in range(50):  # warm up: caches, hysteresis, the velocity reference
        step.step(cfg, SLOT, AT, pos, vel, table)
    per_step = []
    for _ in range(windows):
        start = time.process_time()
        for _ in range(steps):
            step.step(cfg, SLOT, AT, pos, vel, table)
        per_step.append((time.process_time() - start) / steps * 1e3)
    per_step.sort()
    return per_step[0], per_step[len(per_step) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="steps per window")
    parser.add_argument("--windows", type=int, default=40, help="windows per case")
    args = parser.parse_args()
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for name in ("random", "formed", "3-D", "3-D formed"):
        best, median = measure(name, args.steps, args.windows)
        print(f"{name:>11}: {best:.3f} ms per step (best of {args.windows} windows of {args.steps}), "
              f"median {median:.3f} ms")
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
