"""Ridge-regularised locally weighted linear regression (LWR, Atkeson et al. 1997).

At a query z (scaled state) with weights c_i = w_i(z) * u_i over the support (z_i, y_i),

    beta(z) = argmin_b  sum_i c_i (y_i - b_0 - b_1^T (z_i - z))^2 + rho * (sum_i c_i) |b_1|^2

i.e. a weighted linear fit on [1, z_i - z] whose slope b_1 (not the intercept) is
ridge-penalised; the prediction is b_0. In closed form, with the c-weighted means z_bar,
y_bar and covariances,

    b_1 = (Cov_zz + rho I)^-1 Cov_zy,        y(z) = y_bar + b_1^T (z - z_bar).

The ridge is relative to the summed weight, so it does not depend on how many neighbours
are active, and it is in scaled-state units (z = s / state_scale). The default rho = 1
(``LearnerConfig.ridge``) shrinks the slope by Var(z) / (Var(z) + 1): a neighbourhood that
spreads over ~a bandwidth keeps a third to a half of its fitted slope, one whose active
samples are few, close together or collinear (one or two active neighbours in 2-6
dimensions are common with u from Eq. 8 and eta = 1) falls back to their weighted mean.
This is the "regularisation of the LWR" the paper leaves open. Without it a neighbourhood
with fewer than d + 1 affinely independent active samples has no unique fit, and with a
small ridge (0.01) mu(s) extrapolated the parameters of the one or two best neighbours
linearly across the neighbourhood. In our pure-numpy swingup2 runs (seed 0, 50 episodes a
batch, no ROS) rho = 0.01 left the greedy return jumping between -13 and -50 from one
update to the next with the Gaussian kernel and stuck near -45 with the tree kernel; with
rho = 1 both improved steadily (Gaussian -12.8 after 30 updates, tree -10.6 from update 18
on; rho = 0.1 with the Gaussian kernel: -13.9).

All queries are solved at once: the moments sum_i c_i [1, z_i, z_i z_i^T, y_i, z_i y_i^T]
are one sparse (queries x support) times dense (support x features) product, followed by a
batched d x d solve, so the cost is O(nnz(W) * d^2 + n d^3): linear in N for a sparse kernel.

Interpolation bound (``clamp=True``, ``LearnerConfig.interpolate``, off by default, see
:mod:`mt_learner.config` for the tasks that use it): the
prediction is clipped per output to [min, max] of the targets y_i of the support samples
with c_i > 0 at that query. A local linear fit evaluated at a query far from the
c-weighted mean z_bar of its active neighbours extrapolates by b_1^T (z - z_bar); with the
tree kernel in sparse regions (leaf-mates up to ~10 scaled units apart, one to a dozen
active samples after Eq. 8) the ridge rho = 1 is small against Cov_zz and this produced
values above every observed Q (+3.35 where all rewards are negative), which the max over
templates in Eq. 4 then propagated backwards. The paper describes V and mu as
interpolations between the neighbours' Q-values and actions; the bound enforces that
without touching fits that stay inside the data. Cost: one pass over the nonzeros of W
(CSR), or per-leaf bounds combined over the query's M leaves for a factored tree kernel.

The exploration covariance (paper section 3.2/4.2) uses the same machinery:
:class:`LocalCovariance` returns sum_i c_i (theta_i - mu)(theta_i - mu)^T / sum_i c_i around a
given mean mu(z) (the LWR mean, not the weighted average of the neighbours).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ['LocallyWeightedLinearRegression', 'LocalCovariance']


def _outer_rows(a, b):
    """Row-wise outer products flattened: (N, p), (N, q) -> (N, p*q)."""
    return (a[:, :, None] * b[:, None, :]).reshape(a.shape[0], -1)


def _check_weights(W, n_queries, n_support):
    if sp.issparse(W):
        W = W.tocsr()
    elif isinstance(W, np.ndarray) or not hasattr(W, '__matmul__'):
        W = sp.csr_matrix(np.asarray(W, dtype=float))
    if W.shape != (n_queries, n_support):
        raise ValueError(f'weight matrix has shape {W.shape}, expected ({n_queries}, '
                         f'{n_support}) (queries x support)')
    return W


_CACHE_FLOATS = 4_000_000


def _product(est, W) -> np.ndarray:
    """W @ est.features_; for a factored kernel (``W.q @ W.lt``) the support-side product
    ``W.lt @ features_`` is cached while it is small (few distinct leaves, e.g. many
    identical support states), which makes repeated queries O(n M)."""
    lt = getattr(W, 'lt', None)
    if lt is None:
        return np.asarray(W @ est.features_)
    if lt.shape[0] * est.features_.shape[1] > _CACHE_FLOATS:
        return np.asarray(W.q @ (lt @ est.features_))
    cache = getattr(est, '_lt_cache', None)
    if cache is None or cache[0] is not lt:
        cache = (lt, np.asarray(lt @ est.features_))
        est._lt_cache = cache
    return np.asarray(W.q @ cache[1])


class LocallyWeightedLinearRegression:
    """Local linear regression on [1, z] with a ridge on the slope.

    Args:
        ridge: rho >= 0 in scaled-state units (see module docstring).

    Attributes (after ``fit``):
        n_inputs_, n_outputs_: d and m.
        features_: (N, f) per-sample moment features, multiplied by ``sample_weight``.
    """

    def __init__(self, ridge: float = 1.0, clamp: bool = False):
        self.ridge = ridge
        self.clamp = bool(clamp)

    def fit(self, Z, Y, sample_weight=None) -> 'LocallyWeightedLinearRegression':
        """Store the support inputs ``Z`` (N, d), targets ``Y`` (N,) or (N, m) and optional
        per-sample weights (N,) >= 0 (the goodness u_i)."""
        if not (np.isfinite(self.ridge) and self.ridge >= 0):
            raise ValueError(f'ridge must be finite and >= 0, got {self.ridge}')
        Z = np.asarray(Z, dtype=float)
        Y = np.asarray(Y, dtype=float)
        if Z.ndim != 2:
            raise ValueError(f'Z must be (N, d), got {Z.shape}')
        self._vector = Y.ndim == 1
        Y = Y.reshape(Z.shape[0], -1) if Y.ndim == 1 else Y
        if Y.ndim != 2 or Y.shape[0] != Z.shape[0]:
            raise ValueError(f'Y must have {Z.shape[0]} rows, got {Y.shape}')
        if sample_weight is None:
            sample_weight = np.ones(Z.shape[0])
        sample_weight = np.asarray(sample_weight, dtype=float)
        if sample_weight.shape != (Z.shape[0],) or np.any(sample_weight < 0):
            raise ValueError('sample_weight must be (N,) and >= 0')
        n, d = Z.shape
        m = Y.shape[1]
        feats = np.concatenate([np.ones((n, 1)), Z, _outer_rows(Z, Z), Y, _outer_rows(Z, Y)],
                               axis=1)
        self.features_ = feats * sample_weight[:, None]
        self._lt_cache = None
        self._Y = Y
        self._active = sample_weight > 0
        self._leaf_bounds = None
        self.n_inputs_, self.n_outputs_ = d, m
        self.n_support_ = n
        return self

    def moments(self, W) -> np.ndarray:
        """(n, f) weighted moments for the (n, N) weight matrix ``W``."""
        return _product(self, _check_weights(W, W.shape[0], self.n_support_))

    def predict_from_moments(self, M, Zq):
        """Predictions (n, m) [or (n,)] and activations sum_i c_i (n,) from moments.

        Rows with zero activation get NaN; callers decide the fallback.
        """
        d, m = self.n_inputs_, self.n_outputs_
        Zq = np.asarray(Zq, dtype=float)
        n = M.shape[0]
        s0 = M[:, 0]
        with np.errstate(divide='ignore', invalid='ignore'):
            inv = np.where(s0 > 0, 1.0 / s0, np.nan)
        zbar = M[:, 1:1 + d] * inv[:, None]
        ezz = M[:, 1 + d:1 + d + d * d].reshape(n, d, d) * inv[:, None, None]
        o = 1 + d + d * d
        ybar = M[:, o:o + m] * inv[:, None]
        ezy = M[:, o + m:o + m + d * m].reshape(n, d, m) * inv[:, None, None]
        czz = ezz - zbar[:, :, None] * zbar[:, None, :]
        czy = ezy - zbar[:, :, None] * ybar[:, None, :]
        czz = 0.5 * (czz + np.swapaxes(czz, 1, 2)) + self.ridge * np.eye(d)[None]
        ok = s0 > 0
        slope = np.zeros((n, d, m))
        if np.any(ok):
            if self.ridge > 0:
                slope[ok] = np.linalg.solve(czz[ok], czy[ok])
            else:
                # rho = 0: minimum-norm slope where the neighbours are degenerate
                slope[ok] = np.linalg.pinv(czz[ok], hermitian=True) @ czy[ok]
        pred = ybar + np.einsum('nd,ndm->nm', Zq - zbar, slope)
        pred[~ok] = np.nan
        return (pred[:, 0] if self._vector else pred), s0

    def predict_from_weights(self, W, Zq):
        """Predictions and activations at scaled queries ``Zq`` (n, d) with weights ``W``
        (n, N sparse, w_i(z_q) without the sample weights)."""
        Zq = np.asarray(Zq, dtype=float)
        if Zq.ndim != 2 or Zq.shape[1] != self.n_inputs_:
            raise ValueError(f'Zq must be (n, {self.n_inputs_}), got {Zq.shape}')
        W = _check_weights(W, Zq.shape[0], self.n_support_)
        pred, act = self.predict_from_moments(_product(self, W), Zq)
        if self.clamp and Zq.shape[0]:
            lo, hi = self.bounds(W)
            p2 = pred.reshape(Zq.shape[0], -1)
            ok = np.isfinite(lo[:, 0])
            p2[ok] = np.minimum(np.maximum(p2[ok], lo[ok]), hi[ok])
        return pred, act

    def bounds(self, W):
        """Per query, the smallest and largest target (n, m) among the support samples
        with positive weight w_i(z) * u_i (+-inf where there is none)."""
        m = self.n_outputs_
        n = W.shape[0]
        Y, act = self._Y, self._active
        lt = getattr(W, 'lt', None)
        if lt is not None:
            # factored tree kernel W = Q Lt: bounds per leaf, then over the query's leaves
            if self._leaf_bounds is None or self._leaf_bounds[0] is not lt:
                lt = lt.tocsr()
                keep = act[lt.indices] & (lt.data > 0)
                rows = np.repeat(np.arange(lt.shape[0]), np.diff(lt.indptr))[keep]
                cols = lt.indices[keep]
                lo_l = np.full((lt.shape[0], m), np.inf)
                hi_l = np.full((lt.shape[0], m), -np.inf)
                np.minimum.at(lo_l, rows, Y[cols])
                np.maximum.at(hi_l, rows, Y[cols])
                self._leaf_bounds = (W.lt, lo_l, hi_l)
            _, lo_l, hi_l = self._leaf_bounds
            qm = W.q.tocsr()
            lo = np.full((n, m), np.inf)
            hi = np.full((n, m), -np.inf)
            rows = np.repeat(np.arange(n), np.diff(qm.indptr))
            keep = qm.data > 0
            np.minimum.at(lo, rows[keep], lo_l[qm.indices[keep]])
            np.maximum.at(hi, rows[keep], hi_l[qm.indices[keep]])
            return lo, hi
        W = W.tocsr()
        keep = act[W.indices] & (W.data > 0)
        rowid = np.repeat(np.arange(n), np.diff(W.indptr))
        counts = np.bincount(rowid[keep], minlength=n)
        lo = np.full((n, m), np.inf)
        hi = np.full((n, m), -np.inf)
        cols = W.indices[keep]
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        has = counts > 0
        if cols.size:
            vals = Y[cols]
            lo[has] = np.minimum.reduceat(vals, starts[has], axis=0)
            hi[has] = np.maximum.reduceat(vals, starts[has], axis=0)
        return lo, hi


class LocalCovariance:
    """Locally weighted covariance of targets around a given local mean.

    Attributes (after ``fit``):
        features_: (N, 1 + k + k^2) = sample_weight * [1, theta, theta theta^T].
    """

    def fit(self, Theta, sample_weight=None) -> 'LocalCovariance':
        Theta = np.asarray(Theta, dtype=float)
        if Theta.ndim != 2:
            raise ValueError(f'Theta must be (N, k), got {Theta.shape}')
        n, k = Theta.shape
        if sample_weight is None:
            sample_weight = np.ones(n)
        sample_weight = np.asarray(sample_weight, dtype=float)
        if sample_weight.shape != (n,) or np.any(sample_weight < 0):
            raise ValueError('sample_weight must be (N,) and >= 0')
        feats = np.concatenate([np.ones((n, 1)), Theta, _outer_rows(Theta, Theta)], axis=1)
        self.features_ = feats * sample_weight[:, None]
        self._lt_cache = None
        self.n_outputs_ = k
        self.n_support_ = n
        return self

    def predict_from_weights(self, W, mean):
        """(n, k, k) covariances around ``mean`` (n, k) and activations (n,); NaN where the
        activation is zero."""
        mean = np.asarray(mean, dtype=float)
        k = self.n_outputs_
        W = _check_weights(W, mean.shape[0], self.n_support_)
        M = _product(self, W)
        n = M.shape[0]
        s0 = M[:, 0]
        with np.errstate(divide='ignore', invalid='ignore'):
            inv = np.where(s0 > 0, 1.0 / s0, np.nan)
        et = M[:, 1:1 + k] * inv[:, None]
        ett = M[:, 1 + k:].reshape(n, k, k) * inv[:, None, None]
        # E[(t - mu)(t - mu)^T] = E[t t^T] - mu E[t]^T - E[t] mu^T + mu mu^T
        cov = ett - mean[:, :, None] * et[:, None, :] - et[:, :, None] * mean[:, None, :] \
            + mean[:, :, None] * mean[:, None, :]
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        return cov, s0
