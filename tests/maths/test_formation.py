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


def test_sparse_and_dense_adjacency_give_the_same_inputs():
    from scipy import sparse

    from agent.maths.avoidance import AvoidanceParams, avoidance_input
    from agent.maths.links import LinkProfile, masked_adjacency
    from agent.maths.shapes import make_shape
    from agent.maths.topology import edges

    rng = np.random.default_rng(7)
    f = make_shape("grid", 90, 4.0)
    w = make_topology("knn", 90, positions=f, k=4)
    ws = sparse.csr_matrix(w)
    x, v = f + rng.normal(size=f.shape), rng.normal(size=f.shape)
    assert np.allclose(formation_input(x, v, f, ws, 0.3, 0.5), formation_input(x, v, f, w, 0.3, 0.5))
    noise = rng.normal(size=f.shape)
    args = (np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]]), 1.0, AvoidanceParams(), None)
    assert np.allclose(avoidance_input(x, v, ws, *args, noise=noise), avoidance_input(x, v, w, *args, noise=noise))
    i, j = edges(w).T
    profile = LinkProfile(loss_p=0.3, seed=1)
    assert np.array_equal(masked_adjacency(profile, ws, i, j, 4).toarray(), masked_adjacency(profile, w, i, j, 4))
