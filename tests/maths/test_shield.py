"""The safety shield (agent.maths.shield): constraints met, nearest command, braking when
infeasible, bitwise pass-through, the split of responsibility."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from agent.errors import AgentError
from agent.maths.limits import VehicleLimits
from agent.maths.shield import (FEASIBLE_TOL, MARGIN_M, ShieldParams, barrier_constraints,
                                max_closing_speed, shield)

SIGMA = 0.5
# a speed limit the random instances never reach: only the acceleration bound is in the QP
LIMITS = VehicleLimits(max_speed_mps=100.0, max_accel_mps2=3.0)
PARAMS = ShieldParams(safety_distance_m=1.0, latency_s=SIGMA)
CAP = LIMITS.max_accel_mps2 * SIGMA
NO_OBSTACLE = (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))


def own(cons, i):
    k = cons.owner == i
    return cons.normal[k], cons.bound[k]


def generic_nearest(w0, v, normal, bound):
    """min ||w - w0||^2 s.t. normal.w >= bound, ||w - v|| <= CAP, by SLSQP from several starts;
    (distance^2, w) of the best feasible answer, or None."""
    cons = [{"type": "ineq", "fun": lambda w: normal @ w - bound, "jac": lambda w: normal},
            {"type": "ineq", "fun": lambda w: CAP ** 2 - np.sum((w - v) ** 2), "jac": lambda w: -2 * (w - v)}]
    best = None
    dim = len(w0)
    starts = [w0, v] + [v + CAP * 0.9 * np.eye(dim)[k] * sgn for k in range(dim) for sgn in (1, -1)]
    for start in starts:
        r = minimize(lambda w: np.sum((w - w0) ** 2), start, jac=lambda w: 2 * (w - w0), constraints=cons,
                     method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
        ok = np.all(normal @ r.x - bound >= -1e-7) and np.linalg.norm(r.x - v) <= CAP + 1e-7
        if ok and (best is None or r.fun < best[0]):
            best = (float(r.fun), r.x)
    return best


def swarm(dim, n_max=5):
    def build(draw):
        n = draw(st.integers(2, n_max))
        coords = st.floats(-6.0, 6.0, allow_nan=False)
        speeds = st.floats(-4.0, 4.0, allow_nan=False)
        x = np.array(draw(st.lists(st.lists(coords, min_size=dim, max_size=dim), min_size=n, max_size=n)))
        v = np.array(draw(st.lists(st.lists(speeds, min_size=dim, max_size=dim), min_size=n, max_size=n)))
        u = np.array(draw(st.lists(st.lists(st.floats(-1.0, 1.0), min_size=dim, max_size=dim),
                                   min_size=n, max_size=n)))
        w0 = v + CAP * u / np.maximum(1.0, np.linalg.norm(u, axis=1, keepdims=True))
        intruder = draw(st.booleans())
        if intruder:
            obs = (np.array([draw(st.lists(coords, min_size=dim, max_size=dim))]),
                   np.array([draw(st.lists(speeds, min_size=dim, max_size=dim))]), np.array([1.0]))
        else:
            obs = (np.zeros((0, dim)), np.zeros((0, dim)), np.zeros(0))
        return x, v, w0, obs
    return st.composite(lambda draw: build(draw))()


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from([2, 3]).flatmap(swarm))
def test_feasible_commands_meet_every_constraint_and_are_the_nearest(case):
    x, v, w0, obs = case
    r = shield(x, v, w0, *obs, PARAMS, LIMITS, SIGMA)
    cons = barrier_constraints(x, v, *obs, PARAMS, LIMITS, SIGMA)
    assert np.all(np.linalg.norm(r.v_cmd - v, axis=1) <= CAP * (1 + 1e-9))
    for i in range(len(x)):
        normal, bound = own(cons, i)
        if not r.intervened[i]:
            assert np.all(normal @ w0[i] - bound >= 0)
            continue
        best = generic_nearest(w0[i], v[i], normal, bound)
        if r.infeasible[i]:
            assert best is None, f"UAV {i} braked though {best[1]} meets its constraints"
            continue
        assert np.all(normal @ r.v_cmd[i] - bound >= -FEASIBLE_TOL)
        assert best is not None
        assert np.sum((r.v_cmd[i] - w0[i]) ** 2) <= best[0] + 1e-6


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.sampled_from([2, 3]).flatmap(lambda dim: swarm(dim, 4)))
def test_no_active_constraint_passes_the_command_through_bitwise(case):
    x, v, w0, obs = case
    # the same swarm spread out, every UAV (and the intruder) far beyond braking distance
    far = x * 1000.0 + np.arange(len(x))[:, None] * 500.0
    r = shield(far, v, w0, obs[0] * 1000.0 + 1e5, *obs[1:], PARAMS, LIMITS, SIGMA)
    assert not r.intervened.any() and not r.infeasible.any()
    assert r.v_cmd.tobytes() == np.asarray(w0, dtype=float).tobytes()


def test_a_uav_that_is_not_held_keeps_its_bits_while_others_are_held():
    x = np.array([[0.0, 0.0], [3.0, 0.0], [100.0, 100.0]])
    v = np.array([[2.0, 0.0], [-2.0, 0.0], [0.1, 0.2]])
    w0 = v + np.array([[0.3, 0.1], [-0.2, 0.0], [1.0 / 3.0, -0.7]])
    r = shield(x, v, w0, *NO_OBSTACLE, PARAMS, LIMITS, SIGMA)
    assert r.intervened.tolist() == [True, True, False]
    assert r.v_cmd[2].tobytes() == w0[2].tobytes()


def test_cooperating_uavs_take_half_the_slack_each_and_an_intruder_leaves_it_all_to_the_uav():
    x = np.array([[0.0, 0.0], [6.0, 0.0]])
    v = np.array([[1.0, 0.0], [-1.0, 0.0]])
    w0 = v + [[1.2, 0.0], [-1.2, 0.0]]  # both want to close faster
    react = SIGMA + PARAMS.lag_s
    gap = 6.0 - 2 * 1.0 * SIGMA - (1.0 + MARGIN_M)  # predicted one period ahead
    slack = max_closing_speed(gap, LIMITS.max_accel_mps2, react) - 2.0  # h' > 0: may close faster
    assert 1.2 < slack < 2.4
    pair = shield(x, v, w0, *NO_OBSTACLE, PARAMS, LIMITS, SIGMA)
    assert pair.intervened.all() and not pair.infeasible.any()
    assert pair.v_cmd - v == pytest.approx(np.array([[slack / 2, 0.0], [-slack / 2, 0.0]]))  # half each

    # UAV 1 replaced by an intruder (radius 0.5: the same centre distance is kept): UAV 0 may
    # take the whole slack, and 1.2 of it passes
    obs = (x[1:], v[1:], np.array([0.5]))
    alone = shield(x[:1], v[:1], w0[:1], *obs, PARAMS, LIMITS, SIGMA)
    assert not alone.intervened.any() and alone.v_cmd[0].tobytes() == w0[0].tobytes()
    w_more = v[:1] + [[1.45, 0.0]]
    assert w_more[0, 0] - v[0, 0] < slack
    assert not shield(x[:1], v[:1], w_more, *obs, PARAMS, LIMITS, SIGMA).intervened.any()


def test_a_deficit_is_every_uavs_whole_to_make_good():
    """Outside the safe set (h' < 0: one of the pair could not brake its half, say squeezed
    between two others) each UAV brakes for all of it, as against an intruder."""
    x = np.array([[0.0, 0.0], [6.0, 0.0]])
    v = np.array([[2.0, 0.0], [-2.0, 0.0]])
    gap = 6.0 - 2 * 2.0 * SIGMA - (1.0 + MARGIN_M)
    deficit = 4.0 - max_closing_speed(gap, LIMITS.max_accel_mps2, SIGMA + PARAMS.lag_s)
    assert 0 < deficit < CAP
    pair = shield(x, v, v.copy(), *NO_OBSTACLE, PARAMS, LIMITS, SIGMA)
    assert pair.v_cmd - v == pytest.approx(np.array([[-deficit, 0.0], [deficit, 0.0]]))
    alone = shield(x[:1], v[:1], v[:1].copy(), x[1:], v[1:], np.array([0.5]), PARAMS, LIMITS, SIGMA)
    assert alone.v_cmd[0] - v[0] == pytest.approx([-deficit, 0.0])


def test_when_the_constraints_cannot_hold_it_brakes_as_hard_as_the_limits_allow():
    # squeezed between two intruders closing fast from both sides
    x = np.array([[0.0, 0.0]])
    v = np.array([[0.0, 0.5]])
    obs = (np.array([[0.0, 4.0], [0.0, -4.0]]), np.array([[0.0, -6.0], [0.0, 6.0]]), np.array([0.5, 0.5]))
    r = shield(x, v, v.copy(), *obs, PARAMS, LIMITS, SIGMA)
    assert r.infeasible.tolist() == [True] and r.intervened.tolist() == [True]
    assert np.linalg.norm(r.v_cmd[0] - v[0]) <= CAP * (1 + 1e-12)
    # braking towards one would fly it faster at the other: it closes on neither faster than now
    assert r.v_cmd[0, 1] == pytest.approx(v[0, 1])

    # a UAV closing on a slow intruder too fast to stop: braking straight back along the line
    obs = (np.array([[5.0, 0.0]]), np.zeros((1, 2)), np.array([0.5]))
    fast = shield(x, np.array([[6.0, 0.0]]), np.array([[6.0, 0.0]]), *obs, PARAMS, LIMITS, SIGMA)
    assert fast.infeasible.tolist() == [True]
    assert fast.v_cmd[0] == pytest.approx([6.0 - CAP, 0.0])


def test_the_barrier_is_the_papers_when_the_period_vanishes():
    gap = np.array([0.0, 0.5, 4.0])
    assert max_closing_speed(gap, 6.0, 0.0) == pytest.approx(np.sqrt(4 * 3.0 * gap))
    assert max_closing_speed(gap, 6.0, 1e-9) == pytest.approx(np.sqrt(4 * 3.0 * gap), rel=1e-6)
    # with a reaction time, braking from s_max covers exactly the gap
    s = max_closing_speed(gap, 6.0, 0.5)
    assert 0.5 * s + s ** 2 / 12.0 == pytest.approx(gap)
    assert max_closing_speed(np.array([-0.25]), 6.0, 0.5) == pytest.approx([-0.5])  # inside: open


@pytest.mark.parametrize("kwargs", [{"safety_distance_m": 0.0}, {"lag_s": -0.1}, {"sense_radius_m": float("nan")},
                                    {"latency_s": True}])
def test_bad_parameters_are_refused(kwargs):
    with pytest.raises(AgentError):
        ShieldParams(**kwargs)


def test_a_thousand_uavs_step_without_a_python_loop_over_pairs():
    rng = np.random.default_rng(5)
    side = int(np.ceil(np.sqrt(1000)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), axis=-1).reshape(-1, 2)[:1000] * 3.0
    v = rng.uniform(-2, 2, size=(1000, 2))
    r = shield(grid, v, v + rng.uniform(-0.5, 0.5, size=(1000, 2)), *NO_OBSTACLE, PARAMS, LIMITS, SIGMA)
    assert r.intervened.any() and r.v_cmd.shape == (1000, 2)
    cons = barrier_constraints(grid, v, *NO_OBSTACLE, PARAMS, LIMITS, SIGMA)
    ok = ~r.infeasible[cons.owner]
    assert np.all((np.sum(cons.normal * r.v_cmd[cons.owner], axis=1) - cons.bound)[ok] >= -FEASIBLE_TOL)
