"""LAWER for one motion template: V^p by advantage-weighted LWR, u by Eq. 8 (or tau).

Paper sections 3.2 and 4. For template p with support states s_i (scaled, z_i = s_i / scale),
FQI targets Q~_i (Eq. 4) and kernel w_ij:

* Q(s_i, a_i) := Q~_i. The targets are used directly as the Q-values of the data points.
  The paper's tasks are deterministic (the templates are deterministic functions of state and
  theta), so Q~_i is an unbiased one-sample estimate of Q(s_i, theta_i); a regression in
  (s, theta)-space would need a state-action kernel the paper does not define and would blur
  exactly the precision in theta the paper says templates need.
* V(s) = advantage-weighted LWR of the Q~_i with weights w_i(s) u_i (:mod:`mt_learner.lwr`).
* A_i = Q~_i - V(s_i).
* ``weighting='optimized'`` (section 4.2): u maximises Eq. 8 by projected gradient ascent
  (:mod:`mt_learner.weights`). Every ``m_opt`` steps (counted over all FQI iterations of the
  update) V(s_i) is recomputed with the current u, and the tree kernel is refitted to it; V
  is also recomputed whenever the FQI targets change. u_exp solves the same problem with
  eta_exp, once per update after the FQI loop, with V (from u) fixed.
* ``weighting='tau'`` (original LAWER): per FQI iteration, V_0 = LWR with u = 1, A = Q~ - V_0,
  u = exp(tau * normalised A), V = LWR with u; u_exp = u (the original's covariance uses the
  same advantage weights).

The tree kernel's V in the first iteration: the very first kernel of a cold start is fitted
to the targets Q~_i themselves (no V exists yet; Ernst et al.'s FQI fits trees to exactly
these), V is computed with it, and the trees are refitted to that V before the first
gradient step; warm starts reuse the previous policy's trees on the new support; from then
on the trees follow V. Initial u (cold rows): u_i = min(1, eta / sum_j w_ij), so the summed
activation starts at ~eta everywhere.

Interpolation bound (``interpolate``, off by default): V, Q and mu never leave the range of the
targets of the neighbours that carry weight at the query (:mod:`mt_learner.lwr`).

Low-activation fallback (:class:`LocalLAWER`): where sum_i w_i(s) u_i < ``min_activation``
the regression uses the kernel weights alone (u = 1: the local behaviour average, always
well-posed where there are neighbours); where there are no neighbours at all (Gaussian
kernel beyond its cutoff) V is the value at the nearest support state and the policy uses the
template's initial Gaussian for theta.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .config import LearnerConfig
from .kernels.gaussian import GaussianKernel
from .kernels.tree import ExtraTreesKernel
from .lwr import LocalCovariance, LocallyWeightedLinearRegression
from .weights import (advantage_scale, initial_activations, projected_gradient_ascent,
                      tau_weights)

__all__ = ['LocalLAWER', 'TemplateLAWER', 'SOURCE_WEIGHTED', 'SOURCE_KERNEL_ONLY',
           'SOURCE_NEAREST']

SOURCE_WEIGHTED = 0     #: estimate from w_i(s) u_i
SOURCE_KERNEL_ONLY = 1  #: low activation: estimate from w_i(s) alone
SOURCE_NEAREST = 2      #: no neighbour: value of the nearest support state, initial theta


class LocalLAWER:
    """Evaluation form of one template's estimate: V, mu and Sigma at any scaled state.

    Args:
        kernel: fitted kernel on the support (``weights(Zq)``, ``n_support``).
        Z: (N, d) scaled support states; q: (N,) Q-values (FQI targets); u: (N,) goodness.
        theta: optional (N, k) parameters (for mu); u_exp: optional (N,) weights for Sigma.
        ridge, min_activation, interpolate: see :class:`mt_learner.config.LearnerConfig`.
        sample_mask: optional (N,) bool, the rows to use (the others count as absent).
    """

    def __init__(self, kernel, Z, q, u, theta=None, u_exp=None, ridge=1.0,
                 min_activation=1e-2, interpolate=False, sample_mask=None):
        self.kernel = kernel
        self.Z = np.asarray(Z, dtype=float)
        self.min_activation = float(min_activation)
        q = np.asarray(q, dtype=float).reshape(-1, 1)
        self.n_params = 0 if theta is None else np.shape(theta)[1]
        Y = q if theta is None else np.concatenate([q, np.asarray(theta, dtype=float)], axis=1)
        self._reg = LocallyWeightedLinearRegression(ridge, interpolate).fit(self.Z, Y, u)
        # the low-activation fallback: the kernel weights alone, on the rows in use
        self._reg1 = LocallyWeightedLinearRegression(ridge, interpolate).fit(
            self.Z, Y, None if sample_mask is None else np.asarray(sample_mask, float))
        self._cov = self._cov1 = None
        if theta is not None:
            self._cov = LocalCovariance().fit(theta, u if u_exp is None else u_exp)
            self._cov1 = LocalCovariance().fit(theta)
        self._nn = None

    def _nearest(self, Zq):
        if self._nn is None:
            self._nn = cKDTree(self.Z)
        return self._nn.query(Zq, k=1)[1]

    def evaluate(self, Zq, W=None, covariance=False):
        """Estimates at scaled states ``Zq`` (n, d).

        Returns:
            dict with ``values`` (n,), ``mean`` (n, k) if theta was given, ``cov``
            (n, k, k) if ``covariance`` (NaN where no neighbour), ``source`` (n,) int8
            (SOURCE_* constants) and ``weights`` (the (n, N) kernel matrix used).
        """
        Zq = np.asarray(Zq, dtype=float)
        if W is None:
            W = self.kernel.weights(Zq)
        out, act = self._reg.predict_from_weights(W, Zq)
        source = np.zeros(Zq.shape[0], np.int8)
        low = ~(act >= self.min_activation)
        if np.any(low):
            idx = np.nonzero(low)[0]
            out1, act1 = self._reg1.predict_from_weights(W[idx], Zq[idx])
            out[idx] = out1
            source[idx] = SOURCE_KERNEL_ONLY
            empty = idx[~(act1 > 0)]
            if empty.size:
                nn = self._nearest(Zq[empty])
                zn = self.Z[nn]
                out_nn, _ = self._reg.predict_from_weights(self.kernel.weights(zn), zn)
                bad = np.isnan(out_nn[:, 0])
                if np.any(bad):
                    out_nn[bad], _ = self._reg1.predict_from_weights(
                        self.kernel.weights(zn[bad]), zn[bad])
                out[empty] = out_nn
                source[empty] = SOURCE_NEAREST
        res = {'values': out[:, 0].copy(), 'source': source, 'weights': W}
        if self.n_params:
            res['mean'] = out[:, 1:].copy()
            if covariance:
                cov, act_e = self._cov.predict_from_weights(W, res['mean'])
                low_e = ~(act_e >= self.min_activation)
                if np.any(low_e):
                    cov1, _ = self._cov1.predict_from_weights(W[np.nonzero(low_e)[0]],
                                                              res['mean'][low_e])
                    cov[low_e] = cov1
                cov[source == SOURCE_NEAREST] = np.nan
                res['cov'] = cov
        return res

    def values(self, Zq, W=None) -> np.ndarray:
        return self.evaluate(Zq, W)['values']


class TemplateLAWER:
    """Estimator: (optimized) LAWER for one template across the FQI iterations of an update.

    ``fit(Z, q)`` starts with the first FQI targets, ``update(q)`` continues with new targets
    (keeping u, the kernel and the step counter), ``fit_exploration()`` computes u_exp.

    Args: ``config`` (a :class:`mt_learner.config.LearnerConfig`, default settings if None),
    with ``changes`` to its fields applied; ``random_state`` seeds the trees.

    Attributes (after ``fit``):
        kernel_: current kernel (``TreeKernel`` or ``GaussianKernel``) on the support.
        u_, u_exp_: (N,) goodness weights for V/mu and for the covariance.
        targets_: (N,) current FQI targets Q~_i; values_: (N,) V(s_i); advantages_.
        n_gradient_steps_, n_kernel_fits_: work done.
    """

    def __init__(self, config: LearnerConfig | None = None, random_state=None, **changes):
        self.config = (config or LearnerConfig()).replace(**changes)
        self.random_state = random_state

    # -- fitting -------------------------------------------------------------------------
    def fit(self, Z, q, *, kernel=None, u_init=None, u_exp_init=None) -> 'TemplateLAWER':
        """Start on scaled support states ``Z`` (N, d) with FQI targets ``q`` (N,).

        Args:
            kernel: optional ready kernel on ``Z`` (warm start); otherwise one is fitted
                (tree kernel: to ``q``).
            u_init, u_exp_init: optional (N,) warm-start weights; NaN entries (rows the
                previous policy did not know) get the cold initialisation.
        """
        Z = np.asarray(Z, dtype=float)
        q = np.asarray(q, dtype=float)
        if Z.ndim != 2 or Z.shape[0] < 1 or not np.all(np.isfinite(Z)):
            raise ValueError(f'Z must be a finite (N >= 1, d) array, got {Z.shape}')
        if q.shape != (Z.shape[0],) or not np.all(np.isfinite(q)):
            raise ValueError(f'q must be finite with shape ({Z.shape[0]},), got {q.shape}')
        self.support_ = Z
        self.rng_ = np.random.default_rng(self.random_state)
        self.n_kernel_fits_ = 0
        self.n_gradient_steps_ = 0
        self._kernel_on_targets = kernel is None
        if kernel is None:
            kernel = self._new_kernel(q)
        elif kernel.n_support != Z.shape[0]:
            raise ValueError(f'the warm-start kernel has {kernel.n_support} support states, '
                             f'Z has {Z.shape[0]}')
        self._set_kernel(kernel)
        self.u_ = self._initial(u_init, self.config.eta, 'u_init')
        self._u_exp_init = self._initial(u_exp_init, self.config.eta_exp, 'u_exp_init')
        self.u_exp_ = None
        self.targets_ = None
        self.values_ = None
        return self.update(q)

    def _initial(self, u0, eta, name):
        cold = initial_activations(self.W_, eta, self.rowsum_)
        if self.config.weighting == 'tau':
            cold = np.ones_like(cold)
        if u0 is None:
            return cold
        u0 = np.asarray(u0, dtype=float)
        if u0.shape != cold.shape:
            raise ValueError(f'{name} must have shape {cold.shape}, got {u0.shape}')
        out = np.where(np.isnan(u0), cold, u0)
        if self.config.weighting == 'optimized':
            out = np.clip(out, 0.0, 1.0)
        return out

    def update(self, q) -> 'TemplateLAWER':
        """Continue with new FQI targets ``q`` (N,) (one FQI iteration)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.support_.shape[0],) or not np.all(np.isfinite(q)):
            raise ValueError(f'q must be finite with shape ({self.support_.shape[0]},)')
        first = self.targets_ is None
        self.targets_ = q
        self.z_ = advantage_scale(q)
        if self.config.weighting == 'tau':
            if not first and self.kernel_.adaptive:
                self._set_kernel(self._new_kernel(self._tree_fit_target()))
            base = self._local(np.ones_like(q)).values(self.support_, self.W_)
            self.u_ = tau_weights(self.W_, q - base, self.config.tau)
            self._recompute_values()
        else:
            self._optimise(int(self.config.n_opt))
        self.advantages_ = self.targets_ - self.values_
        return self

    def _optimise(self, n_steps):
        m_opt = int(self.config.m_opt)
        remaining = n_steps
        first = True
        while remaining > 0:
            step = self.n_gradient_steps_
            at_block = step % m_opt == 0
            if first or at_block:
                self._recompute_values()
                if self.kernel_.adaptive and (
                        (at_block and step > 0) or self._kernel_on_targets):
                    # Section 4.2: w_ij recalculated with the new estimate of V(s_i); a cold
                    # start's first trees (fitted to the targets, no V existed) at once.
                    self._set_kernel(self._new_kernel(self._tree_fit_target()))
                    self._kernel_on_targets = False
                    self._recompute_values()
                adv = self.targets_ - self.values_
            chunk = min(remaining, m_opt - step % m_opt)
            self.u_ = projected_gradient_ascent(self.u_, self.W_, adv, self.z_,
                                                self.config.lam, self.config.eta, chunk,
                                                WT=self.WT_, rowsum=self.rowsum_)
            self.n_gradient_steps_ += chunk
            remaining -= chunk
            first = False
        self._recompute_values()

    def fit_exploration(self) -> 'TemplateLAWER':
        """u_exp: Eq. 8 with eta_exp and A = Q~ - V fixed (or u_exp = u for ``'tau'``)."""
        if self.config.weighting == 'tau':
            self.u_exp_ = self.u_.copy()
        else:
            self.u_exp_ = projected_gradient_ascent(
                self._u_exp_init, self.W_, self.advantages_, self.z_, self.config.lam,
                self.config.eta_exp, int(self.config.n_opt_exp), WT=self.WT_,
                rowsum=self.rowsum_)
        return self

    # -- helpers -------------------------------------------------------------------------
    def _tree_fit_target(self):
        """What the trees are fitted to: V(s_i) (paper) or the FQI targets Q~_i."""
        return self.values_ if self.config.tree_target == 'value' else self.targets_

    def _new_kernel(self, y):
        self.n_kernel_fits_ += 1
        if self.config.kernel == 'gauss':
            return GaussianKernel(self.config.gauss_cutoff,
                                  self.config.max_neighbors).fit(self.support_)
        c = self.config
        est = ExtraTreesKernel(c.n_trees, c.k_splits, c.n_min, c.exact_k,
                               random_state=self.rng_, threads=c.tree_threads).fit(self.support_, y)
        return est.kernel_

    def _set_kernel(self, kernel):
        self.kernel_ = kernel
        self.W_ = kernel.gram()
        self.WT_ = self.W_ if kernel.symmetric else self.W_.T.tocsr()  # Eq. 9 needs w_ik
        self.rowsum_ = np.asarray(self.W_.sum(axis=1)).ravel()
        self._query_cache = {}

    def _local(self, u, theta=None, u_exp=None, sample_mask=None):
        return LocalLAWER(self.kernel_, self.support_, self.targets_, u, theta, u_exp,
                          self.config.ridge, self.config.min_activation,
                          self.config.interpolate, sample_mask)

    def _recompute_values(self):
        self.values_ = self._local(self.u_).values(self.support_, self.W_)

    def local_model(self, theta=None) -> LocalLAWER:
        """The current estimate in evaluation form (with ``theta`` for mu and Sigma)."""
        return self._local(self.u_, theta, self.u_exp_)

    def predict_values(self, Zq, cache_key=None, halves: bool = False) -> np.ndarray:
        """V^p at scaled states ``Zq`` (n,); ``cache_key`` reuses the kernel weights of the
        same query set while the kernel does not change. ``halves``: (2, n), V from the rows
        of even and of odd index alone (two independent estimates, for a double estimator)."""
        W = self._query_cache.get(cache_key) if cache_key is not None else None
        if W is None:
            W = self.kernel_.weights(Zq)
            if cache_key is not None:
                self._query_cache[cache_key] = W
        if not halves:
            return self._local(self.u_).values(Zq, W)
        even = np.arange(self.support_.shape[0]) % 2 == 0
        v = np.stack([self._local(self.u_ * half, sample_mask=half).values(Zq, W)
                      for half in (even, ~even)])
        # a query whose neighbours are all in one half: both estimates are that half's
        for a, b in ((0, 1), (1, 0)):
            v[a] = np.where(np.isnan(v[a]), v[b], v[a])
        lost = np.isnan(v[0])
        if np.any(lost):
            v[:, lost] = self._local(self.u_).values(Zq[lost], W[np.nonzero(lost)[0]])
        return v

