"""Scenario files: the shipped demo is valid, and every kind of mistake gets a clear error."""

from __future__ import annotations

import copy
import json
from importlib import resources

import numpy as np
import pytest

from agent.maths import metrics, shapes
from groundstation.scenario import ScenarioError, builtin_names, load_scenario, parse_scenario

DEMO = json.loads((resources.files("groundstation") / "scenarios" / "demo.json").read_text())


def with_change(path: str, value):
    data = copy.deepcopy(DEMO)
    *parents, last = path.split(".")
    node = data
    for p in parents:
        node = node[int(p)] if isinstance(node, list) else node[p]
    if value is KeyError:
        del node[last]
    else:
        node[int(last) if isinstance(node, list) else last] = value
    return data


def test_demo_is_shipped_and_describes_the_papers_v():
    assert "demo" in builtin_names()
    demo = load_scenario("demo")
    assert demo.vehicles == 11
    formation = demo.formation_setting(11)
    # the paper's f_1..f_11 with 4 m spacing, up to a common translation
    assert metrics.formation_error(np.array(formation.offsets_ned_m), shapes.paper_v()) < 1e-9
    topo = demo.topology_setting(11)
    assert len(topo.edges) == 11 and topo.n == 11  # the ring over the V
    assert [s.KIND for s in demo.settings(11)] == [
        "origin", "formation", "topology", "gains", "avoidance", "links"]
    # the intruder is aimed at the formation's centre, which it reaches while its track lives
    (crosser,) = demo.intruders
    assert crosser.pos_ned_m is None and 0 < crosser.cross_after_s < crosser.duration_s


def test_a_scenario_scales_to_another_swarm_size():
    demo = load_scenario("demo")
    assert len(demo.formation_setting(5).offsets_ned_m) == 5
    assert demo.topology_setting(5).n == 5


def test_a_scenario_file_by_path(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(with_change("name", "mine")))
    assert load_scenario(str(path)).name == "mine"


@pytest.mark.parametrize("path,value,message", [
    ("route.speed_mps", 0.0, r"demo\.json: route\.speed_mps: must be > 0"),
    ("route", KeyError, r"demo\.json: route: missing"),
    ("route.waypoints_ned_m", [[0, 0], [1, 2, 3, 4]], r"route: .*waypoints_ned_m\[1\].*2 or 3"),
    ("formation.shape", "hexagon", r"formation: unknown shape 'hexagon'"),
    ("formation.spacing_m", -1, r"formation\.spacing_m: must be > 0"),
    ("topology", {"edges": [[1, 2], [3, 4]]}, r"topology: the graph over 11 UAVs is not connected"),
    ("topology", {"name": "paper", "edges": []}, r"topology: needs exactly one"),
    ("gains.k1", float("nan"), r"gains: GainsSetting\.k1: must be finite"),
    ("avoidance.c_mm", 3.0, r"avoidance: .*c_mm"),
    ("intruders.0.vel_ned_mps", [1, 2], r"intruders\[0\]: IntruderTrack\.vel_ned_mps: expected 3"),
    ("intruders.0.duration_s", 0, r"intruders\[0\]\.duration_s: must be > 0"),
    ("intruders.0.pos_ned_m", [0, 0, -10], r"intruders\[0\]: give exactly one of pos_ned_m"),
    ("intruders.0.vel_ned_mps", [0, 0, 0], r"intruders\[0\]\.vel_ned_mps: an aimed intruder must move"),
    ("durations.land_s", KeyError, r"durations\.land_s: missing"),
    ("vehicles", 0, r"vehicles: must be an integer 1\.\.254"),
    ("colour", "red", r"unknown field\(s\) colour"),
    ("origin.lat_deg", 123.0, r"origin: OriginSetting\.lat_deg: must be <= 90"),
])
def test_mistakes_name_the_file_and_field(path, value, message):
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(with_change(path, value), "demo.json")


def test_custom_offsets_must_match_the_swarm():
    data = with_change("formation", {"offsets_ned_m": [[0, 0], [0, 3]]})
    with pytest.raises(ScenarioError, match=r"offsets_ned_m: lists 2 UAVs, the swarm has 11"):
        parse_scenario(data, "two.json")


def test_unreadable_scenarios(tmp_path):
    with pytest.raises(ScenarioError, match=r"no scenario 'nope'.*shipped ones are .*demo"):
        load_scenario("nope")
    bad = tmp_path / "bad.json"
    bad.write_text('{"name": "x",\n "vehicles": }')
    with pytest.raises(ScenarioError, match=r"bad\.json: not valid JSON: line 2"):
        load_scenario(str(bad))
