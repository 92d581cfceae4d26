import json
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from agent.errors import AgentError
from agent.maths.shapes import SHAPES, ShapeError, load_shape, make_shape, paper_v, resolve_shape, rotate_heading

R3 = math.sqrt(3.0)


def test_paper_v_is_section_iv_a_exactly():
    # f_i = (x, 0, y, 0): x north, y east, as printed in Section IV-A
    expected = [(2 * R3, 0), (0, 2), (0, -2), (-2 * R3, 4), (-2 * R3, -4), (-4 * R3, 6),
                (-4 * R3, -6), (-6 * R3, 8), (-6 * R3, -8), (-8 * R3, 10), (-8 * R3, -10)]
    assert paper_v().shape == (11, 2)
    assert np.array_equal(paper_v(), np.array(expected, dtype=float))


def test_v_of_11_at_4_m_is_the_paper_v():
    assert np.array_equal(make_shape("v", 11, 4.0), paper_v())


@pytest.mark.parametrize("name", SHAPES)
@pytest.mark.parametrize("n", [1, 2, 7, 11, 30])
def test_every_shape_keeps_neighbours_spacing_apart(name, n):
    shape = make_shape(name, n, 3.0)
    assert shape.shape == (n, 2)
    if n > 1:
        dist, _ = cKDTree(shape).query(shape, k=2)
        # nobody closer than the spacing, and every UAV has a neighbour at exactly the spacing
        assert dist[:, 1].min() == pytest.approx(3.0)
        assert np.allclose(dist[:, 1], 3.0) or name == "grid"


@pytest.mark.parametrize("name", SHAPES)
def test_3d_shapes_have_three_columns_and_the_same_spacing(name):
    shape = make_shape(name, 20, 2.5, dim=3)
    assert shape.shape == (20, 3)
    dist, _ = cKDTree(shape).query(shape, k=2)
    assert dist[:, 1].min() == pytest.approx(2.5)
    if name == "grid":
        assert np.ptp(shape[:, 2]) > 0  # a lattice in 3-D
    else:
        assert np.all(shape[:, 2] == 0)


def test_v_scales_with_spacing_and_circle_is_centred():
    assert np.allclose(make_shape("v", 11, 8.0), 2 * paper_v())
    assert np.allclose(make_shape("circle", 9, 1.0).mean(axis=0), 0.0)


def test_rotate_heading_turns_north_to_east_and_keeps_distances():
    shape = paper_v()
    turned = rotate_heading(shape, 90.0)
    assert np.allclose(turned[0], [0.0, 2 * R3])  # the leader now points east
    assert np.allclose(np.linalg.norm(turned, axis=1), np.linalg.norm(shape, axis=1))
    assert np.allclose(rotate_heading(turned, -90.0), shape)


def test_load_shape_json_and_csv(tmp_path):
    offsets = make_shape("wedge", 6, 2.0)
    (tmp_path / "a.json").write_text(json.dumps({"offsets": offsets.tolist()}))
    (tmp_path / "b.json").write_text(json.dumps(offsets.tolist()))
    (tmp_path / "c.csv").write_text("north_m,east_m\n" + "\n".join(f"{a},{b}" for a, b in offsets))
    for name in ("a.json", "b.json", "c.csv"):
        assert np.allclose(load_shape(tmp_path / name), offsets)
    assert np.allclose(resolve_shape(str(tmp_path / "c.csv"), 6, 1.0), offsets)


@pytest.mark.parametrize("call", [
    lambda: make_shape("hexagon", 5, 1.0),
    lambda: make_shape("v", 0, 1.0),
    lambda: make_shape("v", 5, -1.0),
    lambda: make_shape("v", 5, 1.0, dim=4),
])
def test_bad_shape_arguments_give_a_clear_error(call):
    with pytest.raises(ShapeError) as info:
        call()
    assert isinstance(info.value, AgentError) and isinstance(info.value, ValueError)
    assert str(info.value)


@pytest.mark.parametrize("name,content", [
    ("x.json", "{not json"),
    ("y.json", '{"offsets": [[1, 2], [3]]}'),
    ("q.json", '{"offsets": [[1, "a"]]}'),
    ("i.json", '[[1, Infinity]]'),
    ("z.csv", "1,2\nfoo,bar\n"),
    ("e.csv", ""),
    ("w.txt", "1,2"),
    ("missing.json", None),
])
def test_malformed_shape_files_give_a_clear_error(tmp_path, name, content):
    if content is not None:
        (tmp_path / name).write_text(content)
    with pytest.raises(ShapeError) as info:
        load_shape(tmp_path / name)
    assert isinstance(info.value, AgentError) and isinstance(info.value, ValueError)


def test_a_shape_file_must_fit_the_swarm(tmp_path):
    (tmp_path / "n.json").write_text("[[1, 2]]")
    with pytest.raises(ShapeError, match="need 3"):
        resolve_shape(str(tmp_path / "n.json"), 3, 1.0)
