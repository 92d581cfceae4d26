import numpy as np
import pytest

from agent.maths.geodesy import global_to_ned, ned_to_global

ORIGIN = (-35.363261, 149.165230, 584.0)


def test_round_trip_is_exact_to_a_millimetre():
    rng = np.random.default_rng(1)
    ned = rng.uniform(-2000, 2000, size=(100, 3))
    lat, lon, alt = ned_to_global(ned, ORIGIN)
    assert np.allclose(global_to_ned(lat, lon, alt, ORIGIN), ned, atol=1e-3)


def test_one_degree_of_latitude_is_about_111_km_north():
    ned = global_to_ned(ORIGIN[0] + 1.0, ORIGIN[1], ORIGIN[2] + 10.0, ORIGIN)
    assert ned[0] == pytest.approx(111319.5, rel=1e-4)
    assert ned[1] == pytest.approx(0.0)
    assert ned[2] == pytest.approx(-10.0)


def test_longitude_shrinks_with_latitude_and_wraps_the_antimeridian():
    east_at_60 = global_to_ned(60.0, 0.001, 0.0, (60.0, 0.0, 0.0))[1]
    east_at_0 = global_to_ned(0.0, 0.001, 0.0, (0.0, 0.0, 0.0))[1]
    assert east_at_60 == pytest.approx(east_at_0 * 0.5, rel=1e-9)
    across = global_to_ned(0.0, -179.9999, 0.0, (0.0, 179.9999, 0.0))[1]
    assert across == pytest.approx(0.0002 * 111319.49, rel=1e-3)
