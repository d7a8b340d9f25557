"""Sparse Gaussian state-similarity kernel (paper section 3.2).

w_i(s) = exp(-(s_i - s)^T D (s_i - s)) with diagonal D. Callers pass scaled states
z = s * sqrt(diag D) (= s / state_scale), so here w_i(z) = exp(-|z_i - z|^2).

Sparsity: weights below ``cutoff`` are set to zero, so only neighbours within the radius
r = sqrt(-ln cutoff) count (cutoff = 1e-3 -> r = 2.63 bandwidths), and at most
``max_neighbors`` nearest of them (a k-d tree query, O(n log N)). Without the cap, flat LAWER
data, with thousands of 50 ms samples around the balance point, would make the Gram matrix
dense. With the cap the kernel matrix is not exactly symmetric; code that needs w_ik by
column (Eq. 9) uses the transpose explicitly.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

__all__ = ['GaussianKernel']


class GaussianKernel:
    """Gaussian kernel on scaled states with a weight cutoff and a neighbour cap.

    Args:
        cutoff: weights below this are dropped, in (0, 1).
        max_neighbors: at most this many nearest support states per query.

    Attributes (after ``fit``):
        support_: (N, d) scaled support states.
        tree_: the scipy k-d tree over ``support_``.
    """

    adaptive = False   #: the kernel does not depend on V (no refit in section 4.2's loop)
    symmetric = False  #: the neighbour cap may break w_ij == w_ji

    def __init__(self, cutoff: float = 1e-3, max_neighbors: int = 100):
        self.cutoff = cutoff
        self.max_neighbors = max_neighbors

    def fit(self, Z, y=None) -> 'GaussianKernel':
        """Store the scaled support states ``Z`` (N, d); ``y`` is ignored."""
        if not 0 < self.cutoff < 1:
            raise ValueError(f'cutoff must be in (0, 1), got {self.cutoff}')
        if int(self.max_neighbors) < 1:
            raise ValueError(f'max_neighbors must be >= 1, got {self.max_neighbors}')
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
        k = min(int(self.max_neighbors), n_sup)
        if n == 0:
            return sp.csr_matrix((0, n_sup))
        dist, idx = self.tree_.query(Zq, k=k, distance_upper_bound=self.radius_)
        dist = dist.reshape(n, k)
        idx = idx.reshape(n, k)
        valid = idx < n_sup
        counts = valid.sum(axis=1)
        indptr = np.concatenate(([0], np.cumsum(counts)))
        w = np.exp(-dist[valid] ** 2)
        w[w < self.cutoff] = 0.0
        out = sp.csr_matrix((w, idx[valid], indptr), shape=(n, n_sup))
        out.eliminate_zeros()
        return out

    def gram(self) -> sp.csr_matrix:
        """(N, N) CSR matrix w_ij = w_i(s_j) between support states (w_ii = 1)."""
        if self._gram is None:
            self._gram = self.weights(self.support_)
        return self._gram
