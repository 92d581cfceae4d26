"""The fast lock-step path (one neighbour index per step, the shield's pairs from it) gives the
same numbers as the implementation before it, on fixed seeds.

``lockstep_reference.json`` holds digests of the outputs of the code at 40c7c62 (before the
neighbour index), written by ``python tests/maths/test_lockstep_reference.py`` there: for each
boolean array the indices that are true, for each float array its shape and PROJECTIONS
seeded random projections (ATOL below says how small a change they catch), so the tree holds
text, not a binary of recorded arrays. The single steps
(control_step, then the shield, on seeded crowded states) must agree to rounding; the short
runs of run_lockstep too: rounding differs (the pair lists come in another order), and over
these few steps no switching decision falls within rounding of its threshold.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from agent.maths.algorithm1 import Gains, Obstacles, control_step
from agent.maths.avoidance import AvoidanceParams
from agent.maths.limits import VehicleLimits
from agent.maths.shapes import make_shape, paper_v
from agent.maths.shield import ShieldParams, shield
from agent.maths.stability import design_gains
from agent.maths.topology import make_topology
from groundstation.sim import build_config, run_lockstep

FIXTURE = Path(__file__).with_name("lockstep_reference.json")
PROJECTIONS = 8
#: Per element. The new code's outputs differ from 40c7c62's by at most 2.6e-13 (measured
#: against the arrays themselves before they were reduced to digests: the pair lists come in
#: another order); the bound, carried through a projection (ATOL x the sum of its |weights|),
#: still catches a change of about 1e-8 in a single element of the largest array.
ATOL = 1e-12
LIMITS = VehicleLimits(max_speed_mps=8.0, max_accel_mps2=4.0)
# (name, N, dim, spread of the velocities m/s, grid spacing m): the grids as the bench flies
# them, plus a faster and a 3-D crowd so that many UAVs avoid and the shield binds often
STEP_CASES = [("grid2d", 300, 2, 0.3, 4.0), ("fast2d", 300, 2, 2.0, 3.0), ("crowd3d", 150, 3, 1.5, 3.0)]
RUN_CASES = [("v11_on", 11, 120, True), ("v11_off", 11, 120, False), ("grid100_on", 100, 40, True)]


def step_case(name: str, n: int, dim: int, spread: float, spacing: float) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(sum(map(ord, name)))
    f = make_shape("grid", n, spacing, dim=dim)
    w = make_topology("knn", n, positions=f, k=4)
    x = f + rng.normal(0.0, 0.6, size=f.shape)
    heading = np.zeros(dim)
    heading[0] = 2.0
    v = heading + rng.normal(0.0, spread, size=f.shape)
    centre = f.mean(axis=0)
    obstacles = Obstacles(np.array([centre + 3.0 * np.eye(dim)[1]]), np.array([-4.0 * np.eye(dim)[1]]),
                          np.array([1.0]))
    prev = rng.random(n) < 0.1
    step = control_step(x, v, f, w, prev, obstacles, Gains(0.1, 0.5), AvoidanceParams(), LIMITS, 0.5,
                        np.random.default_rng(7))
    safe = shield(x, v, step.v_cmd, obstacles.pos_m, obstacles.vel_mps, obstacles.radius_m,
                  ShieldParams(safety_distance_m=1.0, latency_s=0.5), LIMITS, 0.5)
    return {"v_cmd": step.v_cmd, "u": step.u, "avoid": step.avoid, "crowded": step.crowded,
            "obstacle_dist_m": step.obstacle_dist_m, "shield_v_cmd": safe.v_cmd,
            "intervened": safe.intervened, "infeasible": safe.infeasible}


def run_case(name: str, n: int, steps: int, shield_on: bool) -> dict[str, np.ndarray]:
    f = paper_v() if n == 11 else make_shape("grid", n, 4.0)
    w = make_topology("knn", n, positions=f, k=4)
    gains = Gains(*design_gains(w, 0.5)[:2])
    cfg = build_config("intruder", f, w, 0.5, gains, steps, seed=3,
                       shield=ShieldParams(safety_distance_m=1.5) if shield_on else None)
    r = run_lockstep(cfg)
    return {"positions": r.positions, "velocities": r.velocities, "avoid": r.avoid,
            "shield_active": r.shield_active, "formation_error": r.formation_error,
            "min_separation": r.min_separation}


def outputs() -> dict[str, np.ndarray]:
    out = {}
    for case in STEP_CASES:
        out.update({f"{case[0]}/{k}": val for k, val in step_case(*case).items()})
    for case in RUN_CASES:
        out.update({f"{case[0]}/{k}": val for k, val in run_case(*case).items()})
    return out


def _weights(size: int) -> np.ndarray:
    return np.random.default_rng(size).standard_normal((PROJECTIONS, size))


def digest(value: np.ndarray) -> dict:
    a = np.asarray(value)
    if a.dtype == bool:
        return {"shape": list(a.shape), "true": np.flatnonzero(a.ravel()).tolist()}
    flat = a.astype(float).ravel()
    finite = np.isfinite(flat)
    return {"shape": list(a.shape), "not_finite": np.flatnonzero(~finite).tolist(),
            "projections": (_weights(flat.size) @ np.where(finite, flat, 0.0)).tolist()}


@pytest.fixture(scope="module")
def recorded():
    return json.loads(FIXTURE.read_text())


def check(recorded: dict, name: str, got: dict[str, np.ndarray]) -> None:
    for key, value in got.items():
        want, have = recorded[f"{name}/{key}"], digest(value)
        assert have["shape"] == want["shape"], f"{name}/{key}: shape"
        if "true" in want:
            assert have["true"] == want["true"], f"{name}/{key}: {sorted(set(have['true']) ^ set(want['true']))[:10]}"
            continue
        assert have["not_finite"] == want["not_finite"], f"{name}/{key}: where it is not finite"
        bound = ATOL * np.abs(_weights(int(np.prod(want["shape"])))).sum(axis=1)
        gap = np.abs(np.subtract(have["projections"], want["projections"]))
        assert (gap <= bound).all(), f"{name}/{key}: projections {gap} over {bound}"


@pytest.mark.parametrize("case", STEP_CASES, ids=[c[0] for c in STEP_CASES])
def test_one_step_and_the_shield_match_the_reference(recorded, case):
    got = step_case(*case)
    assert got["avoid"].sum() > 10 and got["intervened"].sum() > 0  # the case exercises both
    check(recorded, case[0], got)


@pytest.mark.parametrize("case", RUN_CASES, ids=[c[0] for c in RUN_CASES])
def test_short_runs_match_the_reference(recorded, case):
    check(recorded, case[0], run_case(*case))


# `groundstation sim --scenario intruder -n 1000 --shape grid --steps 100 --gains 0.1,0.5 --json`
# as 40c7c62 printed it (10 s there, 2.5 s here)
THOUSAND_AT_40C7C62 = {
    "final_formation_error": 45.933990037808584, "final_velocity_disagreement": 1.0910731892487837,
    "min_separation_m": 1.0815709724192855, "min_intruder_distance_m": -0.5233504666946298,
    "max_aggregation": 3.053747737007229, "collisions": 1, "uav_collisions": 0, "intruder_collisions": 1,
    "avoiding_steps": 98, "pairs_below_safety_distance": 0, "shield_interventions": 4840,
    "shield_infeasible_steps": 17}


def test_a_thousand_uavs_fly_the_intruder_scenario_as_before(capsys):
    from groundstation.cli import main

    assert main(["sim", "--scenario", "intruder", "-n", "1000", "--shape", "grid", "--steps", "100",
                 "--gains", "0.1,0.5", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    for key, want in THOUSAND_AT_40C7C62.items():
        if isinstance(want, int):
            assert got[key] == want, key
        else:  # 100 steps of 1000 UAVs: the rounding of the pair order grows to ~1e-8
            assert got[key] == pytest.approx(want, rel=1e-6, abs=1e-9), key


if __name__ == "__main__":  # record the reference (only at the commit the docstring names)
    FIXTURE.write_text(json.dumps({k: digest(v) for k, v in outputs().items()}, separators=(",", ":")) + "\n")
    print(f"wrote {FIXTURE}", file=sys.stderr)
