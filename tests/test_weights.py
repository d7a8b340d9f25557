"""Goodness weights (mt_learner.weights): Eq. 8, Eq. 9, projected gradient ascent, tau weights."""
import numpy as np
import pytest
import scipy.sparse as sp

from mt_learner.kernels import ExtraTreesKernel, GaussianKernel
from mt_learner.weights import (activation_gradient, activation_objective, advantage_scale,
                                initial_activations, normalized_advantages,
                                projected_gradient_ascent, tau_weights)


def _kernels():
    rng = np.random.default_rng(0)
    Z = rng.uniform(-2, 2, size=(150, 2))
    gauss = GaussianKernel(max_neighbors=30).fit(Z).gram()       # capped: not symmetric
    tree = ExtraTreesKernel(n_trees=15, random_state=0).fit(Z, Z[:, 0] ** 2).gram()
    return {'gauss': gauss, 'tree': tree}


@pytest.mark.parametrize('name', ['gauss', 'tree'])
def test_eq9_matches_finite_differences_of_eq8(name):
    W = _kernels()[name]
    n = W.shape[0]
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 1, n)
    q = rng.normal(-5, 2, n)
    adv = rng.normal(0, 1, n)
    Z, lam, eta = advantage_scale(q), 0.025, 1.0
    g = activation_gradient(u, W, adv, Z, lam, eta)
    h = 1e-6
    for k in rng.choice(n, 12, replace=False):
        e = np.zeros(n)
        e[k] = h
        fd = (activation_objective(u + e, W, adv, Z, lam, eta)
              - activation_objective(u - e, W, adv, Z, lam, eta)) / (2 * h)
        assert g[k] == pytest.approx(fd, rel=1e-6, abs=1e-8), f'component {k}'


def test_steps_are_bounded_and_u_stays_in_unit_interval():
    W = _kernels()['tree']
    n = W.shape[0]
    rng = np.random.default_rng(2)
    u0 = rng.uniform(0, 1, n)
    adv = rng.normal(0, 1, n)
    u1 = projected_gradient_ascent(u0, W, adv, 1.0, 0.025, 1.0, n_steps=1)
    assert np.max(np.abs(u1 - u0)) <= 0.01 + 1e-15
    u = projected_gradient_ascent(u0, W, adv, 1.0, 0.025, 1.0, n_steps=300)
    assert u.min() >= 0.0 and u.max() <= 1.0
    assert activation_objective(u, W, adv, 1.0, 0.025, 1.0) > \
        activation_objective(u0, W, adv, 1.0, 0.025, 1.0)


@pytest.mark.parametrize('name', ['gauss', 'tree'])
def test_summed_activation_reaches_eta_where_the_data_allow(name):
    from scipy.optimize import lsq_linear
    W = _kernels()[name]
    n = W.shape[0]
    rowsum = np.asarray(W.sum(axis=1)).ravel()
    adv = np.zeros(n)       # no preference: Eq. 8 is then a bounded least-squares problem
    u = projected_gradient_ascent(initial_activations(W, 1.0, rowsum), W, adv, 1.0, 1.0, 1.0,
                                  2000)
    assert u.min() >= 0 and u.max() <= 1
    scale = 1 / np.sqrt(rowsum)
    best = lsq_linear(sp.diags(scale) @ W, scale, bounds=(0, 1)).x   # known optimum
    c_best = activation_objective(best, W, adv, 1.0, 1.0, 1.0)
    c_u = activation_objective(u, W, adv, 1.0, 1.0, 1.0)
    c_0 = activation_objective(np.zeros(n), W, adv, 1.0, 1.0, 1.0)
    assert c_u >= c_best - 0.01 * abs(c_0)
    act = W @ u
    reachable = np.abs(W @ best - 1.0) < 0.05        # where the data allow eta
    assert reachable.mean() > 0.8
    assert np.median(np.abs(act[reachable] - 1.0)) < 0.05


