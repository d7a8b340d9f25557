"""The goodness weights u_i of LAWER: original (tau) and optimized (paper section 4.2).

Original LAWER (Neumann & Peters, 2008), used by the flat baseline:

    u_i = exp(tau * A_bar_i),   A_bar_i = (A_i - m_i) / sd_i,

with m_i and sd_i the w-weighted mean and standard deviation of the advantages A_j of the
neighbours j of s_i (row i of W, s_i itself included). The paper skips this normalisation;
ours is the local standardisation its Gaussian assumption calls for. sd_i is floored at
1e-9 * mean|A| (a neighbourhood of equal advantages gets A_bar = 0, u = 1), and A_bar is
clipped to [-3, 3] (``A_BAR_CLIP``): under the Gaussian assumption 99.7 % of the normalised
advantages lie there anyway, and one outlier whose neighbourhood is nearly constant
(sd_i -> 0) can no longer get a weight of e^50 and alone decide V and mu across its
neighbourhood. So u stays in [exp(-3 tau), exp(3 tau)] ([6e-6, 1.6e5] for tau = 4).

Optimized LAWER maximises over u in [0, 1]^N

    C = 1/Z sum_j u_j A_j - lambda sum_i (sum_j w_ij u_j - eta)^2 / sum_j w_ij       (Eq. 8)

    dC/du_k = A_k / Z - 2 lambda sum_i w_ik (sum_j w_ij u_j - eta) / sum_j w_ij      (Eq. 9)

with Z = sum_i |Q_i| / N, by projected gradient ascent: the step is scaled so that the
largest |change| of any u_i is ``max_change`` = 0.01, then u is clipped to [0, 1]. The
gradient is two sparse mat-vecs (W u, then W^T times a vector), O(nnz(W)) per step.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ['advantage_scale', 'activation_objective', 'activation_gradient',
           'projected_gradient_ascent', 'normalized_advantages', 'tau_weights',
           'initial_activations']


def advantage_scale(q) -> float:
    """Z of Eq. 8: mean |Q(s_i, a_i)|, floored at 1e-12 so an all-zero Q is harmless."""
    q = np.asarray(q, dtype=float)
    return float(max(np.mean(np.abs(q)) if q.size else 0.0, 1e-12))


def as_operator(W):
    """Sparse matrices to CSR, dense arrays to CSR; operators with ``@`` pass through."""
    if sp.issparse(W):
        return W.tocsr()
    if hasattr(W, '__matmul__') and hasattr(W, 'shape') and not isinstance(W, np.ndarray):
        return W
    return sp.csr_matrix(np.asarray(W, dtype=float))


def _prep(W, WT=None, rowsum=None):
    W = as_operator(W)
    if W.shape[0] != W.shape[1]:
        raise ValueError(f'W must be square (N, N), got {W.shape}')
    if WT is None:
        WT = W.T.tocsr() if sp.issparse(W) else W.T
    if rowsum is None:
        rowsum = np.asarray(W.sum(axis=1)).ravel()
    if np.any(rowsum <= 0):
        raise ValueError('every state needs a positive summed similarity sum_j w_ij; include '
                         'w_ii = 1 in W')
    return W, WT, rowsum


def activation_objective(u, W, advantages, Z, lam, eta, rowsum=None) -> float:
    """C of Eq. 8."""
    W, _, rowsum = _prep(W, W, rowsum)
    u = np.asarray(u, dtype=float)
    act = W @ u
    return float(u @ np.asarray(advantages, dtype=float) / Z
                 - lam * np.sum((act - eta) ** 2 / rowsum))


def activation_gradient(u, W, advantages, Z, lam, eta, WT=None, rowsum=None) -> np.ndarray:
    """dC/du of Eq. 9 (N,)."""
    W, WT, rowsum = _prep(W, WT, rowsum)
    u = np.asarray(u, dtype=float)
    act = W @ u
    return np.asarray(advantages, dtype=float) / Z - 2.0 * lam * (WT @ ((act - eta) / rowsum))


def projected_gradient_ascent(u, W, advantages, Z, lam, eta, n_steps, max_change=0.01,
                              WT=None, rowsum=None) -> np.ndarray:
    """``n_steps`` steps of projected gradient ascent on Eq. 8 from ``u``; returns the new u.

    Each step: g = Eq. 9; u <- clip(u + max_change * g / max|g|, 0, 1).
    """
    W, WT, rowsum = _prep(W, WT, rowsum)
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0).copy()
    a = np.asarray(advantages, dtype=float) / Z
    c = 2.0 * lam
    inv_rowsum = 1.0 / rowsum
    for _ in range(int(n_steps)):
        g = a - c * (WT @ ((W @ u - eta) * inv_rowsum))
        gmax = np.max(np.abs(g))
        if not gmax > 0:
            break
        u += (max_change / gmax) * g
        np.clip(u, 0.0, 1.0, out=u)
    return u


def initial_activations(W, eta, rowsum=None) -> np.ndarray:
    """u_i = min(1, eta / sum_j w_ij): the summed activation starts near eta everywhere."""
    if rowsum is None:
        rowsum = np.asarray(as_operator(W).sum(axis=1)).ravel()
    return np.clip(eta / rowsum, 0.0, 1.0)


def normalized_advantages(W, advantages) -> np.ndarray:
    """A_bar_i = (A_i - m_i) / sd_i with w-weighted local mean and sd (row i of W)."""
    W = as_operator(W)
    a = np.asarray(advantages, dtype=float)
    rowsum = np.asarray(W.sum(axis=1)).ravel()
    if np.any(rowsum <= 0):
        raise ValueError('every state needs a positive summed similarity (include w_ii)')
    m = (W @ a) / rowsum
    var = np.maximum((W @ (a * a)) / rowsum - m * m, 0.0)
    floor = 1e-9 * max(np.mean(np.abs(a)) if a.size else 0.0, 1e-300)
    return (a - m) / np.maximum(np.sqrt(var), floor)


A_BAR_CLIP = 3.0  #: normalised advantages are clipped to +-this (see the module docstring)


def tau_weights(W, advantages, tau) -> np.ndarray:
    """Original LAWER goodness u_i = exp(tau * clip(A_bar_i, -3, 3))."""
    a_bar = np.clip(normalized_advantages(W, advantages), -A_BAR_CLIP, A_BAR_CLIP)
    return np.exp(tau * a_bar)
