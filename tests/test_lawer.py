"""LAWER for one template (mt_learner.lawer): optimisation schedule, weights, fallbacks."""
import numpy as np
import pytest

from mt_learner.kernels import GaussianKernel
from mt_learner.lawer import (SOURCE_KERNEL_ONLY, SOURCE_NEAREST, SOURCE_WEIGHTED, LocalLAWER,
                              TemplateLAWER)


def _bandit(n, seed=0):
    """s in [-1, 1], a in [-1, 1], Q(s, a) = -(a - f(s))^2 with f(s) = 0.5 sin(2 s)."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1, 1, (n, 1))
    a = rng.uniform(-1, 1, (n, 1))
    return s, a, -(a[:, 0] - 0.5 * np.sin(2 * s[:, 0])) ** 2


@pytest.mark.parametrize('kernel', ['tree', 'gauss'])
def test_optimised_u_is_in_unit_interval_and_activation_near_eta(kernel):
    s, _, q = _bandit(600)
    m = TemplateLAWER(kernel=kernel, n_trees=30, lam=1.0, n_opt=600, m_opt=200,
                      random_state=0).fit(s / 0.2, q)
    assert m.u_.min() >= 0.0 and m.u_.max() <= 1.0
    act = m.W_ @ m.u_
    assert np.median(np.abs(act - 1.0)) < 0.1
    # the goodness prefers good actions: the u-weighted V lies above the plain local mean
    plain = LocalLAWER(m.kernel_, m.support_, q, np.ones_like(q)).values(m.support_, m.W_)
    assert np.mean(m.values_) > np.mean(plain) + 0.05
    assert np.corrcoef(m.u_, m.advantages_)[0, 1] > 0.3


def test_schedule_of_value_updates_and_kernel_refits():
    s, _, q = _bandit(300)
    m = TemplateLAWER(kernel='tree', n_trees=10, n_opt=100, m_opt=40, random_state=0)
    m.fit(s / 0.2, q)   # first kernel (to Q~), refit to its V at step 0, then at 40 and 80
    assert (m.n_gradient_steps_, m.n_kernel_fits_) == (100, 4)
    m.update(q + 1.0)                        # next FQI iteration: steps 100..199
    assert (m.n_gradient_steps_, m.n_kernel_fits_) == (200, 6)   # refits at 120, 160
    g = TemplateLAWER(kernel='gauss', n_opt=100, m_opt=40).fit(s / 0.2, q)
    assert g.n_kernel_fits_ == 1             # the Gaussian kernel does not depend on V


def test_exploration_weights_keep_more_neighbours():
    s, _, q = _bandit(600)
    m = TemplateLAWER(kernel='gauss', eta=1.0, eta_exp=20.0, n_opt=300, n_opt_exp=300,
                      random_state=0).fit(s / 0.2, q).fit_exploration()
    assert m.u_exp_.min() >= 0 and m.u_exp_.max() <= 1
    assert np.median(m.W_ @ m.u_exp_) > 2 * np.median(m.W_ @ m.u_)


def test_tau_weighting_is_the_original_lawer():
    s, _, q = _bandit(400)
    m = TemplateLAWER(kernel='gauss', weighting='tau', tau=4.0).fit(s / 0.2, q)
    m.fit_exploration()
    assert np.all(m.u_ > 0)
    np.testing.assert_array_equal(m.u_exp_, m.u_)
    assert np.corrcoef(np.log(m.u_), m.advantages_)[0, 1] > 0.5
    assert m.n_gradient_steps_ == 0


def test_fallbacks_low_activation_and_no_neighbour():
    Z = np.array([[0.0], [0.1], [5.0], [5.1]])
    q = np.array([1.0, 2.0, 10.0, 20.0])
    u = np.array([1.0, 1.0, 0.0, 0.0])           # the right cluster has no active sample
    theta = np.array([[0.0], [1.0], [2.0], [3.0]])
    kern = GaussianKernel().fit(Z)
    model = LocalLAWER(kern, Z, q, u, theta, u, ridge=1e-2, min_activation=1e-2)
    res = model.evaluate(np.array([[0.05], [5.05], [50.0]]), covariance=True)
    assert list(res['source']) == [SOURCE_WEIGHTED, SOURCE_KERNEL_ONLY, SOURCE_NEAREST]
    assert res['values'][0] == pytest.approx(1.5, abs=1e-6)
    assert res['values'][1] == pytest.approx(15.0, abs=1e-6)   # plain kernel average
    nearest = model.evaluate(np.array([[5.1]]))['values'][0]
    assert res['values'][2] == pytest.approx(nearest)           # value of the nearest state
    assert np.isnan(res['cov'][2]).all()                        # the policy substitutes
    assert np.all(np.isfinite(res['cov'][:2]))


def test_a_higher_min_activation_keeps_far_active_rows_from_setting_a_value():
    """Four close rows, all bad (u near 0), and two far good rows with a little weight: the
    u-weighted estimate follows the far rows until min_activation sends it to the kernel
    weights alone (as swingup1's V^m5 right after m0)."""
    Z = np.array([[0.0], [0.05], [0.1], [0.15], [2.0], [2.1]])
    q = np.array([-28.0, -28.5, -27.5, -28.0, -0.2, -0.4])
    u = np.array([0.002] * 4 + [1.0, 1.0])
    kern = GaussianKernel().fit(Z)
    at = np.array([[0.075]])
    low = LocalLAWER(kern, Z, q, u, ridge=1.0, min_activation=1e-2, interpolate=True)
    high = LocalLAWER(kern, Z, q, u, ridge=1.0, min_activation=0.1, interpolate=True)
    res_low, res_high = low.evaluate(at), high.evaluate(at)
    assert 0.01 < float(np.asarray(res_low['weights'] @ u).ravel()[0]) < 0.1
    assert res_low['source'][0] == SOURCE_WEIGHTED and res_low['values'][0] > -20.0
    assert res_high['source'][0] == SOURCE_KERNEL_ONLY
    assert res_high['values'][0] == pytest.approx(-27.7, abs=0.3)


def test_bad_arguments_raise():
    s, _, q = _bandit(50)
    with pytest.raises(ValueError, match="kernel must be"):
        TemplateLAWER(kernel='rbf').fit(s, q)
    with pytest.raises(ValueError, match='q must be'):
        TemplateLAWER(kernel='gauss').fit(s, q[:-1])
    other = GaussianKernel().fit(s[:10])
    with pytest.raises(ValueError, match='warm-start kernel'):
        TemplateLAWER(kernel='gauss').fit(s, q, kernel=other)
    with pytest.raises(ValueError, match='u_init'):
        TemplateLAWER(kernel='gauss').fit(s, q, u_init=np.ones(3))


@pytest.mark.parametrize('kernel', ['gauss', 'tree'])
def test_the_exploration_covariance_is_u_exp_weighted_around_the_u_weighted_mean(kernel):
    """Sigma(s) = sum_i w_i(s) u_exp_i (theta_i - mu)(theta_i - mu)^T / sum_i w_i(s) u_exp_i
    with mu(s) from the goodness u: the exploration weights, not u, weigh the spread."""
    s, a, q = _bandit(500)
    theta = np.concatenate([a, np.random.default_rng(1).uniform(-1, 1, (500, 1))], axis=1)
    m = TemplateLAWER(kernel=kernel, n_trees=20, eta=1.0, eta_exp=20.0, n_opt=300,
                      n_opt_exp=300, random_state=0).fit(s / 0.2, q).fit_exploration()
    assert np.abs(m.u_exp_ / m.u_exp_.sum() - m.u_ / m.u_.sum()).max() > 1e-3
    res = m.local_model(theta).evaluate(np.linspace(-0.8, 0.8, 9)[:, None] / 0.2,
                                        covariance=True)
    assert np.all(res['source'] == SOURCE_WEIGHTED)
    W = res['weights']
    W = np.asarray(W.todense() if hasattr(W, 'todense') else W @ np.eye(500))
    for j, mu in enumerate(res['mean']):
        w = W[j] * m.u_exp_
        d = theta - mu
        np.testing.assert_allclose(res['cov'][j], (w[:, None] * d).T @ d / w.sum(),
                                   rtol=1e-9, atol=1e-12)
        w_u = W[j] * m.u_
        assert not np.allclose(res['cov'][j], (w_u[:, None] * d).T @ d / w_u.sum(),
                               rtol=1e-3), 'the u-weighted covariance'
