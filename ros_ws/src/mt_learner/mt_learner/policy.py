"""The learned policy: template selection and parameter distributions, evaluable anywhere.

pi(m_p, theta_p | s) = pi(m_p | s) pi_p(theta_p | s) (paper section 2.1):

* Template selection (section 4): exploration draws m_p from a soft-max over V^p(s_p) among
  the allowed templates, P(p) ~ exp((V^p - max) / T), with T = ``softmax_temperature`` times
  the mean |Q| of the data (so T is in the task's value units; the paper does not give its
  temperature). Greedy takes the argmax (lowest index on ties) among the templates with
  data; where no allowed template has data it draws uniformly, as the executor's initial
  policy (`mt_executor.rollout.InitialPolicy`) does.
* Parameters: theta ~ N(mu_p(s), Sigma_p(s)) clipped to the template's bounds; greedy
  theta = mu_p(s) clipped to the bounds. mu_p is the advantage-weighted LWR of the parameters (weights
  w_i(s) u_i); Sigma_p the u_exp-weighted covariance of the neighbouring parameters around
  mu_p(s), plus (cov_floor * (upper - lower))^2 on the diagonal. Sampling uses an eigen
  decomposition, so a singular covariance (a parameter with zero range) is fine.
* A template without data yet (never executed) uses its initial Gaussian
  (``TemplateSpec.init_mean``, ``init_std``). For selection it is given the value of the best
  allowed template that has data at that state (or ``value_unexplored`` if none has), so the
  soft-max tries it about as often as the best known option; greedy selection picks it only
  if no allowed template has data (then uniformly, see above). ``values()`` returns ``value_unexplored`` (the largest
  FQI target of the last update, 0 for an unlearned policy) for it.
* Low activation: see :mod:`mt_learner.lawer` (kernel-only weights, then the nearest support
  state's value and the initial Gaussian for theta).

States passed in are raw template states (as in :class:`~mt_learner.data.TemplateData`);
the policy scales them itself. Evaluation needs numpy and scipy only (no scikit-learn, no
learner): the tree kernel is traversed from its arrays.

Serialisation (:meth:`Policy.to_arrays`): a JSON-able ``meta`` dict and a dict of plain
float64/int64 arrays named ``t{p}/...``. Per template p: ``state_scale``, ``kernel_scale``
(the scale actually used, 1/sqrt(D) for a Gaussian bandwidth D), ``param_lower``,
``param_upper``, ``init_mean``, ``init_std``; with data also ``support_states`` (N, ds),
``support_params`` (N, k), ``q`` (N,) Q-values, ``u``, ``u_exp`` (N,); tree kernel:
``tree/node_counts`` (M,), ``tree/children_left``, ``tree/children_right``,
``tree/feature``, ``tree/threshold`` (all nodes, sklearn layout, ids local to each tree) and
``tree/support_leaves`` (N, M) local leaf id of every support state (omitted with
``compact=True``; then recomputed on load). Integer arrays may arrive as float64.
"""
from __future__ import annotations

import json
import pathlib
import zipfile

import numpy as np

from .data import TemplateSpec
from .kernels.gaussian import GaussianKernel
from .kernels.tree import TreeEnsemble, TreeKernel
from .lawer import SOURCE_NEAREST, LocalLAWER

__all__ = ['Policy', 'SOURCE_NO_DATA', 'FORMAT']

FORMAT = 'mt_learner.policy/1'
SOURCE_NO_DATA = 3  #: the template has no data: initial Gaussian, ``value_unexplored``


class TemplateModel:
    """One template of a policy (spec, support and its evaluation model)."""

    def __init__(self, spec: TemplateSpec, kernel_scale, support=None, kernel=None,
                 ridge=1.0, min_activation=1e-2, interpolate=False):
        self.spec = spec
        self.kernel_scale = np.asarray(kernel_scale, dtype=float)
        self.support = support          # dict states, params, q, u, u_exp, or None
        self.kernel = kernel
        self.model = None
        if support is not None:
            z = support['states'] / self.kernel_scale
            self.model = LocalLAWER(kernel, z, support['q'], support['u'],
                                    support['params'], support['u_exp'], ridge, min_activation,
                                    interpolate)

    @property
    def has_data(self) -> bool:
        return self.support is not None


