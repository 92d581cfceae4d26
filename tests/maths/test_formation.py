import numpy as np

from agent.maths.formation import double_integrator_step, formation_input
from agent.maths.shapes import paper_v
from agent.maths.topology import make_topology


def test_vectorised_input_is_equation_3_term_by_term():
    rng = np.random.default_rng(0)
    n = 9
    w = (rng.uniform(size=(n, n)) < 0.4) * rng.uniform(0.5, 2.0, size=(n, n))
    w = np.triu(w, 1) + np.triu(w, 1).T
    x, v, f = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    k1, k2 = 0.4, 0.39
    expected = np.zeros((n, 3))
    for i in range(n):
        for j in range(n):
            expected[i] += w[i, j] * (k1 * ((x[j] - x[i]) - (f[j] - f[i])) + k2 * (v[j] - v[i]))
    assert np.allclose(formation_input(x, v, f, w, k1, k2), expected)


def test_a_translated_moving_formation_gets_no_input_and_momentum_is_conserved():
    f = paper_v()
    w = make_topology("paper", 11)
    x = f + np.array([30.0, -7.0])
    v = np.tile([2.0, 1.0], (11, 1))
    assert np.allclose(formation_input(x, v, f, w, 0.4, 0.39), 0.0)
    rng = np.random.default_rng(1)
    x, v = rng.normal(size=(11, 2)), rng.normal(size=(11, 2))
    assert np.allclose(formation_input(x, v, f, w, 0.4, 0.39).sum(axis=0), 0.0)


def test_double_integrator_is_equation_1():
    x, v, u = np.ones((2, 2)), np.full((2, 2), 2.0), np.full((2, 2), -4.0)
    x1, v1 = double_integrator_step(x, v, u, 0.5)
    assert np.allclose(x1, 2.0) and np.allclose(v1, 0.0)
