"""The learner's input: one SMDP data set H^p and one description per motion template.

Paper section 3.1 / 4: every template m_p keeps its own data set
H^p = {<s_i, theta_i, r_i, d_i, s'_i>}, with s_i in the template's own state space. The
executor produces these rows (one per executed template); the learner node collects them and
passes them to :func:`mt_learner.learning.learn`.

Conventions (the executor's rows follow them; docs/architecture.md, "Data flow"):

* ``states`` are whatever the task defines as template p's state (for the paper's
  swing-up: joint angles [rad] and velocities [rad/s], plus the last torque u_t [N m] for the
  descending-peak templates). The learner treats every dimension as Euclidean: it neither
  wraps nor embeds angles (see "Angle handling" in :mod:`mt_learner.learning`).
* ``rewards`` are already discounted inside the template,
  r_i = integral_0^{d_i} exp(-beta t) r(t) dt, and ``durations`` d_i [s] give the discount
  exp(-beta d_i) of the continuation (Eq. 4).
* ``next_allowed[i, q]`` is A(sigma_{k+1}) as a mask; a terminal row allows nothing.
  ``next_states[q][i]`` is the state after row i expressed in template q's state space; it
  is read only where ``next_allowed[i, q]`` holds (other rows may hold anything).
* Rows are in arrival order (oldest first); ``LearnerConfig.max_samples`` keeps the most
  recent ones (:func:`keep_recent`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ['TemplateData', 'TemplateSpec', 'validate_datasets', 'keep_recent']


@dataclass(frozen=True)
class TemplateSpec:
    """What the learner and the policy must know about motion template m_p.

    Attributes:
        name: human-readable name, e.g. ``"m3"``.
        state_dim: ds_p, dimension of the template's state.
        param_lower, param_upper: (k_p,) bounds of theta_p; samples are clipped to them.
        init_mean, init_std: (k_p,) the task's hand-set initial Gaussian over theta_p. The
            policy falls back to it where it has no data (no sample of the template yet, or
            no neighbour of a query state; see :mod:`mt_learner.policy`).
        state_scale: (ds_p,) positive per-dimension scale. Kernels and local regressions
            work on z = s / state_scale. For the Gaussian kernel this *is* the bandwidth:
            w_i(s) = exp(-|z_i - z|^2), i.e. D = diag(1 / state_scale^2) (the paper's
            D = diag(30, 3) is state_scale = (0.183, 0.577)), unless
            ``LearnerConfig.gauss_bandwidth`` overrides D. The tree kernel is invariant to
            the scale (axis-aligned splits); there it only sets the units of the LWR ridge.
    """

    name: str
    state_dim: int
    param_lower: np.ndarray
    param_upper: np.ndarray
    init_mean: np.ndarray
    init_std: np.ndarray
    state_scale: np.ndarray

    def __post_init__(self):
        if not isinstance(self.state_dim, (int, np.integer)) or self.state_dim < 1:
            raise ValueError(f'TemplateSpec {self.name!r}: state_dim must be a positive int, '
                             f'got {self.state_dim!r}')
        object.__setattr__(self, 'state_dim', int(self.state_dim))
        arrays = {}
        for key in ('param_lower', 'param_upper', 'init_mean', 'init_std', 'state_scale'):
            value = np.array(getattr(self, key), dtype=float).reshape(-1)
            if not np.all(np.isfinite(value)):
                raise ValueError(f'TemplateSpec {self.name!r}: {key} must be finite, got {value}')
            value.setflags(write=False)
            arrays[key] = value
            object.__setattr__(self, key, value)
        k = arrays['param_lower'].size
        if k < 1:
            raise ValueError(f'TemplateSpec {self.name!r}: give at least one parameter bound')
        for key in ('param_upper', 'init_mean', 'init_std'):
            if arrays[key].size != k:
                raise ValueError(f'TemplateSpec {self.name!r}: {key} has {arrays[key].size} '
                                 f'entries but param_lower has {k}; give one per parameter')
        if np.any(arrays['param_upper'] < arrays['param_lower']):
            raise ValueError(f'TemplateSpec {self.name!r}: param_upper < param_lower somewhere; '
                             'swap the bounds')
        if np.any(arrays['init_std'] < 0):
            raise ValueError(f'TemplateSpec {self.name!r}: init_std must be >= 0')
        if arrays['state_scale'].size != self.state_dim or np.any(arrays['state_scale'] <= 0):
            raise ValueError(f'TemplateSpec {self.name!r}: state_scale must hold state_dim='
                             f'{self.state_dim} positive values, got {arrays["state_scale"]}')

    @property
    def param_dim(self) -> int:
        """k_p, the number of parameters theta_p."""
        return int(self.param_lower.size)


@dataclass
class TemplateData:
    """H^p: the transitions of motion template m_p (N rows, arrival order).

    Attributes:
        states: (N, ds_p) template p's state s_i at the decision.
        params: (N, k_p) parameters theta_i used.
        rewards: (N,) r_i = integral over the template of exp(-beta t) r(t) dt.
        durations: (N,) d_i [s], how long the template ran.
        terminal: (N,) bool, absorbing: no continuation value.
        next_allowed: (N, P) bool, A(sigma_{k+1}) (all False where terminal).
        next_states: q -> (N, ds_q), the next state in template q's state space, for every q
            that some row allows.
    """

    states: np.ndarray
    params: np.ndarray
    rewards: np.ndarray
    durations: np.ndarray
    terminal: np.ndarray
    next_allowed: np.ndarray
    next_states: dict[int, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(np.shape(self.states)[0])

    @classmethod
    def empty(cls, spec: TemplateSpec, n_templates: int) -> 'TemplateData':
        """A data set with no rows (a template that was never executed)."""
        return cls(np.zeros((0, spec.state_dim)), np.zeros((0, spec.param_dim)), np.zeros(0),
                   np.zeros(0), np.zeros(0, bool), np.zeros((0, n_templates), bool), {})

    def rows(self, index) -> 'TemplateData':
        """The rows selected by ``index`` (a slice, index array or bool mask)."""
        return TemplateData(self.states[index], self.params[index], self.rewards[index],
                            self.durations[index], self.terminal[index],
                            self.next_allowed[index],
                            {q: v[index] for q, v in self.next_states.items()})

    def tail(self, n: int) -> 'TemplateData':
        """The most recent ``n`` rows (all rows if there are fewer)."""
        if len(self) <= n:
            return self
        return self.rows(slice(len(self) - n, None))


def keep_recent(datasets, n: int) -> list[TemplateData]:
    """The most recent ``n`` rows of every data set."""
    return [d.tail(n) for d in datasets]


def _as_float(name, value, shape):
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f'{name} has shape {arr.shape}, expected {shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} holds non-finite values; drop diverged transitions before '
                         'learning')
    return arr


def validate_datasets(datasets, specs) -> list[TemplateData]:
    """Check H^p against the specs and return clean float/bool copies.

    Raises:
        ValueError: on any inconsistency, saying which template and field.
    """
    specs = list(specs)
    datasets = list(datasets)
    if not specs:
        raise ValueError('give at least one TemplateSpec')
    for p, spec in enumerate(specs):
        if not isinstance(spec, TemplateSpec):
            raise ValueError(f'specs[{p}] is {type(spec).__name__}, expected TemplateSpec')
    n_t = len(specs)
    if len(datasets) != n_t:
        raise ValueError(f'got {len(datasets)} data sets for {n_t} templates; pass one '
                         'TemplateData per template (TemplateData.empty(...) for unused ones)')
    out = []
    for p, (data, spec) in enumerate(zip(datasets, specs)):
        where = f'datasets[{p}] ({spec.name})'
        if not isinstance(data, TemplateData):
            raise ValueError(f'{where} is {type(data).__name__}, expected TemplateData')
        states = np.asarray(data.states, dtype=float)
        if states.ndim != 2:
            raise ValueError(f'{where}.states must be 2-D (N, {spec.state_dim}), got shape '
                             f'{states.shape}')
        n = states.shape[0]
        states = _as_float(f'{where}.states', states, (n, spec.state_dim))
        params = _as_float(f'{where}.params', data.params, (n, spec.param_dim))
        rewards = _as_float(f'{where}.rewards', data.rewards, (n,))
        durations = _as_float(f'{where}.durations', data.durations, (n,))
        if np.any(durations < 0):
            raise ValueError(f'{where}.durations must be >= 0 [s]')
        terminal = np.asarray(data.terminal)
        allowed = np.asarray(data.next_allowed)
        if terminal.shape != (n,) or terminal.dtype != bool:
            raise ValueError(f'{where}.terminal must be a bool array of shape ({n},), got '
                             f'{terminal.dtype} {terminal.shape}')
        if allowed.shape != (n, n_t) or allowed.dtype != bool:
            raise ValueError(f'{where}.next_allowed must be a bool array of shape ({n}, {n_t}), '
                             f'got {allowed.dtype} {allowed.shape}')
        allowed = allowed & ~terminal[:, None]
        live = ~terminal & ~allowed.any(axis=1)
        if np.any(live):
            raise ValueError(f'{where}: rows {np.nonzero(live)[0][:5].tolist()} are not terminal '
                             'but allow no next template; mark them terminal or allow one')
        if not isinstance(data.next_states, dict):
            raise ValueError(f'{where}.next_states must be a dict q -> (N, ds_q) array')
        next_states = {}
        for q in range(n_t):
            if not allowed[:, q].any():
                continue
            if q not in data.next_states:
                raise ValueError(f'{where}: rows allow template {q} ({specs[q].name}) but '
                                 f'next_states has no entry {q}')
            nxt = np.array(data.next_states[q], dtype=float)
            if nxt.shape != (n, specs[q].state_dim):
                raise ValueError(f'{where}.next_states[{q}] has shape {nxt.shape}, expected '
                                 f'({n}, {specs[q].state_dim}) (template {specs[q].name} state)')
            if not np.all(np.isfinite(nxt[allowed[:, q]])):
                raise ValueError(f'{where}.next_states[{q}] is non-finite in rows that allow '
                                 f'template {q}; drop diverged transitions before learning')
            nxt[~allowed[:, q]] = 0.0   # never read; keep the arrays finite
            next_states[q] = nxt
        out.append(TemplateData(states, params, rewards, durations, terminal.copy(),
                                allowed, next_states))
    return out