class Policy:
    """A self-contained policy over P motion templates (see module docstring).

    Build it with :func:`mt_learner.learning.learn`, :meth:`initial` or :meth:`from_arrays`.
    """

    def __init__(self, entries, *, kernel='tree', weighting='optimized', temperature=1.0,
                 value_unexplored=0.0, ridge=1.0, min_activation=1e-2, cov_floor=0.01,
                 interpolate=False,
                 gauss_cutoff=1e-3, max_neighbors=0, info=None):
        self._entries = list(entries)
        self.kernel = kernel
        self.weighting = weighting
        self.temperature = float(temperature)
        self.value_unexplored = float(value_unexplored)
        self.ridge = float(ridge)
        self.min_activation = float(min_activation)
        self.interpolate = bool(interpolate)
        self.cov_floor = float(cov_floor)
        self.gauss_cutoff = float(gauss_cutoff)
        self.max_neighbors = int(max_neighbors)
        self.info = dict(info or {})
        self.specs = [e.spec for e in self._entries]
        self._floor = [np.diag((self.cov_floor * (s.param_upper - s.param_lower)) ** 2)
                       for s in self.specs]

    # -- construction --------------------------------------------------------------------
    @classmethod
    def initial(cls, specs, config=None) -> 'Policy':
        """The policy before any learning: every template uses its initial Gaussian and
        selection is uniform among the allowed templates (all values equal)."""
        from .config import LearnerConfig
        config = config or LearnerConfig()
        entries = [TemplateModel(s, config.bandwidth_scale(p, s.state_scale))
                   for p, s in enumerate(specs)]
        return cls.from_config(entries, config, config.softmax_temperature, 0.0,
                               {'initial': True})

    @classmethod
    def from_config(cls, entries, config, temperature, value_unexplored, info) -> 'Policy':
        """A policy over ``entries`` with the evaluation settings of ``config`` (a
        :class:`~mt_learner.config.LearnerConfig`); ``temperature`` in value units."""
        return cls(entries, kernel=config.kernel, weighting=config.weighting,
                   temperature=temperature, value_unexplored=value_unexplored,
                   ridge=config.ridge, min_activation=config.min_activation,
                   interpolate=config.interpolate,
                   cov_floor=config.cov_floor,
                   gauss_cutoff=config.gauss_cutoff, max_neighbors=config.max_neighbors,
                   info=info)

    @property
    def n_templates(self) -> int:
        return len(self._entries)

    @property
    def has_data(self) -> np.ndarray:
        """(P,) bool: which templates have learned estimates."""
        return np.array([e.has_data for e in self._entries], dtype=bool)

    def support(self, p: int) -> dict | None:
        """Template p's support arrays (states, params, q, u, u_exp) or None."""
        self._check_p(p)
        s = self._entries[p].support
        return None if s is None else {k: v.copy() for k, v in s.items()}

    # -- evaluation ----------------------------------------------------------------------
    def _check_p(self, p):
        if not isinstance(p, (int, np.integer)) or not 0 <= p < self.n_templates:
            raise ValueError(f'template index must be an int in [0, {self.n_templates}), '
                             f'got {p!r}')

    def _states(self, p, states):
        spec = self.specs[p]
        s = np.asarray(states, dtype=float)
        if s.ndim == 1 and s.size == spec.state_dim:
            s = s[None, :]
        if s.ndim != 2 or s.shape[1] != spec.state_dim:
            raise ValueError(f'states of template {p} ({spec.name}) must be (b, '
                             f'{spec.state_dim}), got {np.shape(states)}')
        if not np.all(np.isfinite(s)):
            raise ValueError(f'states of template {p} ({spec.name}) must be finite')
        return s

    def evaluate(self, p: int, states, covariance: bool = True, _weights=None) -> dict:
        """V^p, mu_p (clipped to the bounds) and Sigma_p at raw states (b, ds_p).

        Returns a dict with ``values`` (b,), ``mean`` (b, k), ``cov`` (b, k, k) if
        ``covariance``, ``source`` (b,) int8 (``mt_learner.lawer.SOURCE_*`` or
        ``SOURCE_NO_DATA``).
        """
        self._check_p(p)
        s = self._states(p, states)
        e = self._entries[p]
        spec = e.spec
        b = s.shape[0]
        if not e.has_data:
            res = {'values': np.full(b, self.value_unexplored),
                   'mean': np.broadcast_to(spec.init_mean, (b, spec.param_dim)).copy(),
                   'source': np.full(b, SOURCE_NO_DATA, np.int8)}
            if covariance:
                res['cov'] = np.broadcast_to(np.diag(spec.init_std ** 2) + self._floor[p],
                                             (b, spec.param_dim, spec.param_dim)).copy()
            return res
        res = e.model.evaluate(s / e.kernel_scale, _weights, covariance)
        nearest = res['source'] == SOURCE_NEAREST
        res['mean'][nearest] = spec.init_mean
        np.clip(res['mean'], spec.param_lower, spec.param_upper, out=res['mean'])
        if covariance:
            cov = res['cov']
            cov[nearest] = np.diag(spec.init_std ** 2)
            cov += self._floor[p]
        return res

    def values(self, p: int, states) -> np.ndarray:
        """V^p(s) (b,) at raw states (b, ds_p)."""
        return self.evaluate(p, states, covariance=False)['values']

    def mean(self, p: int, states) -> np.ndarray:
        """mu_p(s) (b, k_p), clipped to the parameter bounds."""
        return self.evaluate(p, states, covariance=False)['mean']

    def covariance(self, p: int, states) -> np.ndarray:
        """Sigma_p(s) (b, k_p, k_p) of the exploration distribution."""
        return self.evaluate(p, states, covariance=True)['cov']

    def sample_params(self, p: int, mean, cov, rng) -> np.ndarray:
        """theta ~ N(mean, cov) row-wise, clipped to template p's bounds."""
        spec = self.specs[p]
        lam, vec = np.linalg.eigh(cov)
        eps = rng.standard_normal(mean.shape)
        theta = mean + np.einsum('bij,bj->bi', vec, np.sqrt(np.maximum(lam, 0.0)) * eps)
        return np.clip(theta, spec.param_lower, spec.param_upper)

    def select(self, states_by_template: dict, allowed, greedy, rng):
        """Choose a template and its parameters for every row of a batch.

        Args:
            states_by_template: q -> (b, ds_q) raw states, for every q some row allows.
            allowed: (b, P) bool, A(sigma) per row (at least one per row).
            greedy: (b,) bool, rows that act greedily (argmax template, theta = mu).
            rng: numpy Generator (the only source of randomness).

        Returns:
            (templates (b,) int64, list of b parameter vectors (k_p,)).
        """
        allowed = np.asarray(allowed)
        if allowed.ndim != 2 or allowed.shape[1] != self.n_templates or allowed.dtype != bool:
            raise ValueError(f'allowed must be a (b, {self.n_templates}) bool array, got '
                             f'{allowed.dtype} {allowed.shape}')
        b = allowed.shape[0]
        greedy = np.asarray(greedy)
        if greedy.shape != (b,) or greedy.dtype != bool:
            raise ValueError(f'greedy must be a ({b},) bool array, got {greedy.dtype} '
                             f'{greedy.shape}')
        if not np.all(allowed.any(axis=1)):
            raise ValueError(f'rows {np.nonzero(~allowed.any(axis=1))[0][:5].tolist()} allow '
                             'no template; a terminal state needs no decision')
        if not isinstance(rng, np.random.Generator):
            raise ValueError('rng must be a numpy.random.Generator (np.random.default_rng)')
        has = self.has_data
        values = np.full((b, self.n_templates), -np.inf)
        cache = {}
        for q in range(self.n_templates):
            rows = np.nonzero(allowed[:, q])[0]
            if rows.size == 0:
                continue
            if q not in states_by_template:
                raise ValueError(f'rows allow template {q} ({self.specs[q].name}) but '
                                 f'states_by_template has no entry {q}')
            sq = np.asarray(states_by_template[q], dtype=float)
            if sq.ndim != 2 or sq.shape != (b, self.specs[q].state_dim):
                raise ValueError(f'states_by_template[{q}] must be ({b}, '
                                 f'{self.specs[q].state_dim}), got {sq.shape}')
            if has[q]:
                ev = self.evaluate(q, sq[rows], covariance=False)
                values[rows, q] = ev['values']
                cache[q] = (rows, ev)
        with_data = allowed & has[None, :]
        best = np.max(np.where(with_data, values, -np.inf), axis=1)
        any_data = np.isfinite(best)
        explore = np.where(allowed & ~has[None, :],
                           np.where(any_data, best, self.value_unexplored)[:, None], values)
        explore = np.where(allowed, explore, -np.inf)
        logits = (explore - explore.max(axis=1, keepdims=True)) / self.temperature
        prob = np.where(allowed, np.exp(logits), 0.0)
        cum = np.cumsum(prob, axis=1)
        draw = rng.random(b) * cum[:, -1]
        explore_choice = np.minimum((cum <= draw[:, None]).sum(axis=1), self.n_templates - 1)
        # no allowed template has data: all values are equal, so the soft-max draw is the
        # uniform choice among the allowed ones (the initial policy's rule, greedy or not)
        greedy_choice = np.where(any_data,
                                 np.argmax(np.where(with_data, values, -np.inf), axis=1),
                                 explore_choice)
        templates = np.where(greedy, greedy_choice, explore_choice).astype(np.int64)
        params = [None] * b
        for p in np.unique(templates):
            p = int(p)
            rows_p = np.nonzero(templates == p)[0]
            if p in cache:
                rows_c, ev_c = cache[p]
                pos = np.searchsorted(rows_c, rows_p)
                ev = self.evaluate(p, np.asarray(states_by_template[p], float)[rows_p],
                                   covariance=True, _weights=ev_c['weights'][pos])
            else:
                ev = self.evaluate(p, np.asarray(states_by_template[p], float)[rows_p],
                                   covariance=True)
            theta = ev['mean'].copy()
            noisy = ~greedy[rows_p]
            if np.any(noisy):
                theta[noisy] = self.sample_params(p, ev['mean'][noisy], ev['cov'][noisy], rng)
            for i, r in enumerate(rows_p):
                params[r] = theta[i]
        return templates, params

    # -- serialisation -------------------------------------------------------------------
    def to_arrays(self, compact: bool = False) -> tuple[dict, dict[str, np.ndarray]]:
        """(JSON-able meta, name -> float64/int64 array); see the module docstring."""
        meta = {'format': FORMAT, 'kernel': self.kernel, 'weighting': self.weighting,
                'temperature': self.temperature, 'value_unexplored': self.value_unexplored,
                'ridge': self.ridge, 'min_activation': self.min_activation,
                'interpolate': self.interpolate,
                'cov_floor': self.cov_floor,
                'gauss_cutoff': self.gauss_cutoff,
                'max_neighbors': self.max_neighbors,
                'info': self.info, 'templates': []}
        arrays = {}
        for p, e in enumerate(self._entries):
            spec = e.spec
            t = {'name': spec.name, 'state_dim': spec.state_dim,
                 'param_dim': spec.param_dim, 'has_data': e.has_data,
                 'n_support': 0 if e.support is None else int(e.support['q'].size)}
            pre = f't{p}/'
            arrays[pre + 'state_scale'] = spec.state_scale.astype(float)
            arrays[pre + 'kernel_scale'] = e.kernel_scale.astype(float)
            for key in ('param_lower', 'param_upper', 'init_mean', 'init_std'):
                arrays[pre + key] = getattr(spec, key).astype(float)
            if e.has_data:
                sup = e.support
                arrays[pre + 'support_states'] = sup['states'].astype(float)
                arrays[pre + 'support_params'] = sup['params'].astype(float)
                for key in ('q', 'u', 'u_exp'):
                    arrays[pre + key] = sup[key].astype(float)
                if isinstance(e.kernel, TreeKernel):
                    ens = e.kernel.ensemble
                    for key, val in ens.to_arrays().items():
                        arrays[pre + 'tree/' + key] = val
                    if not compact:
                        arrays[pre + 'tree/support_leaves'] = ens.to_local(
                            e.kernel.support_leaves)
                    t['n_trees'] = ens.n_trees
            meta['templates'].append(t)
        json.dumps(meta)  # fail here, not in the node, if something is not JSON-able
        return meta, arrays

    @classmethod
    def from_arrays(cls, meta: dict, arrays: dict) -> 'Policy':
        """Rebuild a policy from :meth:`to_arrays` output; ValueError on malformed input."""
        if not isinstance(meta, dict) or meta.get('format') != FORMAT:
            raise ValueError(f"meta must be a dict with format {FORMAT!r}; got "
                             f"{meta.get('format') if isinstance(meta, dict) else type(meta)}")
        if not isinstance(arrays, dict):
            raise ValueError('arrays must be a dict name -> array')

        def num(key, lo=None, hi=None):
            v = meta.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ValueError(f'meta[{key!r}] must be a finite number, got {v!r}')
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise ValueError(f'meta[{key!r}] = {v} outside [{lo}, {hi}]')
            return v

        kernel = meta.get('kernel')
        if kernel not in ('tree', 'gauss'):
            raise ValueError(f"meta['kernel'] must be 'tree' or 'gauss', got {kernel!r}")
        weighting = meta.get('weighting')
        if weighting not in ('optimized', 'tau'):
            raise ValueError(f"meta['weighting'] must be 'optimized' or 'tau', got "
                             f"{weighting!r}")
        if meta.get('param_margin', 0.0) != 0.0:
            # written with an option since removed: its draws passed the parameter bounds
            raise ValueError(f"meta['param_margin'] = {meta['param_margin']!r}: this policy "
                             'draws parameters past their bounds, which this version no longer '
                             'does; learn it again (a policy file with param_margin 0 or none '
                             'still loads)')
        settings = dict(kernel=kernel, weighting=weighting,
                        temperature=num('temperature', 1e-300),
                        value_unexplored=num('value_unexplored'), ridge=num('ridge', 0),
                        min_activation=num('min_activation', 0), cov_floor=num('cov_floor', 0),
                        # policies written before the option existed did not interpolate
                        interpolate=bool(meta.get('interpolate', False)),
                        gauss_cutoff=num('gauss_cutoff', 1e-300, 1),
                        max_neighbors=int(num('max_neighbors', 0)),
                        info=meta.get('info') if isinstance(meta.get('info'), dict) else {})
        templates = meta.get('templates')
        if not isinstance(templates, list) or not templates:
            raise ValueError("meta['templates'] must be a non-empty list")

        def arr(name, shape=None, finite=True):
            if name not in arrays:
                raise ValueError(f'array {name!r} is missing')
            a = np.asarray(arrays[name])
            if a.dtype.kind not in 'fiub':
                raise ValueError(f'array {name!r} must be numeric, got {a.dtype}')
            a = a.astype(float)
            if shape is not None and a.shape != shape:
                raise ValueError(f'array {name!r} has shape {a.shape}, expected {shape}')
            if finite and not np.all(np.isfinite(a)):
                raise ValueError(f'array {name!r} holds non-finite values')
            return a

        entries = []
        for p, t in enumerate(templates):
            if not isinstance(t, dict):
                raise ValueError(f"meta['templates'][{p}] must be a dict")
            try:
                ds, k = int(t['state_dim']), int(t['param_dim'])
                has, n = bool(t['has_data']), int(t['n_support'])
                name = str(t['name'])
            except (KeyError, TypeError, ValueError, OverflowError) as exc:  # int(inf)
                raise ValueError(f"meta['templates'][{p}] needs name, state_dim, param_dim, "
                                 f'has_data, n_support ({exc})') from None
            if ds < 1 or k < 1 or n < 0 or (has and n < 1):
                raise ValueError(f"meta['templates'][{p}]: bad sizes ds={ds} k={k} n={n}")
            pre = f't{p}/'
            spec = TemplateSpec(name, ds, arr(pre + 'param_lower', (k,)),
                                arr(pre + 'param_upper', (k,)), arr(pre + 'init_mean', (k,)),
                                arr(pre + 'init_std', (k,)), arr(pre + 'state_scale', (ds,)))
            kscale = arr(pre + 'kernel_scale', (ds,))
            if np.any(kscale <= 0):
                raise ValueError(f'array {pre}kernel_scale must be positive')
            if not has:
                entries.append(TemplateModel(spec, kscale))
                continue
            sup = {'states': arr(pre + 'support_states', (n, ds)),
                   'params': arr(pre + 'support_params', (n, k)),
                   'q': arr(pre + 'q', (n,)), 'u': arr(pre + 'u', (n,)),
                   'u_exp': arr(pre + 'u_exp', (n,))}
            for key in ('u', 'u_exp'):
                if np.any(sup[key] < 0) or (weighting == 'optimized' and np.any(sup[key] > 1)):
                    raise ValueError(f'array {pre}{key} must lie in [0, 1] (>= 0 for tau)')
            z = sup['states'] / kscale
            if kernel == 'tree':
                tree = {key: arr(pre + 'tree/' + key, finite=False)
                        for key in ('node_counts', 'children_left', 'children_right',
                                    'feature', 'threshold')}
                ens = TreeEnsemble.from_arrays(tree, ds)
                if pre + 'tree/support_leaves' in arrays:
                    leaves = ens.from_local(arr(pre + 'tree/support_leaves', (n, ens.n_trees)),
                                            pre + 'tree/support_leaves')
                else:
                    leaves = ens.apply(z)
                kern = TreeKernel(ens, leaves, z)
            else:
                kern = GaussianKernel(settings['gauss_cutoff'],
                                      settings['max_neighbors']).fit(z)
            entries.append(TemplateModel(spec, kscale, sup, kern, settings['ridge'],
                                  settings['min_activation'], settings['interpolate']))
        return cls(entries, **settings)

    def save(self, path, **info) -> None:
        """Write the policy file (`write_policy_file`); ``info``: e.g. version, task."""
        meta, arrays = self.to_arrays()
        write_policy_file(path, meta, arrays, **info)

    @classmethod
    def load(cls, path) -> 'Policy':
        """Read a policy file (validated like :meth:`from_arrays`)."""
        meta, arrays, _ = read_policy_file(path)
        return cls.from_arrays(meta, arrays)


