"""Two UAVs whose formation slots lie through each other, flown as the distributed stack flies
them: each agent sees the other a control period late (dead-reckoned along its velocity), the
vehicle follows the velocity setpoint with a first-order lag, and the agent integrates its own
v(t) from the setpoint it commanded (agent.loop). Algorithm 1's crowding trigger must keep them
apart (issue 6: the demo's pairs met at 0.16 m while re-forming at 3-5 m/s)."""

import json
from pathlib import Path

import numpy as np
import pytest

from agent.maths.algorithm1 import Gains, control_step
from agent.maths.avoidance import AvoidanceParams, crowded, repulsion_direction, threat_horizon
from agent.maths.limits import VehicleLimits, clamp_velocity
from agent.maths.topology import make_topology

# the demo's avoidance settings and gains (sensing_range_m is for intruders, not for (17))
_SCENARIO = json.loads((Path(__file__).parents[2] / "groundstation/scenarios/demo.json").read_text())
DEMO = AvoidanceParams(**{k: v for k, v in _SCENARIO["avoidance"].items() if k != "sensing_range_m"})
GAINS = Gains(_SCENARIO["gains"]["k1"], _SCENARIO["gains"]["k2"])
SIGMA_S = _SCENARIO["gains"]["sigma_s"]
TAU_S = 0.35  # simvehicle's default velocity time constant
LIMITS = VehicleLimits(max_speed_mps=8.0, max_accel_mps2=3.0)  # agent.settings.DEFAULT_LIMITS
VREF_MAX_LAG_MPS = 1.5  # agent.loop's cap on the commanded-vs-measured velocity


def fly_head_on(lateral_m: float, speed_mps: float, params=DEMO, duration_s=20.0, dt_s=0.05):
    """Minimum distance of two UAVs starting 30 m apart, closing at speed_mps each."""
    x = np.array([[0.0, -15.0], [lateral_m, 15.0]])
    v = np.array([[0.0, speed_mps], [0.0, -speed_mps]])
    slots = np.array([[0.0, 12.0], [lateral_m, -12.0]])  # each slot lies past the other UAV
    w = make_topology("complete", 2)
    setpoint, v_ref = v.copy(), v.copy()
    avoiding = [False, False]
    seen_x, seen_v = x.copy(), v.copy()
    rng = np.random.default_rng(6)
    per_period = round(SIGMA_S / dt_s)
    closest = np.inf
    for k in range(round(duration_s / dt_s)):
        if k % per_period == 0:
            for i in range(2):
                j = 1 - i
                other_x = seen_x[j] + seen_v[j] * SIGMA_S  # a period old, dead-reckoned
                lag = v_ref[i] - v[i]
                own_v = v[i] + lag * min(1.0, VREF_MAX_LAG_MPS / max(np.linalg.norm(lag), 1e-12))
                res = control_step(np.array([x[i], other_x]), np.array([own_v, seen_v[j]]),
                                   slots[[i, j]], w, np.array([avoiding[i], False]), None, GAINS,
                                   params, None, SIGMA_S, rng)
                avoiding[i] = bool(res.avoid[0])
                setpoint[i] = clamp_velocity(own_v[None], (own_v + SIGMA_S * res.u[0])[None],
                                             SIGMA_S, LIMITS)[0]
            v_ref = setpoint.copy()
            seen_x, seen_v = x.copy(), v.copy()
        v = v + (setpoint - v) / TAU_S * dt_s
        x = x + v * dt_s
        closest = min(closest, float(np.linalg.norm(x[0] - x[1])))
    return closest


@pytest.mark.parametrize("speed_mps", [2.0, 3.0, 5.0])
@pytest.mark.parametrize("lateral_m", [0.0, 0.3, 1.5])
def test_a_pair_flying_head_on_through_each_others_slots_never_comes_within_1_m(lateral_m, speed_mps):
    assert fly_head_on(lateral_m, speed_mps) > 1.0


def test_the_look_ahead_grows_with_the_closing_speed_and_zero_stays_literal():
    rel_pos = np.array([[0.0, -20.0], [0.0, -20.0], [0.0, 20.0]])
    rel_vel = np.array([[0.0, 4.0], [0.0, 12.0], [0.0, 12.0]])  # closing, closing fast, receding
    horizon = threat_horizon(rel_pos, rel_vel, DEMO)
    assert horizon[0] == pytest.approx(2.0)  # stops within the fixed look-ahead
    assert horizon[1] == pytest.approx(12.0 / DEMO.accel_mps2)  # braking at half of it each
    assert horizon[2] == pytest.approx(2.0)
    literal = AvoidanceParams(c0_m=2.5, lookahead_s=0.0)
    assert np.all(threat_horizon(rel_pos, rel_vel, literal) == 0.0)
    # 27 m apart closing at 12 m/s: a fixed 2 s look-ahead sees no threat, the scaled one does
    x = np.array([[0.0, 0.0], [0.0, 27.0]])
    v = np.array([[0.0, 6.0], [0.0, -6.0]])
    assert crowded(x, v, DEMO).all()
    assert not crowded(x, v, AvoidanceParams(c0_m=2.5, accel_mps2=1e9, sense_radius_m=30.0)).any()


def test_an_exact_head_on_pair_brakes_and_both_step_to_their_own_right():
    x = np.array([[0.0, 0.0], [0.0, 10.0]])
    v = np.array([[0.0, 3.0], [0.0, -3.0]])
    a3 = repulsion_direction(x, v, DEMO, np.array([0, 1]), np.array([1, 0]))
    assert a3[0, 1] < 0 < a3[1, 1]  # both brake
    assert a3[0, 0] * a3[1, 0] < 0  # and part sideways
    np.testing.assert_allclose(np.linalg.norm(a3, axis=1), 1.0)
