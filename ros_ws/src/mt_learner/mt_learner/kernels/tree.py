"""Adaptive tree-based kernel (paper section 4.1, Eq. 5).

An Extra-Trees ensemble (Ernst et al., 2005) is fitted from the scaled states z_i to the
current value estimates V(s_i); the similarity of two states is the fraction of the M trees
in which they fall into the same leaf,

    w_ij = 1/M sum_k isSameLeaf(T_k, s_i, s_j).                                    (Eq. 5)

With the leaf-indicator matrix L (N x total leaves, one 1 per sample and tree) this is
W = L L^T / M, and for query states W_q = L_q L^T / M: sparse products whose cost and size
grow linearly in N (a leaf that can be split holds fewer than n_min samples, so a row of W
has at most M * (n_min - 1) entries). Leaves of identical states cannot be split (the
swing-up's m0 always starts at the same state); where the explicit product would be large
the kernel is kept factored (:class:`FactoredWeights`, O((n + N) M) whatever the leaf
sizes). No dense N x N matrix is ever formed.

Mapping of the paper's parameters onto ``sklearn.ensemble.ExtraTreesRegressor``:

* M -> ``n_estimators``; ``bootstrap=False`` (Extra-Trees grow every tree on the full set).
* n_min -> ``min_samples_split`` (Ernst et al.: minimum sample size for splitting a node; a
  leaf has fewer than n_min samples, the paper's "maximum number of samples per leaf").
* K -> ``max_features = min(K, d)`` by default: sklearn draws one random cut-point per
  candidate feature. ``exact_k=True`` gives K candidate splits exactly by tiling the input
  ceil(K/d) times (each copy of a feature draws its own cut-point) with ``max_features = K``.

Two details that keep the kernel well-behaved:

* Tie-breaking jitter: sklearn (like Ernst et al.) stops splitting a node whose targets are
  constant, which on a flat V (e.g. the first iteration, or terminal regions) would give
  leaves of hundreds of samples and a nearly dense W. The targets are standardised and get
  N(0, 1e-6^2) noise from the kernel's random state, so splitting always continues down to
  n_min while real variations of V still decide the splits.
* Evaluation without sklearn: :class:`TreeEnsemble` keeps the trees as flat arrays and
  traverses them with numpy, reproducing sklearn's float32 comparison
  (``float32(x) <= threshold``) exactly, so an executor can evaluate a serialised policy
  without scikit-learn.
"""
from __future__ import annotations

import numba
import numpy as np
import scipy.sparse as sp

__all__ = ['TreeEnsemble', 'TreeKernel', 'ExtraTreesKernel', 'FactoredWeights']

_JITTER = 1e-6


def _as_int_array(name, value, shape=None):
    arr = np.asarray(value)
    if arr.dtype.kind == 'f':
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise ValueError(f'{name} must hold integers')
        arr = arr.astype(np.int64)
    elif arr.dtype.kind not in 'iu':
        raise ValueError(f'{name} must be an integer array, got dtype {arr.dtype}')
    arr = arr.astype(np.int64, copy=False)
    if shape is not None and arr.shape != shape:
        raise ValueError(f'{name} has shape {arr.shape}, expected {shape}')
    return arr


@numba.njit('int64[:, ::1](float64[:, ::1], int64[::1], int32[::1], int32[::1], float64[::1], '
            'boolean[::1])', cache=True)  # typed: compiled at import, not at a first decision
def _descend(x, roots, children, feat, thr, is_leaf):
    """Global leaf ids (n, M) of the rows of ``x`` (n, d) in the trees rooted at ``roots``.

    Compiled: a path is a few dozen dependent look-ups, which numpy could only run as
    whole-array steps over every unfinished path: 13 times slower for the 3 states of a
    decision, 1.5 times for 2,500 support states (80 trees).
    """
    n, m = x.shape[0], roots.size
    out = np.empty((n, m), dtype=np.int64)
    for i in range(n):
        for t in range(m):
            node = roots[t]
            while not is_leaf[node]:
                node = children[2 * node + (1 if x[i, feat[node]] > thr[node] else 0)]
            out[i, t] = node
    return out


