import json
import math

import numpy as np
import pytest

from agent.errors import AgentError
from agent.maths.shapes import make_shape, paper_v
from agent.maths.stability import laplacian_spectrum, lemma_iii2_bound, paper_condition
from agent.maths.topology import (TopologyError, connected_components, edges, is_connected, laplacian,
                                  load_topology, make_topology, paper_topology)


def test_paper_graph_is_the_path_along_the_v_arms():
    w = paper_topology()
    assert w.shape == (11, 11) and np.array_equal(w, w.T) and np.all(np.diag(w) == 0)
    assert sorted(map(tuple, edges(w).tolist())) == [
        (0, 1), (0, 2), (1, 3), (2, 4), (3, 5), (4, 6), (5, 7), (6, 8), (7, 9), (8, 10)]
    # every link joins UAVs one spacing apart on the V
    d = np.linalg.norm(paper_v()[edges(w)[:, 0]] - paper_v()[edges(w)[:, 1]], axis=1)
    assert np.allclose(d, 4.0)


def test_paper_graph_matches_what_the_paper_says_of_it():
    w = paper_topology()
    assert lemma_iii2_bound(w) == pytest.approx(4.0)  # "we can evaluate lambda_m = 4"
    lam = laplacian_spectrum(w)
    assert lam[-1] == pytest.approx(2 + 2 * math.cos(math.pi / 11))
    assert lam[-1] <= 4.0
    assert paper_condition(0.5, 0.4, 0.39, lam[-1])  # Theorem III.1 holds for the paper's K


@pytest.mark.parametrize("name,degrees", [
    ("chain", [1] + [2] * 8 + [1]),
    ("ring", [2] * 10),
    ("complete", [9] * 10),
])
def test_simple_graphs_have_their_degrees(name, degrees):
    w = make_topology(name, 10)
    assert w.sum(axis=1).tolist() == degrees
    assert is_connected(w)


def test_knn_is_symmetric_and_gives_everyone_k_neighbours():
    pos = np.random.default_rng(3).uniform(-50, 50, size=(40, 2))
    w = make_topology("knn", 40, positions=pos, k=3)
    assert np.array_equal(w, w.T)
    assert w.sum(axis=1).min() >= 3


def test_disk_links_exactly_the_pairs_in_range():
    pos = make_shape("grid", 16, 5.0)
    w = make_topology("disk", 16, positions=pos, radius_m=5.5)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    assert np.array_equal(w > 0, (d <= 5.5) & (d > 0))


def test_laplacian_and_components():
    w = np.zeros((5, 5))
    w[0, 1] = w[1, 0] = w[3, 4] = w[4, 3] = 1
    lap = laplacian(w)
    assert np.allclose(lap.sum(axis=1), 0)
    labels = connected_components(w)
    assert len(set(labels.tolist())) == 3 and labels[0] == labels[1] and labels[3] == labels[4]
    assert not is_connected(w)


def test_load_topology_formats(tmp_path):
    w = paper_topology()
    (tmp_path / "e.json").write_text(json.dumps({"n": 11, "edges": edges(w).tolist()}))
    (tmp_path / "a.json").write_text(json.dumps({"adjacency": w.tolist()}))
    (tmp_path / "m.csv").write_text("\n".join(",".join(str(int(v)) for v in row) for row in w))
    (tmp_path / "l.csv").write_text("i,j\n" + "\n".join(f"{i},{j}" for i, j in edges(w)))
    for name in ("e.json", "a.json", "m.csv", "l.csv"):
        assert np.array_equal(load_topology(tmp_path / name, n=11), w), name


@pytest.mark.parametrize("content,name", [
    ('{"edges": [[0, 1], [1, 1]]}', "self.json"),
    ('{"n": 3, "edges": [[0, 5]]}', "range.json"),
    ('{"adjacency": [[0, 1], [0, 0]]}', "asym.json"),
    ('{"adjacency": [[0, 1, 0], [1, 0, 1]]}', "notsquare.json"),
    ('{"nodes": 3}', "nokey.json"),
    ("{oops", "broken.json"),
    ("0,1\n1,x\n", "text.csv"),
    ("0,1,0\n1,0\n", "ragged.csv"),
    ("0,-1\n-1,0\n", "negative.csv"),
])
def test_malformed_topology_files_give_a_clear_error(tmp_path, content, name):
    (tmp_path / name).write_text(content)
    with pytest.raises(TopologyError) as info:
        load_topology(tmp_path / name)
    assert isinstance(info.value, AgentError) and isinstance(info.value, ValueError)


def test_wrong_size_file_and_bad_names_are_errors(tmp_path):
    (tmp_path / "w.json").write_text(json.dumps({"adjacency": paper_topology().tolist()}))
    with pytest.raises(TopologyError):
        load_topology(tmp_path / "w.json", n=12)
    with pytest.raises(TopologyError):
        make_topology("star", 5)
    with pytest.raises(TopologyError):
        make_topology("chain", 0)
    with pytest.raises(TopologyError):
        make_topology("knn", 5, k=2)  # no positions
