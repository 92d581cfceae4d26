"""The safety shield in the lock-step simulator and `groundstation sim --shield`."""

import json

import numpy as np
import pytest

from agent.maths.algorithm1 import Gains
from agent.maths.limits import VehicleLimits
from agent.maths.shapes import paper_v
from agent.maths.shield import ShieldParams
from agent.maths.stability import design_gains
from agent.maths.topology import make_topology
from groundstation.cli import main
from groundstation.sim import SCENARIO_DEFAULTS, SimConfig, build_config, run_lockstep


def swap(shield, model, nudge):
    """Three UAVs on a line told to take each other's places (the middle one keeps its own):
    the formation controller alone flies the outer two through the middle one."""
    f = np.array([[0.0, -6.0], [0.0, 0.0], [0.0, 6.0]])
    w = np.ones((3, 3)) - np.eye(3)
    return SimConfig(offsets=f, w=w, x0=f[::-1] + np.asarray(nudge), v0=np.zeros((3, 2)),
                     sigma=0.5, gains=Gains(*design_gains(w, 0.5, model=model)[:2]), steps=200,
                     limits=VehicleLimits(max_speed_mps=8.0, max_accel_mps2=3.0), shield=shield, model=model)


@pytest.mark.parametrize("model", ["paper", "commanded"])
@pytest.mark.parametrize("nudge", [[[0.0, 0.0]] * 3, [[0.1, 0.0], [0.0, 0.0], [0.0, 0.0]],
                                   [[0.3, 0.0], [0.0, 0.0], [-0.3, 0.0]]])
def test_the_shield_keeps_crossing_uavs_apart_that_the_formation_controller_alone_flies_through(model, nudge):
    """The middle UAV is squeezed between the outer two (the case the paper's pure halves lose:
    0.58 m); every pair stays at the safety distance or more."""
    off = run_lockstep(swap(None, model, nudge))
    assert np.sign(off.positions[-1, 0, 1]) != np.sign(off.positions[0, 0, 1])  # flew through
    assert off.summary()["shield_interventions"] == 0 and off.summary()["shield"] == "off"
    on = run_lockstep(swap(ShieldParams(safety_distance_m=1.0), model, nudge)).summary()
    assert on["shield"] == "on" and on["pairs_below_safety_distance"] == 0 and on["uav_collisions"] == 0
    assert on["min_separation_m"] >= 1.0 and on["shield_interventions"] > 0


@pytest.mark.parametrize("seed", range(3))
def test_intruder_scenario_with_the_shield_keeps_every_pair_and_the_intruder_clear(seed):
    d = SCENARIO_DEFAULTS["intruder"]
    f = paper_v()
    w = make_topology(d.topology, 11, positions=f, k=d.knn_k)
    cfg = build_config("intruder", f, w, d.sigma, Gains(*design_gains(w, d.sigma)[:2]), 400, seed,
                       shield=ShieldParams(safety_distance_m=2.0))
    s = run_lockstep(cfg).summary()
    assert s["avoiding_steps"] > 10 and s["safety_distance_m"] == 2.0
    assert s["pairs_below_safety_distance"] == 0 and s["min_separation_m"] >= 2.0
    assert s["intruder_collisions"] == 0 and s["shield_infeasible_steps"] == 0


def test_cli_shield_switch_and_safety_distance(capsys):
    base = ["sim", "--scenario", "intruder", "--steps", "120", "--seed", "2", "--json"]
    assert main(base + ["--shield", "off"]) == 0
    off = json.loads(capsys.readouterr().out)
    assert off["shield"] == "off" and off["shield_interventions"] == 0 and off["safety_distance_m"] is None
    assert main(base) == 0
    on = json.loads(capsys.readouterr().out)
    assert on["shield"] == "on" and on["safety_distance_m"] == 1.0  # the collision distance
    assert on["pairs_below_safety_distance"] == 0 and "shield_infeasible_steps" in on
    assert main(base + ["--safety-distance", "-1"]) == 2
    err = capsys.readouterr().err
    assert "safety_distance_m" in err and "Traceback" not in err
