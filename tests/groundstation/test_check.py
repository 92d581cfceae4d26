"""`groundstation check`."""

import json

import pytest

from agent.maths.stability import steps_to_shrink
from agent.maths.topology import edges, paper_topology
from groundstation.cli import main


def check(capsys, *args):
    rc = main(["check", "--json", *args])
    return rc, json.loads(capsys.readouterr().out)


def test_paper_setup_is_stable_and_meets_the_paper_condition(capsys):
    rc, report = check(capsys)
    assert rc == 0
    assert report["n"] == 11 and len(report["eigenvalues"]) == 11 and report["eigenvalues"][0] == 0.0
    assert report["paper_condition"] is True and report["stable"] is True
    assert 0.99 < report["spectral_radius"] < 1
    assert report["steps_to_1000x"] == steps_to_shrink(report["spectral_radius"])
    designed = report["designed"]
    assert designed["spectral_radius"] < report["spectral_radius"]
    assert designed["steps_to_1000x"] < report["steps_to_1000x"]


def test_unstable_gains_exit_1(capsys):
    rc, report = check(capsys, "--sigma", "1", "--gains", "0.4,0.39")
    assert rc == 1 and report["stable"] is False and report["steps_to_1000x"] is None
    assert report["paper_condition"] is False


def test_auto_gains_and_a_topology_file(tmp_path, capsys):
    path = tmp_path / "v.json"
    path.write_text(json.dumps({"n": 11, "edges": edges(paper_topology()).tolist()}))
    rc, report = check(capsys, "--topology", str(path), "--gains", "auto")
    assert rc == 0 and report["gains_designed"] is True
    assert report["spectral_radius"] == pytest.approx(report["designed"]["spectral_radius"])


def test_disconnected_graph_is_not_stable(capsys):
    rc, report = check(capsys, "--topology", "disk", "--radius", "1", "--shape", "line")
    assert rc == 1 and report["connected"] is False and report["n_components"] == 11


def test_human_output_and_bad_input(capsys):
    assert main(["check"]) == 0
    text = capsys.readouterr().out
    assert "exact spectral radius" in text and "designed gains" in text
    assert main(["check", "--gains", "a,b"]) == 2
    assert "--gains" in capsys.readouterr().err
