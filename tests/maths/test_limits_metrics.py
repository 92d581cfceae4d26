import math

import numpy as np
import pytest

from agent.errors import AgentError
from agent.maths.limits import VehicleLimits, clamp_velocity
from agent.maths.metrics import (aggregation_coefficient, close_pairs, formation_error, min_distance,
                                 min_separation, velocity_disagreement)
from agent.maths.shapes import paper_v


def test_acceleration_then_speed_limits():
    lim = VehicleLimits(max_speed_mps=5.0, max_accel_mps2=2.0)
    v = np.array([[0.0, 0.0], [4.0, 0.0]])
    out = clamp_velocity(v, np.array([[10.0, 0.0], [4.0, 10.0]]), 0.5, lim)
    assert np.allclose(out[0], [1.0, 0.0])  # 2 m/s^2 for 0.5 s
    assert np.linalg.norm(out[1]) <= 5.0 + 1e-12
    assert clamp_velocity(v, v * 3, 0.5, None) is not None


def test_3d_rates_geofence_and_minimum_altitude():
    lim = VehicleLimits(max_speed_mps=10.0, max_accel_mps2=100.0, max_climb_mps=2.0,
                        max_descent_mps=1.0, geofence_radius_m=50.0, min_alt_m=5.0)
    x = np.array([[60.0, 0.0, -20.0], [0.0, 0.0, -4.0], [0.0, 0.0, -20.0]])
    v = np.zeros((3, 3))
    cmd = np.array([[3.0, 1.0, 0.0], [0.0, 0.0, 0.8], [0.0, 0.0, -5.0]])
    out = clamp_velocity(v, cmd, 1.0, lim, x)
    assert out[0, 0] == pytest.approx(0.0) and out[0, 1] == pytest.approx(1.0)  # no further out
    assert out[1, 2] == 0.0  # below 5 m: no descent
    assert out[2, 2] == pytest.approx(-2.0)  # climb rate


@pytest.mark.parametrize("kwargs", [
    {"max_speed_mps": 0.0, "max_accel_mps2": 1.0},
    {"max_speed_mps": 1.0, "max_accel_mps2": -1.0},
    {"max_speed_mps": 1.0, "max_accel_mps2": 1.0, "geofence_radius_m": 0.0},
])
def test_bad_limits(kwargs):
    with pytest.raises(AgentError):
        VehicleLimits(**kwargs)


def test_metrics():
    f = paper_v()
    assert formation_error(f + [5.0, 3.0], f) == pytest.approx(0.0)
    assert formation_error(f * 2, f) == pytest.approx(np.sqrt(np.mean(np.sum((f - f.mean(0)) ** 2, 1))))
    assert velocity_disagreement(np.tile([1.0, 2.0], (5, 1))) == pytest.approx(0.0)
    x = np.array([[1.0, 0.0], [-1.0, 0.0]])
    assert aggregation_coefficient(x) == pytest.approx(math.sqrt(2) / 2)  # ||x - xbar|| / N
    assert min_separation(f) == pytest.approx(4.0)
    assert min_separation(f[:1]) == math.inf
    assert min_distance(f, np.array([[2 * math.sqrt(3) + 3.0, 0.0]])) == pytest.approx(3.0)
    assert min_distance(f, np.zeros((0, 2))) == math.inf
    assert close_pairs(f, 4.5).shape[1] == 2 and len(close_pairs(f, 3.9)) == 0
