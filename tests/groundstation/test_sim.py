"""The lock-step simulator and `groundstation sim`."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from agent.maths.algorithm1 import Gains
from agent.maths.shapes import paper_v
from agent.maths.stability import design_gains, laplacian_spectrum, spectral_radius
from agent.maths.topology import make_topology, paper_topology
from groundstation.cli import main
from groundstation.sim import SCENARIO_DEFAULTS, build_config, run_lockstep

REQUIRED = {"converged_step", "final_formation_error", "min_separation_m", "min_intruder_distance_m",
            "collisions", "max_aggregation"}


def test_runs_are_deterministic_per_seed():
    cfg = build_config("switching", paper_v(), paper_topology(), 0.5, Gains(0.4, 0.39), 150, seed=3)
    a, b = run_lockstep(cfg), run_lockstep(cfg)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.links_up_fraction, b.links_up_fraction)
    c = run_lockstep(build_config("switching", paper_v(), paper_topology(), 0.5, Gains(0.4, 0.39), 150, seed=4))
    assert not np.array_equal(a.positions, c.positions)


@pytest.mark.parametrize("gains,model", [((0.4, 0.39), "paper"), ("designed", "paper"), ((0.4, 0.39), "commanded")])
def test_fixed_scenario_converges_when_the_spectral_radius_says(gains, model):
    w = paper_topology()
    k1, k2 = design_gains(w, 0.5, model=model)[:2] if gains == "designed" else gains
    radius = spectral_radius(laplacian_spectrum(w), 0.5, k1, k2, model)
    result = run_lockstep(build_config("fixed", paper_v(), w, 0.5, Gains(k1, k2), 1600, seed=1, model=model))
    step = result.converged_step()
    predicted = math.log(result.formation_error[0] / result.config.tolerance_m) / -math.log(radius)
    assert step is not None and 0.7 * predicted <= step <= 1.1 * predicted
    assert result.summary()["final_formation_error"] < result.config.tolerance_m
    assert result.summary()["final_velocity_disagreement"] < 0.05


def test_switching_scenario_loses_links_and_still_forms():
    w = paper_topology()
    result = run_lockstep(build_config("switching", paper_v(), w, 0.5, Gains(*design_gains(w, 0.5)[:2]), 900, seed=2))
    assert 0.6 < result.links_up_fraction.mean() < 0.95
    assert result.converged_step() is not None


@pytest.mark.parametrize("seed", range(4))
def test_intruder_scenario_every_uav_keeps_clear_and_the_formation_reforms(seed):
    """Over seeds 0-63 no UAV came within touching distance of the intruder; one or two of the
    64 runs had a UAV pair closer than 1 m (the avoidance controller is a heuristic, not a
    proof); seeds 0-3 are simply the first four."""
    d = SCENARIO_DEFAULTS["intruder"]
    f = paper_v()
    w = make_topology(d.topology, 11, positions=f, k=d.knn_k)
    cfg = build_config("intruder", f, w, d.sigma, Gains(*design_gains(w, d.sigma)[:2]), 400, seed)
    result = run_lockstep(cfg)
    s = result.summary()
    assert s["avoiding_steps"] > 10  # the intruder did go through the swarm
    assert s["intruder_collisions"] == 0 and s["min_intruder_distance_m"] > cfg.body_radius_m
    assert s["uav_collisions"] == 0 and s["min_separation_m"] > cfg.collision_distance_m
    assert s["collisions"] == 0
    assert s["converged_step"] is not None  # re-formed
    assert s["max_aggregation"] < 3 * result.aggregation[0]  # nobody flew off


def test_a_custom_schedule_overrides_the_link_model():
    w = paper_topology()
    cfg = build_config("fixed", paper_v(), w, 0.5, Gains(0.4, 0.39), 300, seed=0)
    empty = run_lockstep(cfg, w_of_slot=lambda t: np.zeros_like(w))
    assert np.all(empty.links_up_fraction == 0)
    # no links: every UAV keeps flying its initial velocity
    assert np.allclose(empty.positions[-1], cfg.x0 + 300 * 0.5 * cfg.v0)


def test_cli_json_has_the_issue_fields():
    out = subprocess.run([sys.executable, "-m", "groundstation.cli", "sim", "--scenario", "intruder",
                          "--steps", "200", "--seed", "1", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert REQUIRED <= set(summary)
    assert summary["scenario"] == "intruder" and summary["vehicles"] == 11 and summary["steps"] == 200
    assert summary["min_intruder_distance_m"] is not None and summary["avoiding_steps"] > 0


def test_cli_out_writes_data_and_figures(tmp_path, capsys):
    assert main(["sim", "--scenario", "intruder", "--steps", "160", "--out", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    names = {p.name for p in tmp_path.iterdir()}
    assert {"run.npz", "metrics.csv", "summary.json", "formation.png", "velocities.png",
            "aggregation.png", "formation_error.png", "avoidance.png"} <= names
    for png in tmp_path.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    data = np.load(tmp_path / "run.npz")
    assert data["positions"].shape == (161, 11, 2) and data["intruder_pos"].shape == (161, 1, 2)
    assert len((tmp_path / "metrics.csv").read_text().splitlines()) == 162
    assert json.loads((tmp_path / "summary.json").read_text())["collisions"] == summary["collisions"]


def test_cli_3d_and_other_shapes(capsys):
    assert main(["sim", "--vehicles", "12", "--shape", "circle", "--topology", "ring", "--dim", "3",
                 "--steps", "300", "--gains", "auto", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["dim"] == 3 and summary["vehicles"] == 12 and summary["converged_step"] is not None


@pytest.mark.parametrize("args,message", [
    (["--shape", "hexagon"], "unknown shape"),
    (["--vehicles", "0"], "at least one UAV"),
    (["--gains", "0.4"], "--gains"),
    (["--topology", "BADFILE"], "not valid JSON"),
    (["--topology", "knn", "--knn", "0"], "k >= 1"),
    (["--loss", "2"], "loss_p"),
    (["--steps", "0"], "--steps"),
])
def test_cli_bad_input_is_a_clear_error(tmp_path, capsys, args, message):
    bad = tmp_path / "broken.json"
    bad.write_text("{oops")
    args = [str(bad) if a == "BADFILE" else a for a in args]
    assert main(["sim", "--steps", "5", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_a_config_that_does_not_fit_is_refused():
    from groundstation.sim import SimConfig, SimError

    f = paper_v()
    good = dict(offsets=f, w=paper_topology(), x0=f, v0=np.zeros_like(f), sigma=0.5,
                gains=Gains(0.4, 0.39), steps=10)
    SimConfig(**good)
    for change in ({"x0": f[:5]}, {"sigma": 0.0}, {"steps": -1}, {"tolerance_m": 0.0},
                   {"offsets": np.zeros((3, 4)), "x0": np.zeros((3, 4)), "v0": np.zeros((3, 4))}):
        with pytest.raises(SimError):
            SimConfig(**{**good, **change})
