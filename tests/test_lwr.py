"""Locally weighted linear regression and local covariance (mt_learner.lwr)."""
import numpy as np
import pytest
import scipy.sparse as sp

from mt_learner.lwr import LocalCovariance, LocallyWeightedLinearRegression


def test_recovers_a_linear_function_exactly_without_ridge():
    rng = np.random.default_rng(0)
    Z = rng.normal(size=(50, 3))
    Y = np.stack([1.0 + Z @ [2.0, -1.0, 0.5], -3.0 + Z @ [0.0, 1.0, 1.0]], axis=1)
    W = sp.csr_matrix(rng.uniform(0.1, 1.0, size=(7, 50)))
    Zq = rng.normal(size=(7, 3))
    pred, act = LocallyWeightedLinearRegression(ridge=0.0).fit(Z, Y).predict_from_weights(W, Zq)
    expected = np.stack([1.0 + Zq @ [2.0, -1.0, 0.5], -3.0 + Zq @ [0.0, 1.0, 1.0]], axis=1)
    np.testing.assert_allclose(pred, expected, atol=1e-9)
    np.testing.assert_allclose(act, np.asarray(W.sum(axis=1)).ravel())


def test_matches_a_direct_weighted_ridge_solve():
    rng = np.random.default_rng(1)
    Z = rng.normal(size=(40, 2))
    y = np.sin(Z[:, 0]) + Z[:, 1] ** 2
    u = rng.uniform(0, 1, 40)
    w = rng.uniform(0, 1, 40)
    zq = np.array([0.3, -0.2])
    rho = 0.05
    pred, _ = LocallyWeightedLinearRegression(rho).fit(Z, y, u).predict_from_weights(
        sp.csr_matrix(w[None, :]), zq[None, :])
    c = w * u
    X = np.column_stack([np.ones(40), Z - zq])
    P = np.diag([0.0, 1.0, 1.0]) * rho * c.sum()         # ridge on the slope only
    beta = np.linalg.solve(X.T @ (c[:, None] * X) + P, X.T @ (c * y))
    assert pred[0] == pytest.approx(beta[0], rel=1e-10)


def test_large_ridge_gives_the_weighted_mean_and_single_neighbour_is_well_posed():
    rng = np.random.default_rng(2)
    Z = rng.normal(size=(30, 4))
    y = rng.normal(size=30)
    w = rng.uniform(0, 1, 30)
    reg = LocallyWeightedLinearRegression(ridge=1e9).fit(Z, y)
    pred, _ = reg.predict_from_weights(sp.csr_matrix(w[None, :]), np.zeros((1, 4)))
    assert pred[0] == pytest.approx(np.sum(w * y) / w.sum(), rel=1e-6)
    one = np.zeros((1, 30))
    one[0, 5] = 0.7                                      # only one active neighbour
    pred, _ = LocallyWeightedLinearRegression(1e-2).fit(Z, y).predict_from_weights(
        sp.csr_matrix(one), np.ones((1, 4)))
    assert pred[0] == pytest.approx(y[5])


def test_zero_activation_gives_nan():
    reg = LocallyWeightedLinearRegression().fit(np.zeros((3, 1)), np.ones(3), np.zeros(3))
    pred, act = reg.predict_from_weights(sp.csr_matrix(np.ones((2, 3))), np.zeros((2, 1)))
    assert np.all(np.isnan(pred)) and np.all(act == 0)


def test_local_covariance_around_a_given_mean():
    rng = np.random.default_rng(3)
    theta = rng.normal(size=(25, 3))
    u = rng.uniform(0, 1, 25)
    w = rng.uniform(0, 1, (2, 25))
    mean = rng.normal(size=(2, 3))
    cov, act = LocalCovariance().fit(theta, u).predict_from_weights(sp.csr_matrix(w), mean)
    for r in range(2):
        c = w[r] * u
        d = theta - mean[r]
        np.testing.assert_allclose(cov[r], (c[:, None] * d).T @ d / c.sum(), atol=1e-12)
        assert np.all(np.linalg.eigvalsh(cov[r]) >= -1e-12)


def test_bad_inputs_raise():
    reg = LocallyWeightedLinearRegression()
    with pytest.raises(ValueError, match='sample_weight'):
        reg.fit(np.zeros((3, 1)), np.zeros(3), -np.ones(3))
    with pytest.raises(ValueError, match='ridge'):
        LocallyWeightedLinearRegression(-1).fit(np.zeros((3, 1)), np.zeros(3))
    reg.fit(np.zeros((3, 1)), np.zeros(3))
    with pytest.raises(ValueError, match='queries x support'):
        reg.predict_from_weights(sp.csr_matrix(np.ones((2, 4))), np.zeros((2, 1)))


def test_interpolate_bounds_extrapolation_by_the_active_neighbours_targets():
    # Two active neighbours on a steep line, the query far beyond them: the local linear fit
    # extrapolates (here above every target), the interpolating fit stays within their
    # range; the zero-weight sample (u = 0) does not widen the range.
    Z = np.array([[0.0], [1.0], [50.0]])
    y = np.array([-10.0, -2.0, 100.0])
    u = np.array([1.0, 1.0, 0.0])
    W = sp.csr_matrix(np.ones((2, 3)))
    Zq = np.array([[10.0], [0.5]])
    raw, _ = LocallyWeightedLinearRegression(0.0).fit(Z, y, u).predict_from_weights(W, Zq)
    assert raw[0] > 0                                     # the extrapolation the bound removes
    reg = LocallyWeightedLinearRegression(0.0, clamp=True).fit(Z, y, u)
    pred, _ = reg.predict_from_weights(W, Zq)
    assert pred[0] == pytest.approx(-2.0)
    assert pred[1] == pytest.approx(raw[1])               # inside the range: unchanged
    lo, hi = reg.bounds(W)
    np.testing.assert_allclose(lo[:, 0], -10.0)
    np.testing.assert_allclose(hi[:, 0], -2.0)


def test_interpolate_bounds_with_a_factored_tree_kernel():
    from mt_learner.kernels.tree import FactoredWeights
    # 2 leaves x 4 samples; the query sits in leaf 0 only (one tree)
    lt = sp.csr_matrix(np.array([[1, 1, 0, 0], [0, 0, 1, 1]], float))
    q = sp.csr_matrix(np.array([[1.0, 0.0]]))
    W = FactoredWeights(q, lt)
    Z = np.array([[0.0], [1.0], [2.0], [3.0]])
    y = np.array([-5.0, -1.0, 7.0, 9.0])
    reg = LocallyWeightedLinearRegression(0.0, clamp=True).fit(Z, y)
    lo, hi = reg.bounds(W)
    assert (lo[0, 0], hi[0, 0]) == (-5.0, -1.0)
    pred, _ = reg.predict_from_weights(W, np.array([[4.0]]))
    assert pred[0] == pytest.approx(-1.0)                 # raw fit would give +11
