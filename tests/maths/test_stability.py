"""The stability analysis against simulation of (1) + (12), and the paper's conditions."""

import math

import numpy as np
import pytest

from agent.maths.formation import double_integrator_step, formation_input
from agent.maths.links import LinkProfile, link_mask
from agent.maths.metrics import formation_error
from agent.maths.shapes import make_shape, paper_v
from agent.maths.stability import (analyse, closed_loop_matrix, convergence_rate, design_gains,
                                   jointly_connected, laplacian_spectrum, lemma_iii1_constants,
                                   mode_radius, paper_condition, schedule_joint_connectivity,
                                   spectral_radius, steps_to_shrink)
from agent.maths.topology import make_topology, paper_topology


def simulate(w_of_slot, f, sigma, k1, k2, steps, seed=0):
    """Formation error (positions) and full disagreement (positions and velocities) per step."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-20, 20, size=f.shape)
    v = rng.uniform(-1, 1, size=f.shape)
    pos_err, state_err = [], []
    for t in range(steps):
        pos_err.append(formation_error(x, f))
        state_err.append(math.hypot(formation_error(x, f), formation_error(v, np.zeros_like(v))))
        u = formation_input(x, v, f, w_of_slot(t), k1, k2)
        x, v = double_integrator_step(x, v, u, sigma)
    return np.array(pos_err), np.array(state_err)


def measured_rate(err, start, stop, window=60):
    """Per-step decay of the error's envelope between two windows (oscillating modes make the
    error itself wobble, its windowed maximum does not)."""
    a = err[start:start + window].max()
    b = err[stop - window:stop].max()
    return (b / a) ** (1.0 / (stop - start - window))


CASES = [
    ("paper", None, 0.5, 0.4, 0.39, 2500),
    ("paper", None, 0.5, "design", None, 800),
    ("ring", None, 0.5, 0.4, 0.39, 800),
    ("knn", 3, 0.2, 0.6, 0.5, 600),
    ("complete", None, 0.5, 0.1, 0.3, 120),
]


@pytest.mark.parametrize("name,k,sigma,k1,k2,steps", CASES)
def test_error_decays_at_the_rate_the_spectral_radius_predicts(name, k, sigma, k1, k2, steps):
    f = paper_v()
    w = make_topology(name, 11, positions=f, k=k)
    if k1 == "design":
        k1, k2, _ = design_gains(w, sigma)
    radius = spectral_radius(laplacian_spectrum(w), sigma, k1, k2)
    assert radius < 1
    _, err = simulate(lambda t: w, f, sigma, k1, k2, steps)
    rate = measured_rate(err, steps // 3, steps, window=steps // 10)
    assert rate == pytest.approx(radius, abs=2e-3), (rate, radius)
    assert err[-1] < err[0] * 1e-2


def test_gains_outside_the_exact_region_diverge_at_the_predicted_rate():
    # sigma = 1 with the paper's K breaks sigma k1 < k2 and is unstable on the paper graph
    w = paper_topology()
    radius = spectral_radius(laplacian_spectrum(w), 1.0, 0.4, 0.39)
    assert radius > 1
    _, err = simulate(lambda t: w, paper_v(), 1.0, 0.4, 0.39, 400)
    assert err[-1] > 100 * err[0]
    assert measured_rate(err, 150, 400) == pytest.approx(radius, abs=2e-3)


def test_the_paper_condition_is_sufficient_but_not_necessary():
    rng = np.random.default_rng(5)
    for name in ("paper", "ring", "complete", "chain"):
        w = make_topology(name, 11)
        lam = laplacian_spectrum(w)
        hits = 0
        for _ in range(400):
            sigma, k1, k2 = rng.uniform(0.05, 1.0), rng.uniform(0.01, 1), rng.uniform(0.01, 1)
            if paper_condition(sigma, k1, k2, lam[-1]):
                hits += 1
                assert spectral_radius(lam, sigma, k1, k2) < 1
        assert hits > 5
    # designed gains on the paper graph sit outside the paper's condition and still converge
    k1, k2, radius = design_gains(paper_topology(), 0.5)
    assert not paper_condition(0.5, k1, k2, laplacian_spectrum(paper_topology())[-1])
    assert radius < spectral_radius(laplacian_spectrum(paper_topology()), 0.5, 0.4, 0.39)


@pytest.mark.parametrize("model", ["paper", "commanded"])
def test_mode_radius_is_the_closed_loop_matrix_spectral_radius(model):
    rng = np.random.default_rng(2)
    for _ in range(200):
        sigma, lam, k1, k2 = rng.uniform(0.01, 2), rng.uniform(0.01, 10), rng.uniform(0, 2), rng.uniform(0, 2)
        exact = np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(sigma, lam, k1, k2, model))))
        assert mode_radius(sigma, lam, k1, k2, model) == pytest.approx(exact, rel=1e-9, abs=1e-12)


def test_commanded_model_predicts_a_vehicle_that_flies_its_setpoint():
    # x(t+1) = x(t) + sigma v(t+1): the loop an agent closes through a velocity-tracking vehicle
    f, w, sigma, k1, k2 = paper_v(), make_topology("ring", 11), 0.5, 0.4, 0.39
    radius = spectral_radius(laplacian_spectrum(w), sigma, k1, k2, "commanded")
    assert radius != pytest.approx(spectral_radius(laplacian_spectrum(w), sigma, k1, k2), abs=1e-3)
    rng = np.random.default_rng(0)
    x, v = rng.uniform(-20, 20, size=f.shape), rng.uniform(-1, 1, size=f.shape)
    err = []
    for _ in range(600):
        err.append(math.hypot(formation_error(x, f), formation_error(v, np.zeros_like(v))))
        v = v + sigma * formation_input(x, v, f, w, k1, k2)
        x = x + sigma * v
    assert measured_rate(np.array(err), 200, 600) == pytest.approx(radius, abs=2e-3)
    with pytest.raises(ValueError):
        spectral_radius(laplacian_spectrum(w), sigma, k1, k2, "euler")


def test_designed_gains_beat_a_fine_grid_within_bounds():
    ws = [paper_topology(), make_topology("ring", 11)]
    k1, k2, radius = design_gains(ws, 0.5, bounds=((0.01, 0.8), (0.01, 0.8)))
    assert 0.01 <= k1 <= 0.8 and 0.01 <= k2 <= 0.8
    lam = np.concatenate([laplacian_spectrum(w) for w in ws])
    assert radius == pytest.approx(spectral_radius(lam, 0.5, k1, k2))
    grid = np.linspace(0.01, 0.8, 120)
    g1, g2 = np.meshgrid(grid, grid)
    best_grid = mode_radius(0.5, lam[lam > 1e-9][None, None, :], g1[..., None], g2[..., None]).max(axis=2).min()
    assert radius <= best_grid + 1e-9


def test_steps_to_shrink_and_lemma_iii1_bound():
    r = 0.98
    n = steps_to_shrink(r)
    assert r**n <= 1e-3 < r ** (n - 1)
    assert steps_to_shrink(1.0) == math.inf
    m = closed_loop_matrix(0.5, 2.0, 0.4, 0.39)
    s, v = lemma_iii1_constants(m, 0.05)
    for t in range(1, 200):
        assert np.linalg.norm(np.linalg.matrix_power(m, t), 2) <= convergence_rate(t, s, v)


def test_assumption1_schedules_converge_and_a_disconnecting_one_does_not():
    f = paper_v()
    w = paper_topology()
    profile = LinkProfile(schedule="assumption1", interval_slots=4, kappa_slots=2, seed=9)
    assert profile.meets_assumption1
    steps = 1500
    schedule = [link_mask(profile, w, t) for t in range(steps)]
    assert schedule_joint_connectivity(schedule.__getitem__, steps, 4).all()
    # links really fail: some slots are disconnected
    assert not all(jointly_connected([wt]) for wt in schedule[:40])
    k1, k2, _ = design_gains([w] + schedule[:64], 0.5)
    _, err = simulate(schedule.__getitem__, f, 0.5, k1, k2, steps)
    assert err[-1] < 1e-3 * err[0]

    # the same schedule, but the link between the leader and UAV 2 never comes back
    cut = [wt.copy() for wt in schedule]
    for wt in cut:
        wt[0, 1] = wt[1, 0] = 0.0
    assert not schedule_joint_connectivity(cut.__getitem__, steps, 4).any()
    _, err_cut = simulate(cut.__getitem__, f, 0.5, k1, k2, steps)
    assert err_cut[-1] > 0.2 * err_cut[0]


def test_analyse_reports_the_paper_example_and_refuses_disconnected_graphs():
    a = analyse(paper_topology(), 0.5, 0.4, 0.39)
    assert a.connected and a.paper_condition and a.paper_condition_switching and a.stable
    assert a.lemma_iii2_bound == pytest.approx(4.0)
    assert a.steps_to_1000x == steps_to_shrink(a.spectral_radius)
    apart = analyse(make_topology("disk", 11, positions=make_shape("line", 11, 5.0), radius_m=4.0), 0.5, 0.4, 0.39)
    assert not apart.connected and not apart.stable and apart.steps_to_1000x is None
    assert not analyse(paper_topology(), 1.0, 0.4, 0.39).stable