class TreeEnsemble:
    """M binary decision trees as flat arrays (sklearn's node layout, tree after tree).

    Args:
        node_counts: (M,) nodes per tree.
        children_left, children_right: (sum node_counts,) child index *within the tree*,
            -1 for leaves.
        feature: (sum,) split feature of internal nodes (any value for leaves).
        threshold: (sum,) go left iff float32(z[feature]) <= threshold.
        n_features: input dimension d.
        validate: check the structure (skipped for trees copied from sklearn).

    Raises:
        ValueError: if the arrays do not describe M valid trees rooted at their node 0
            (children after their parent, every non-root node with exactly one parent).
    """

    def __init__(self, node_counts, children_left, children_right, feature, threshold,
                 n_features: int, validate: bool = True):
        counts = _as_int_array('node_counts', node_counts)
        if counts.ndim != 1 or counts.size < 1 or np.any(counts < 1):
            raise ValueError('node_counts must be a 1-D array of positive tree sizes')
        total = int(counts.sum())
        left = _as_int_array('children_left', children_left, (total,))
        right = _as_int_array('children_right', children_right, (total,))
        feat = _as_int_array('feature', feature, (total,))
        thr = np.asarray(threshold, dtype=float)
        if thr.shape != (total,):
            raise ValueError(f'threshold has shape {thr.shape}, expected ({total},)')
        if int(n_features) < 1:
            raise ValueError('n_features must be >= 1')
        if total >= 2 ** 31:
            raise ValueError('too many tree nodes')
        n_features = int(n_features)
        m = counts.size
        offsets = np.concatenate(([0], np.cumsum(counts)[:-1]))
        tree_of = np.repeat(np.arange(m), counts)
        leaf = left == -1
        internal = ~leaf
        if validate:
            self._validate(counts, offsets, tree_of, left, right, feat, thr, leaf, n_features)
        self.node_counts = counts
        self.n_features = n_features
        self.offsets = offsets
        self.is_leaf = leaf
        # Traversal arrays in global node ids (int32); `_descend` stops at a leaf, whose
        # entries (itself, threshold +inf) are never followed.
        ids = np.arange(total)
        glob = offsets[tree_of]
        # (left, right) pairs: child of node i for "x > threshold" = _children[2 i + 1]
        self._children = np.stack([np.where(leaf, ids, left + glob),
                                   np.where(leaf, ids, right + glob)], axis=1).astype(
                                       np.int32).ravel()
        self._left = self._children[0::2]    # views, no copies (for to_arrays)
        self._right = self._children[1::2]
        self._feat = np.where(leaf, 0, feat).astype(np.int32)
        self._thr = np.where(leaf, np.inf, thr)

    @staticmethod
    def _validate(counts, offsets, tree_of, left, right, feat, thr, leaf, n_features):
        total = left.size
        local = np.arange(total) - offsets[tree_of]
        if np.any(leaf != (right == -1)):
            raise ValueError('a node has exactly one child; leaves need children_left == '
                             'children_right == -1')
        internal = ~leaf
        n_loc = counts[tree_of]
        for name, child in (('children_left', left), ('children_right', right)):
            c = child[internal]
            if np.any(c <= local[internal]) or np.any(c >= n_loc[internal]):
                raise ValueError(f'{name}: every child must come after its parent within its '
                                 'tree')
        if np.any(feat[internal] < 0) or np.any(feat[internal] >= n_features):
            raise ValueError(f'feature of an internal node is outside [0, {n_features})')
        if not np.all(np.isfinite(thr[internal])):
            raise ValueError('threshold of an internal node is not finite')
        glob = offsets[tree_of[internal]]
        parents = np.bincount(np.concatenate((left[internal] + glob, right[internal] + glob)),
                              minlength=total)
        expected = np.ones(total, dtype=np.int64)
        expected[offsets] = 0
        if np.any(parents != expected):
            raise ValueError('the children arrays do not form trees (a node has no parent or '
                             'several)')

    @property
    def n_trees(self) -> int:
        return int(self.node_counts.size)

    @property
    def n_nodes(self) -> int:
        return int(self.is_leaf.size)

    @classmethod
    def from_sklearn(cls, forest, n_features: int, feature_map=None) -> 'TreeEnsemble':
        """Copy the trees of a fitted sklearn forest; ``feature_map[f]`` maps the forest's
        input column f to the state dimension (used when the input was tiled)."""
        trees = [e.tree_ for e in forest.estimators_]
        feat = np.concatenate([t.feature for t in trees]).astype(np.int64)
        if feature_map is not None:
            feature_map = np.asarray(feature_map)
            feat = np.where(feat >= 0, feature_map[np.maximum(feat, 0)], feat)
        return cls([t.node_count for t in trees],
                   np.concatenate([t.children_left for t in trees]),
                   np.concatenate([t.children_right for t in trees]),
                   feat, np.concatenate([t.threshold for t in trees]), n_features,
                   validate=False)

    def apply(self, Z) -> np.ndarray:
        """(n, M) global id of the leaf reached by every row of ``Z`` in every tree."""
        Z = np.asarray(Z, dtype=float)
        if Z.ndim != 2 or Z.shape[1] != self.n_features:
            raise ValueError(f'states must be (n, {self.n_features}), got {Z.shape}')
        # sklearn compares float32 inputs with float64 thresholds; do the same.
        x = np.ascontiguousarray(Z.astype(np.float32), dtype=np.float64)
        return _descend(x, self.offsets, self._children, self._feat, self._thr, self.is_leaf)

    def to_local(self, leaves) -> np.ndarray:
        """Global node ids (n, M) -> node ids within each tree."""
        return np.asarray(leaves) - self.offsets[None, :]

    def from_local(self, local_leaves, name='support_leaves') -> np.ndarray:
        """Node ids within each tree (n, M) -> global ids; checks they are leaves."""
        loc = _as_int_array(name, local_leaves)
        if loc.ndim != 2 or loc.shape[1] != self.n_trees:
            raise ValueError(f'{name} must be (n, {self.n_trees}), got {loc.shape}')
        if np.any(loc < 0) or np.any(loc >= self.node_counts[None, :]):
            raise ValueError(f'{name} holds a node id outside its tree')
        glob = loc + self.offsets[None, :]
        if not np.all(self.is_leaf[glob]):
            raise ValueError(f'{name} refers to a node that is not a leaf')
        return glob

    def to_arrays(self) -> dict[str, np.ndarray]:
        """sklearn-layout arrays with ids local to each tree (-1 children, -2 feature and
        threshold for leaves)."""
        tree_of = np.repeat(np.arange(self.n_trees), self.node_counts)
        glob = self.offsets[tree_of]
        leaf = self.is_leaf
        return {'node_counts': self.node_counts.astype(np.int64),
                'children_left': np.where(leaf, -1, self._left - glob).astype(np.int64),
                'children_right': np.where(leaf, -1, self._right - glob).astype(np.int64),
                'feature': np.where(leaf, -2, self._feat).astype(np.int64),
                'threshold': np.where(leaf, -2.0, self._thr)}

    @classmethod
    def from_arrays(cls, arrays: dict, n_features: int) -> 'TreeEnsemble':
        missing = [k for k in ('node_counts', 'children_left', 'children_right', 'feature',
                               'threshold') if k not in arrays]
        if missing:
            raise ValueError(f'tree arrays missing: {missing}')
        return cls(arrays['node_counts'], arrays['children_left'], arrays['children_right'],
                   arrays['feature'], arrays['threshold'], n_features)


