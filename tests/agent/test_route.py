"""Route follower: the virtual leader's position and velocity along waypoints."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from agent.route import Route, RouteError, leader_at


def test_leader_waits_moves_and_stops():
    r = Route(np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 50.0]]), speed_mps=5.0, start_s=10.0)
    p, v = leader_at(r, 0.0)
    assert np.allclose(p, [0, 0]) and np.allclose(v, [5, 0])
    p, v = leader_at(r, 14.0)
    assert np.allclose(p, [20, 0]) and np.allclose(v, [5, 0])
    p, v = leader_at(r, 10.0 + 110.0 / 5.0)
    assert np.allclose(p, [100, 10]) and np.allclose(v, [0, 5])
    p, v = leader_at(r, 1000.0)
    assert np.allclose(p, [100, 50]) and np.allclose(v, [0, 0])


def test_loop_closes_back_to_start():
    r = Route(np.array([[0.0, 0.0, -10.0], [30.0, 0.0, -10.0]]), 3.0, 0.0, loop=True)
    p, v = leader_at(r, 15.0)  # 45 m: 30 out, 15 back
    assert np.allclose(p, [15, 0, -10]) and np.allclose(v, [-3, 0, 0])


def test_repeated_waypoint_and_single_point():
    r = Route(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 0.0], [10.0, 10.0]]), 1.0, 0.0)
    p, v = leader_at(r, 12.0)
    assert np.allclose(p, [10, 2]) and np.allclose(v, [0, 1])
    p, v = leader_at(Route(np.array([[3.0, 4.0]]), 1.0, 0.0), 50.0)
    assert np.allclose(p, [3, 4]) and np.allclose(v, 0)


@pytest.mark.parametrize(
    "wp, speed",
    [([[0.0, np.nan]], 1.0), ([[0.0, 0.0]], 0.0), ([[0.0, 0.0]], np.inf), ([], 1.0), ([[1.0]], 1.0)],
)
def test_bad_routes_rejected(wp, speed):
    with pytest.raises(RouteError):
        Route(np.array(wp), speed, 0.0)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(-100, 100), st.floats(-100, 100)), min_size=2, max_size=6),
       st.floats(0.1, 20), st.floats(0, 200))
def test_leader_never_outruns_its_speed(points, speed, t):
    r = Route(np.array(points), speed, 0.0)
    p0, v0 = leader_at(r, t)
    p1, _ = leader_at(r, t + 0.5)
    assert np.linalg.norm(p1 - p0) <= speed * 0.5 + 1e-6
    assert np.linalg.norm(v0) <= speed + 1e-9
