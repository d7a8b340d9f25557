"""Sparse Gaussian state-similarity kernel (paper section 3.2).

w_i(s) = exp(-(s_i - s)^T D (s_i - s)) with diagonal D. Callers pass scaled states
z = s * sqrt(diag D) (= s / state_scale), so here w_i(z) = exp(-|z_i - z|^2).

Sparsity: weights below ``cutoff`` are set to zero, so only neighbours within the radius
r = sqrt(-ln cutoff) count (cutoff = 1e-3 -> r = 2.63 bandwidths), and, if ``max_neighbors``
is set, only the nearest of them (a k-d tree query, O(n log N)). The cap goes by distance
alone: support states tied with the last neighbour kept (same distance) are all kept too.
This matters where many states are identical, e.g. the single start state of a swing-up,
where a plain k-nearest query would return the same first rows of the data forever and
never see newer ones. Flat LAWER needs the cap: with thousands of 50 ms samples around the
balance point its Gram matrix would be dense. With the cap the kernel matrix is not exactly
symmetric; code that needs w_ik by column (Eq. 9) uses the transpose explicitly.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

__all__ = ['GaussianKernel']

_TIE = 1e-12  #: [scaled units] distances this close count as a tie


class GaussianKernel:
    """Gaussian kernel on scaled states with a weight cutoff and a neighbour cap.

    Args:
        cutoff: weights below this are dropped, in (0, 1).
        max_neighbors: None or 0 (every neighbour within the cutoff radius), or the number
            of nearest support states kept per query (plus any tied with the last one).

    Attributes (after ``fit``):
        support_: (N, d) scaled support states.
        tree_: the scipy k-d tree over ``support_``.
    """

    adaptive = False   #: the kernel does not depend on V (no refit in section 4.2's loop)
    symmetric = False  #: the neighbour cap may break w_ij == w_ji

    def __init__(self, cutoff: float = 1e-3, max_neighbors: int | None = None):
        self.cutoff = cutoff
        self.max_neighbors = max_neighbors

    def fit(self, Z, y=None) -> 'GaussianKernel':
        """Store the scaled support states ``Z`` (N, d); ``y`` is ignored."""
        if not 0 < self.cutoff < 1:
            raise ValueError(f'cutoff must be in (0, 1), got {self.cutoff}')
        if self.max_neighbors is not None and int(self.max_neighbors) < 0:
            raise ValueError(f'max_neighbors must be None, 0 (no cap) or >= 1, got '
                             f'{self.max_neighbors}')
        Z = np.asarray(Z, dtype=float)
        if Z.ndim != 2 or Z.shape[0] < 1 or not np.all(np.isfinite(Z)):
            raise ValueError(f'Z must be a finite (N >= 1, d) array, got shape {Z.shape}')
        self.support_ = Z
        self.tree_ = cKDTree(Z)
        self.radius_ = float(np.sqrt(-np.log(self.cutoff)))
        self._gram = None
        return self

    @property
    def n_support(self) -> int:
        return self.support_.shape[0]

    def weights(self, Zq) -> sp.csr_matrix:
        """(n, N) CSR matrix of w_i(z_q) for the scaled query states ``Zq`` (n, d)."""
        Zq = np.asarray(Zq, dtype=float)
        if Zq.ndim != 2 or Zq.shape[1] != self.support_.shape[1]:
            raise ValueError(f'query states must be (n, {self.support_.shape[1]}), got '
                             f'{Zq.shape}')
        n, n_sup = Zq.shape[0], self.n_support
        if n == 0:
            return sp.csr_matrix((0, n_sup))
        if not self.max_neighbors or int(self.max_neighbors) >= n_sup:
            return self._matrix(n, *self._within(Zq, np.full(n, self.radius_)))
        k = int(self.max_neighbors)
        # one neighbour more than kept tells whether the last one kept has a tie
        dist, idx = self.tree_.query(Zq, k=k + 1, distance_upper_bound=self.radius_)
        tied = (dist[:, k] <= dist[:, k - 1] + _TIE) & (idx[:, k] < n_sup)
        valid = (idx[:, :k] < n_sup) & ~tied[:, None]
        rows = np.broadcast_to(np.arange(n)[:, None], (n, k))[valid]
        cols, d2 = idx[:, :k][valid], dist[:, :k][valid] ** 2
        if tied.any():  # every support state as near as the last one kept counts too
            t = np.flatnonzero(tied)
            r2, c2, e2 = self._within(Zq[t], dist[t, k - 1] + _TIE)
            rows, cols, d2 = np.r_[rows, t[r2]], np.r_[cols, c2], np.r_[d2, e2]
        return self._matrix(n, rows, cols, d2)

    def _within(self, Zq, radius):
        """(rows, columns, squared distances) of every support state within ``radius`` (n,)
        of each query (n, d), rows in increasing order."""
        lists = self.tree_.query_ball_point(Zq, r=np.minimum(radius, self.radius_))
        counts = np.fromiter((len(c) for c in lists), dtype=np.int64, count=len(lists))
        cols = np.fromiter((j for c in lists for j in c), dtype=np.int64, count=counts.sum())
        rows = np.repeat(np.arange(len(lists)), counts)
        return rows, cols, np.sum((Zq[rows] - self.support_[cols]) ** 2, axis=1)

    def _matrix(self, n, rows, cols, d2) -> sp.csr_matrix:
        """CSR (n, N) from entries grouped by row (each group's rows contiguous and every
        row in one group): placed by counting, no sort of the O(nnz) entries."""
        w = np.exp(-d2)
        keep = w >= self.cutoff
        rows, cols, w = rows[keep], cols[keep], w[keep]
        counts = np.bincount(rows, minlength=n)
        indptr = np.concatenate(([0], np.cumsum(counts)))
        order = np.argsort(rows, kind='stable') if np.any(np.diff(rows) < 0) else None
        if order is not None:
            cols, w = cols[order], w[order]
        return sp.csr_matrix((w, cols, indptr), shape=(n, self.n_support))

    def gram(self) -> sp.csr_matrix:
        """(N, N) CSR matrix w_ij = w_i(s_j) between support states (w_ii = 1)."""
        if self._gram is None:
            self._gram = self.weights(self.support_)
        return self._gram