def _row_index(Z) -> dict:
    """Map the bytes of every row of ``Z`` to its (last) row index."""
    Z = np.ascontiguousarray(Z, dtype=np.float64)
    view = Z.view(np.dtype((np.void, Z.dtype.itemsize * Z.shape[1]))).ravel()
    return dict(zip(view.tolist(), range(Z.shape[0])))


def _match_rows(index: dict, Zq) -> np.ndarray:
    Zq = np.ascontiguousarray(Zq, dtype=np.float64)
    view = Zq.view(np.dtype((np.void, Zq.dtype.itemsize * Zq.shape[1]))).ravel()
    get = index.get
    return np.fromiter((get(v, -1) for v in view.tolist()), dtype=np.int64, count=Zq.shape[0])


class FactoredWeights:
    """A kernel matrix kept as the product Q @ Lt of two sparse leaf-indicator factors.

    Used instead of the explicit product when leaves are large (e.g. many identical states,
    like the swing-up's start state, which no tree can split): storage and every product
    stay O((n + N) M) although the matrix itself may be dense. Supports what the learner
    needs: ``@`` with dense vectors/matrices, ``sum(axis=1)``, row selection, ``shape``,
    ``T`` (only for a symmetric Gram matrix) and ``tocsr()``.
    """

    def __init__(self, q, lt, symmetric=False):
        self.q = q.tocsr()
        self.lt = lt.tocsr()
        self.shape = (self.q.shape[0], self.lt.shape[1])
        self.symmetric = symmetric

    def __matmul__(self, x):
        return self.q @ (self.lt @ x)

    def dot(self, x):
        return self @ x

    def sum(self, axis=None):
        if axis != 1:
            raise ValueError('FactoredWeights.sum supports axis=1 only')
        return np.asarray(self.q @ np.asarray(self.lt.sum(axis=1))).reshape(-1, 1)

    def __getitem__(self, rows):
        return FactoredWeights(self.q[rows], self.lt)

    @property
    def T(self):
        if not self.symmetric:
            raise ValueError('transpose of a non-symmetric FactoredWeights is not supported')
        return self

    @property
    def nnz(self) -> int:
        return int(self.q.nnz + self.lt.nnz)

    def tocsr(self):
        return (self.q @ self.lt).tocsr()