# -- the policy file: one .npz with the arrays and the meta JSON (key __meta__) -----------
def write_policy_file(path, meta: dict, arrays: dict[str, np.ndarray], **info) -> None:
    """Write a policy file (atomic: a crash never leaves half a file)."""
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + '.tmp')
    entries = {'__meta__': np.array(json.dumps({**meta, **{'_info': info}})), **arrays}
    # an .npz as np.savez_compressed writes it, at the fastest deflate level: half the time
    # of the default level for 10 % more bytes (the learner writes one every update)
    with zipfile.ZipFile(tmp, 'w', compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        for name, value in entries.items():
            with z.open(f'{name}.npy', 'w', force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)
    tmp.replace(path)


def read_policy_file(path, arrays: bool = True) -> tuple[dict, dict[str, np.ndarray], dict]:
    """(meta, arrays, info) of a policy file written by `write_policy_file`; ValueError if
    it is not one (missing, not a zip, truncated, bit-flipped, empty, meta not a dict).
    ``arrays=False``: meta and info only, with arrays {} (the arrays stay unread)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f'policy file {path} does not exist')
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data['__meta__']))
            entries = {k: data[k] for k in data.files if k != '__meta__' and arrays}
    # a damaged file raises whatever zipfile, zlib and numpy meet: BadZipFile, zlib.error,
    # EOFError, NotImplementedError (a flipped compression method), SyntaxError or
    # tokenize.TokenError (a flipped .npy header), ...; each means: not a policy file
    except Exception as error:  # noqa: BLE001
        raise ValueError(f'{path} is not a policy file written by the learner '
                         f'({type(error).__name__}: {error})') from None
    if not isinstance(meta, dict):
        raise ValueError(f'{path} is not a policy file written by the learner (its meta is a '
                         f'{type(meta).__name__}, not a dict)')
    info = meta.pop('_info', {})
    return meta, entries, info if isinstance(info, dict) else {}
