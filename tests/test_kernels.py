"""Kernels (mt_learner.kernels): Gaussian (sparse cutoff) and the adaptive tree kernel (Eq. 5)."""
import numpy as np
import pytest
import scipy.sparse as sp

from mt_learner.kernels import ExtraTreesKernel, GaussianKernel, TreeEnsemble, TreeKernel
from mt_learner.kernels.tree import FactoredWeights


def _dense(W):
    return W.tocsr().toarray() if hasattr(W, 'tocsr') else np.asarray(W)


# -- Gaussian ------------------------------------------------------------------------------
def test_gaussian_matches_formula_within_cutoff():
    rng = np.random.default_rng(0)
    Z = rng.normal(size=(60, 2))
    k = GaussianKernel(cutoff=1e-3, max_neighbors=1000).fit(Z)
    W = _dense(k.gram())
    full = np.exp(-((Z[:, None, :] - Z[None, :, :]) ** 2).sum(-1))
    expected = np.where(full >= 1e-3, full, 0.0)
    np.testing.assert_allclose(W, expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(np.diag(W), 1.0)
    np.testing.assert_allclose(W, W.T)


def test_gaussian_neighbor_cap_keeps_rows_sparse_by_distance():
    rng = np.random.default_rng(4)
    Z = 0.1 * rng.normal(size=(500, 2))  # distinct states, all within the cutoff radius
    k = GaussianKernel(max_neighbors=25).fit(Z)
    W = k.gram().tocsr()
    assert sp.issparse(W) and W.nnz == 500 * 25
    d = np.sqrt(((Z[:, None, :] - Z[None, :, :]) ** 2).sum(-1))
    for i in (0, 17, 499):  # the kept ones are the 25 nearest
        np.testing.assert_array_equal(np.sort(W[i].indices), np.sort(np.argsort(d[i])[:25]))
    Wq = k.weights(np.array([[50.0, 0.0]]))  # far away: no neighbour at all
    assert Wq.nnz == 0


def test_gaussian_neighbor_cap_keeps_every_tie():
    """500 identical states (a swing-up's start state): no tie is cut, so the newest rows
    count as much as the first ones; a distinct state just beyond the ties is not kept."""
    Z = np.vstack([np.zeros((500, 2)), [[0.01, 0.0]]])
    k = GaussianKernel(max_neighbors=100).fit(Z)
    W = k.gram().tocsr()
    assert W[0].nnz == 500 and W[499].nnz == 500 and 500 not in W[0].indices
    np.testing.assert_array_equal(W[:500, :500].toarray(), 1.0)
    # seen from the distinct state, the 500 others all lie at the same distance: all kept
    assert W[500].nnz == 501 and W[500, 500] == 1.0


def test_gaussian_rejects_bad_input():
    with pytest.raises(ValueError, match='cutoff'):
        GaussianKernel(cutoff=2.0).fit(np.zeros((3, 1)))
    k = GaussianKernel().fit(np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r'\(n, 2\)'):
        k.weights(np.zeros((1, 3)))


# -- tree kernel -----------------------------------------------------------------------------
@pytest.fixture(scope='module')
def small_tree():
    rng = np.random.default_rng(1)
    Z = rng.uniform(-1, 1, size=(80, 2))
    y = np.sin(3 * Z[:, 0]) + Z[:, 1] ** 2
    est = ExtraTreesKernel(n_trees=10, n_min=5, random_state=3).fit(Z, y)
    return Z, y, est


def test_tree_kernel_equals_naive_leaf_sharing_fraction(small_tree):
    Z, _, est = small_tree
    leaves = est.ensemble_.apply(Z)             # (N, M) leaf per sample and tree
    naive = np.zeros((len(Z), len(Z)))
    for i in range(len(Z)):
        for j in range(len(Z)):
            naive[i, j] = np.mean(leaves[i] == leaves[j])      # Eq. 5
    W = _dense(est.gram())
    np.testing.assert_allclose(W, naive, atol=1e-12)
    np.testing.assert_allclose(W, W.T, atol=1e-12)
    np.testing.assert_allclose(np.diag(W), 1.0)
    # a new state: fraction of trees in which it shares the support state's leaf
    zq = np.array([[0.1, -0.3], [0.9, 0.9]])
    lq = est.ensemble_.apply(zq)
    expected = (lq[:, None, :] == leaves[None, :, :]).mean(-1)
    np.testing.assert_allclose(_dense(est.weights(zq)), expected, atol=1e-12)


def test_compiled_traversal_matches_sklearn_apply():
    from sklearn.ensemble import ExtraTreesRegressor
    rng = np.random.default_rng(2)
    Z = rng.normal(size=(400, 3))
    y = Z[:, 0] * Z[:, 1] + rng.normal(scale=0.1, size=400)
    forest = ExtraTreesRegressor(n_estimators=7, min_samples_split=4, random_state=0).fit(Z, y)
    ens = TreeEnsemble.from_sklearn(forest, 3)
    queries = np.concatenate([Z, rng.normal(size=(30000, 3))])   # small- and large-batch paths
    expected = forest.apply(queries) + ens.offsets[None, :]
    np.testing.assert_array_equal(ens.apply(queries[:50]), expected[:50])
    np.testing.assert_array_equal(ens.apply(queries), expected)


def test_leaves_are_smaller_than_n_min_and_rows_stay_sparse():
    rng = np.random.default_rng(3)
    Z = rng.normal(size=(2000, 4))
    est = ExtraTreesKernel(n_trees=20, n_min=7, random_state=0).fit(Z, np.zeros(2000))
    sizes = np.bincount(est.kernel_.support_leaves.ravel())
    assert sizes.max() < 7          # constant targets still split (tie-breaking jitter)
    W = est.gram()
    assert sp.issparse(W)
    assert W.nnz <= 2000 * 20 * 6   # linear in N: at most M (n_min - 1) per row


def test_identical_states_use_the_factored_form():
    Z = np.zeros((300, 2))          # no tree can split identical states
    est = ExtraTreesKernel(n_trees=5, random_state=0).fit(Z, np.arange(300.0))
    W = est.gram()
    assert isinstance(W, FactoredWeights)
    x = np.random.default_rng(0).normal(size=300)
    np.testing.assert_allclose(W @ x, np.full(300, x.sum()))
    np.testing.assert_allclose(np.asarray(W.sum(axis=1)).ravel(), 300.0)
    np.testing.assert_allclose(W[np.array([3, 4])] @ x, np.full(2, x.sum()))


def test_exact_k_tiles_features_and_maps_them_back():
    rng = np.random.default_rng(4)
    Z = rng.normal(size=(300, 2))
    est = ExtraTreesKernel(n_trees=4, k_splits=6, exact_k=True, random_state=0).fit(
        Z, Z[:, 0] ** 2)
    ens = est.ensemble_
    internal = ~ens.is_leaf
    assert set(np.unique(ens._feat[internal])) <= {0, 1}
    np.testing.assert_array_equal(ens.apply(Z), est.kernel_.support_leaves)


def test_known_rows_reuse_leaves(small_tree):
    Z, _, est = small_tree
    kern = est.kernel_
    mixed = np.concatenate([Z[::7], np.random.default_rng(5).uniform(-1, 1, (9, 2))])
    np.testing.assert_array_equal(kern.leaves(mixed), est.ensemble_.apply(mixed))
    warm = TreeKernel.from_support(est.ensemble_, mixed, known=kern)
    np.testing.assert_array_equal(warm.support_leaves, est.ensemble_.apply(mixed))


def test_the_lean_forest_grows_exactly_sklearns_trees():
    from sklearn.ensemble import ExtraTreesRegressor
    from mt_learner.kernels.tree import _lean_forest_class
    rng = np.random.default_rng(4)
    X, y = rng.normal(size=(500, 3)), rng.normal(size=500)
    settings = dict(n_estimators=12, max_features=3, min_samples_split=7, bootstrap=False,
                    random_state=123)
    stock = ExtraTreesRegressor(**settings).fit(X, y)
    lean = _lean_forest_class()(**settings).fit(X, y)
    np.testing.assert_array_equal(stock.apply(X), lean.apply(X))
    for a, b in zip(stock.estimators_, lean.estimators_):
        assert a.random_state == b.random_state
        np.testing.assert_array_equal(a.tree_.threshold, b.tree_.threshold)


def test_same_seed_same_trees():
    rng = np.random.default_rng(6)
    Z, y = rng.normal(size=(200, 2)), rng.normal(size=200)
    a = ExtraTreesKernel(n_trees=5, random_state=11).fit(Z, y).ensemble_.to_arrays()
    b = ExtraTreesKernel(n_trees=5, random_state=11).fit(Z, y).ensemble_.to_arrays()
    c = ExtraTreesKernel(n_trees=5, random_state=12).fit(Z, y).ensemble_.to_arrays()
    threaded = ExtraTreesKernel(n_trees=5, random_state=11, threads=3).fit(Z, y)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    # threads change the time only: the same trees and the same leaves of every sample
    assert all(np.array_equal(a[k], v) for k, v in threaded.ensemble_.to_arrays().items())
    single = ExtraTreesKernel(n_trees=5, random_state=11).fit(Z, y)
    assert (threaded.kernel_.gram() != single.kernel_.gram()).nnz == 0
    assert not all(np.array_equal(a[k], c[k]) for k in a if a[k].shape == c[k].shape) \
        or any(a[k].shape != c[k].shape for k in a)


def test_ensemble_arrays_round_trip(small_tree):
    Z, _, est = small_tree
    arrays = {k: v.astype(float) for k, v in est.ensemble_.to_arrays().items()}  # as in a msg
    back = TreeEnsemble.from_arrays(arrays, 2)
    np.testing.assert_array_equal(back.apply(Z), est.ensemble_.apply(Z))


@pytest.mark.parametrize('breakage, message', [
    (lambda a: a['children_left'].__setitem__(0, 0), 'after its parent'),
    (lambda a: a['children_right'].__setitem__(0, -1), 'exactly one child'),
    (lambda a: a['feature'].__setitem__(0, 5), 'feature'),
    (lambda a: a['threshold'].__setitem__(0, np.nan), 'threshold'),
    (lambda a: a['node_counts'].__setitem__(0, 0), 'positive'),
    (lambda a: a.__setitem__('children_left', a['children_left'] + 0.5), 'integers'),
])
def test_malformed_ensembles_raise(small_tree, breakage, message):
    _, _, est = small_tree
    arrays = {k: v.astype(float) for k, v in est.ensemble_.to_arrays().items()}
    breakage(arrays)
    with pytest.raises(ValueError, match=message):
        TreeEnsemble.from_arrays(arrays, 2)


def test_support_leaves_must_be_leaves(small_tree):
    _, _, est = small_tree
    ens = est.ensemble_
    local = ens.to_local(est.kernel_.support_leaves).copy()
    local[0, 0] = 0   # the root is not a leaf
    with pytest.raises(ValueError, match='not a leaf'):
        ens.from_local(local)