class TreeKernel:
    """Eq. 5 for a fixed ensemble and support set: w_i(s) = shared-leaf fraction.

    Args:
        ensemble: the trees.
        support_leaves: (N, M) global leaf ids of the support states (``ensemble.apply``).
        support_states: optional (N, d) scaled support states; query rows equal to one of
            them reuse its leaves instead of traversing the trees (exact: same input, same
            leaves). Next states that are the state of the following decision hit this.
        explicit_factor: a product is formed explicitly (CSR) while its cost bound,
            sum over queries and trees of the leaf sizes, is at most ``explicit_factor``
            times the (n + N) M entries of the factors, i.e. while leaves are of ordinary
            size (< n_min gives a bound of ~n_min/2 times); otherwise
            :class:`FactoredWeights`. Explicit rows merge the M trees' duplicates (~30
            distinct neighbours instead of ~300 factor entries), so they are cheaper to use.
    """

    adaptive = True    #: refitted to the new V in section 4.2's loop
    symmetric = True

    def __init__(self, ensemble: TreeEnsemble, support_leaves: np.ndarray,
                 support_states=None, explicit_factor: float = 16.0):
        support_leaves = np.asarray(support_leaves, dtype=np.int64)
        if support_leaves.ndim != 2 or support_leaves.shape[1] != ensemble.n_trees:
            raise ValueError(f'support_leaves must be (N, {ensemble.n_trees})')
        self.ensemble = ensemble
        self.support_leaves = support_leaves
        self.explicit_factor = explicit_factor
        n = support_leaves.shape[0]
        m = ensemble.n_trees
        if support_states is not None:
            support_states = np.asarray(support_states, dtype=float)
            if support_states.shape != (n, ensemble.n_features):
                raise ValueError(f'support_states must be ({n}, {ensemble.n_features})')
        self._support_states = support_states
        self._index = None
        # L^T: (total nodes x N), row = leaf, entries 1/M for the supports in that leaf.
        self._lt = sp.csr_matrix(
            (np.full(n * m, 1.0 / m), (support_leaves.ravel(), np.repeat(np.arange(n), m))),
            shape=(ensemble.n_nodes, n))
        self._leaf_size = np.bincount(support_leaves.ravel(), minlength=ensemble.n_nodes)
        self._gram = None

    @classmethod
    def from_support(cls, ensemble: TreeEnsemble, Z, known: 'TreeKernel | None' = None):
        """Kernel of ``ensemble`` on the support states ``Z`` (N, d); rows of ``Z`` that are
        support states of ``known`` (a kernel with the same ensemble) reuse their leaves."""
        Z = np.asarray(Z, dtype=float)
        if known is not None and known.ensemble is ensemble:
            leaves = known.leaves(Z)
        else:
            leaves = ensemble.apply(Z)
        return cls(ensemble, leaves, Z)

    @property
    def n_support(self) -> int:
        return self.support_leaves.shape[0]

    def leaves(self, Zq) -> np.ndarray:
        """(n, M) global leaf ids of scaled states ``Zq``."""
        Zq = np.asarray(Zq, dtype=float)
        if self._support_states is None or Zq.shape[0] == 0:
            return self.ensemble.apply(Zq)
        if Zq.ndim != 2 or Zq.shape[1] != self.ensemble.n_features:
            raise ValueError(f'states must be (n, {self.ensemble.n_features}), got {Zq.shape}')
        if self._index is None:
            self._index = _row_index(self._support_states)
        idx = _match_rows(self._index, Zq)
        hit = idx >= 0
        if hit.all():
            return self.support_leaves[idx]
        out = np.empty((Zq.shape[0], self.ensemble.n_trees), dtype=np.int64)
        out[hit] = self.support_leaves[idx[hit]]
        out[~hit] = self.ensemble.apply(Zq[~hit])
        return out

    def _indicator(self, leaves):
        n, m = leaves.shape
        return sp.csr_matrix((np.ones(n * m), leaves.ravel(), np.arange(0, n * m + 1, m)),
                             shape=(n, self.ensemble.n_nodes))

    def weights_from_leaves(self, leaves, symmetric=False):
        """(n, N) w_i(s) for query states given by their (n, M) global leaf ids: a CSR
        matrix, or :class:`FactoredWeights` when the explicit product would be large."""
        leaves = np.asarray(leaves)
        q = self._indicator(leaves)
        cost = int(self._leaf_size[leaves].sum())
        if cost <= self.explicit_factor * (leaves.shape[0] + self.n_support) * leaves.shape[1]:
            return (q @ self._lt).tocsr()
        return FactoredWeights(q, self._lt, symmetric)

    def weights(self, Zq):
        """(n, N) kernel matrix of w_i(z_q) for scaled query states ``Zq``."""
        Zq = np.asarray(Zq, dtype=float)
        return self.weights_from_leaves(self.leaves(Zq))

    def gram(self):
        """(N, N) w_ij between support states: symmetric, w_ii = 1."""
        if self._gram is None:
            self._gram = self.weights_from_leaves(self.support_leaves, symmetric=True)
            if sp.issparse(self._gram):
                self._gram.sort_indices()
        return self._gram