def test_greedy_weights_match_the_known_maximiser():
    # 20 groups of 5 identical states (w = 1 within a group): Eq. 8 per group is
    # sum_j u_j A_j - lam (S - 1)^2 with S = sum_j u_j; its maximiser puts u = 1 on the
    # best actions and at most one fractional u (KKT), which L-BFGS-B finds exactly.
    from scipy.optimize import minimize
    n_groups, size, lam = 20, 5, 1.0
    W = sp.block_diag([np.ones((size, size))] * n_groups, format='csr')
    rng = np.random.default_rng(4)
    adv = rng.normal(0, 1, n_groups * size)
    u = projected_gradient_ascent(initial_activations(W, 1.0), W, adv, 1.0, lam, 1.0, 3000)
    res = minimize(lambda x: -activation_objective(x, W, adv, 1.0, lam, 1.0),
                   np.full(adv.size, 0.2), jac=lambda x: -activation_gradient(
                       x, W, adv, 1.0, lam, 1.0), bounds=[(0, 1)] * adv.size,
                   method='L-BFGS-B', options={'ftol': 1e-14, 'gtol': 1e-12})
    np.testing.assert_allclose(u, res.x, atol=0.03)
    best = adv.reshape(n_groups, size).argmax(axis=1)
    assert np.all(u.reshape(n_groups, size)[np.arange(n_groups), best] > 0.95)


def test_normalised_advantages_are_locally_standardised():
    W = sp.block_diag([np.ones((4, 4))] * 3, format='csr')
    adv = np.array([1.0, 2.0, 3.0, 4.0, 10, 10, 10, 10, -1, 1, -1, 1])
    a = normalized_advantages(W, adv)
    np.testing.assert_allclose(a[:4], (adv[:4] - 2.5) / np.std(adv[:4]))
    np.testing.assert_allclose(a[4:8], 0.0)       # no spread: nobody is better
    np.testing.assert_allclose(a[8:], [-1, 1, -1, 1])
    np.testing.assert_allclose(tau_weights(W, adv, 4.0)[8:], np.exp(4 * np.array([-1, 1, -1, 1])))


def test_tau_weights_stay_bounded_for_an_outlier_in_a_flat_neighbourhood():
    """A row far above neighbours that are all nearly equal (a near-zero local spread, e.g.
    the absorbing time-limit rows that broke flat LAWER) gets at most exp(3 tau)."""
    n = 200
    W = sp.csr_matrix(np.ones((n, n)))
    adv = np.r_[np.full(n - 1, -40.0) + 1e-9 * np.arange(n - 1), -0.3]
    u = tau_weights(W, adv, 4.0)
    assert np.all(np.isfinite(u))
    assert u.max() == pytest.approx(np.exp(12.0)) and u.min() >= np.exp(-12.0) * (1 - 1e-12)
    assert u.argmax() == n - 1


def test_rows_without_similarity_are_rejected():
    W = sp.csr_matrix(np.array([[1.0, 0.0], [0.0, 0.0]]))
    with pytest.raises(ValueError, match='w_ii'):
        activation_gradient(np.ones(2), W, np.zeros(2), 1.0, 0.1, 1.0)


def test_the_ascent_climbs_eq9_and_reaches_the_known_optimum_of_eq8_for_any_z():
    """With Z != 1: a step from inside the box is max_change along Eq. 9's gradient (itself
    checked against finite differences above), and with W = I (no neighbours) Eq. 8 is
    separable, maximised at u_j = clip(eta + A_j / (2 lambda Z), 0, 1)."""
    W = _kernels()['tree']
    n = W.shape[0]
    rng = np.random.default_rng(5)
    u0 = rng.uniform(0.3, 0.7, n)
    adv = rng.normal(0, 1, n)
    Z, lam, eta = advantage_scale(rng.normal(-4, 1, n)), 0.025, 1.0
    assert Z > 3
    g = activation_gradient(u0, W, adv, Z, lam, eta)
    step = projected_gradient_ascent(u0, W, adv, Z, lam, eta, n_steps=1, max_change=1e-3)
    np.testing.assert_allclose(step - u0, 1e-3 * g / np.abs(g).max(), rtol=1e-9, atol=1e-15)

    adv = np.linspace(-1.5, 1.5, 31)
    Z, lam, eta = 4.0, 1.0, 0.5
    u = projected_gradient_ascent(np.full(adv.size, eta), sp.identity(adv.size, format='csr'),
                                  adv, Z, lam, eta, n_steps=400)
    np.testing.assert_allclose(u, np.clip(eta + adv / (2 * lam * Z), 0, 1), atol=0.011)