def _lean_forest_class():
    """sklearn's ExtraTreesRegressor, with every tree copied from one prototype instead of
    cloned: a clone re-reads and re-validates every parameter (about 0.7 ms a tree, 80 trees a
    fit, a tenth of an update). The copy is the same unfitted tree, seeded with the same draw
    from the forest's random state, so the trees are identical (tests/test_kernels.py)."""
    import copy

    from sklearn.ensemble import ExtraTreesRegressor
    from sklearn.utils import check_random_state

    class LeanExtraTreesRegressor(ExtraTreesRegressor):
        def _make_estimator(self, append=True, random_state=None):
            if getattr(self, '_prototype', None) is None:
                self._prototype = super()._make_estimator(append=False)
            tree = copy.copy(self._prototype)
            if random_state is not None:  # the one draw sklearn's _set_random_states makes
                tree.random_state = check_random_state(random_state).randint(
                    np.iinfo(np.int32).max)
            if append:
                self.estimators_.append(tree)
            return tree

    return LeanExtraTreesRegressor


class ExtraTreesKernel:
    """Estimator: fit Extra-Trees from scaled states to V and expose the Eq. 5 kernel.

    Args:
        n_trees: M.
        k_splits: K, random candidate splits per node (see module docstring for sklearn).
        n_min: minimum sample size for splitting a node.
        exact_k: tile the input so that exactly K candidate splits are drawn per node.
        random_state: int, numpy Generator or None.
        threads: threads growing and applying the trees (sklearn seeds every tree before it
            hands them out, so the trees do not depend on it).

    Attributes (after ``fit``):
        ensemble_: :class:`TreeEnsemble`.
        kernel_: :class:`TreeKernel` on the training states.
    """

    adaptive = True
    symmetric = True

    def __init__(self, n_trees: int = 80, k_splits: int = 20, n_min: int = 7,
                 exact_k: bool = False, random_state=None, threads: int = 1):
        self.threads = threads
        self.n_trees = n_trees
        self.k_splits = k_splits
        self.n_min = n_min
        self.exact_k = exact_k
        self.random_state = random_state

    def fit(self, Z, y) -> 'ExtraTreesKernel':
        """Grow the trees on scaled states ``Z`` (N, d) with targets ``y`` (N,) (= V(s_i))."""
        ExtraTreesRegressor = _lean_forest_class()  # learner-only dependency

        Z = np.asarray(Z, dtype=float)
        y = np.asarray(y, dtype=float)
        if Z.ndim != 2 or Z.shape[0] < 1:
            raise ValueError(f'Z must be (N >= 1, d), got {Z.shape}')
        if y.shape != (Z.shape[0],):
            raise ValueError(f'y must be ({Z.shape[0]},), got {y.shape}')
        if not (np.all(np.isfinite(Z)) and np.all(np.isfinite(y))):
            raise ValueError('Z and y must be finite')
        if int(self.n_trees) < 1 or int(self.k_splits) < 1 or int(self.n_min) < 2:
            raise ValueError('need n_trees >= 1, k_splits >= 1 and n_min >= 2')
        rng = np.random.default_rng(self.random_state)
        n, d = Z.shape
        k = int(self.k_splits)
        if self.exact_k and k > d:
            reps = -(-k // d)
            X = np.tile(Z, (1, reps))
            feature_map = np.tile(np.arange(d), reps)
            max_features = k
        else:
            X, feature_map, max_features = Z, None, min(k, d)
        sd = y.std()
        y_fit = (y - y.mean()) / (sd if sd > 0 else 1.0) + _JITTER * rng.standard_normal(n)
        forest = ExtraTreesRegressor(
            n_estimators=int(self.n_trees), max_features=max_features,
            min_samples_split=int(self.n_min), min_samples_leaf=1, bootstrap=False,
            random_state=int(rng.integers(2 ** 31 - 1)),
            n_jobs=None if int(self.threads) <= 1 else int(self.threads))
        forest.fit(X, y_fit)
        self.ensemble_ = TreeEnsemble.from_sklearn(forest, d, feature_map)
        leaves = forest.apply(X).astype(np.int64) + self.ensemble_.offsets[None, :]
        self.kernel_ = TreeKernel(self.ensemble_, leaves, Z)
        return self

    def weights(self, Zq) -> sp.csr_matrix:
        return self.kernel_.weights(Zq)

    def gram(self) -> sp.csr_matrix:
        return self.kernel_.gram()
