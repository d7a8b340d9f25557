"""Hyper-parameters of the learner (paper sections 3-5), with the defaults and why.

Paper values (section 5): beta = 0.2, lambda = 0.025, eta = 1, eta_exp = 20 (25 for the 2-link
tasks), tree kernel M = 80, K = 20, n_min = 7 (8 for the 2-link tasks), flat LAWER tau = 4,
typical N_opt = 1000 and M_opt = 100.

Departures, for the time budget (50 learner updates of up to ~25,000 transitions in under
10 minutes on 2 cores, rollouts included):

* ``fqi_iterations = 3`` per update, ``n_opt = 100`` gradient steps per FQI iteration and
  ``m_opt = 150``: V(s_i) is re-estimated, and the trees refitted to it, once per update
  (at step 150 of 300; plus the initial fit on a cold start), and V is recomputed whenever
  the FQI targets change. Every update is warm-started from the previous policy (its V^q at
  the next states gives the first FQI targets, its u/u_exp seed the optimisation for the
  rows it already knew, its trees are the initial kernel), so across the 50 updates of a
  run value information travels 150 decisions and the optimisation runs 15,000 steps: more
  than the paper's N_opt = 1000, spread over the run instead of spent at once. Why so few
  per update: an Extra-Trees fit costs ~0.06 ms per sample (sklearn, M = 80) and a tree
  traversal ~0.02 ms per state, so refits and next-state queries, not gradient steps
  (~1 us per sample), decide the update time; see ``scripts/bench_learner.py``.
* K: sklearn's Extra-Trees evaluates one random cut-point per *feature* and at most
  ``n_features`` candidates per node, while the paper's K = 20 candidate splits exceed the
  2-5 state dimensions. By default K is mapped to ``max_features = min(K, ds)`` (every
  feature, one random cut-point each: Ernst et al.'s own default K = n). ``exact_k=True``
  reproduces K candidate splits exactly by showing the trees ceil(K/ds) copies of every
  feature (each copy gets its own random cut-point, so up to ceil(K/ds) cut-points per
  feature); it costs ~K/ds times more per fit.
* ``interpolate`` (off by default; on in the swingup1, swingup1_random and swingup2 task
  files; a departure from a plain LWR, see :mod:`mt_learner.lwr`): every local estimate is
  clipped to the range of the targets of its active neighbours. With the tree kernel a leaf
  in a sparsely visited region holds up to n_min - 1 samples however far apart, and Eq. 8
  leaves only ~eta = 1 of them active, so the local linear fit of V can extrapolate above
  every Q-value in the data, and the max of Eq. 4 carries that backwards; the clip makes it
  impossible (docs/learner.md).
* n_min is Ernst et al.'s minimum sample size for splitting a node (sklearn
  ``min_samples_split``): leaves hold fewer than n_min samples, the paper's "maximum number of
  samples per leaf".
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

__all__ = ['LearnerConfig', 'PARAMETER_FIELDS', 'SETTINGS', 'Setting', 'config_from_parameters']


@dataclass(frozen=True)
class Setting:
    """How one learner setting is declared as a ROS parameter and checked (bounds inclusive;
    ``above``: the lower bound itself is excluded; ``choices``: the allowed strings)."""

    description: str
    low: float | None = None
    high: float | None = None
    above: bool = False
    choices: tuple = ()


#: The settings a task file (its ``mt_learner`` section) or ``--set`` may change: the learner
#: node declares these, with the descriptions and ranges, and `LearnerConfig` checks them.
SETTINGS = {
    'kernel': Setting('state similarity: tree (adaptive Extra-Trees, section 4.1) or gauss '
                      '(Gaussian, bandwidth from the task state scale)', choices=('tree', 'gauss')),
    'weighting': Setting('goodness weights: optimized (Eq. 8, section 4.2) or tau (original '
                         'LAWER, u = exp(tau A))', choices=('optimized', 'tau')),
    'lam': Setting('lambda of Eq. 8: greediness against the summed-activation error', 0, 1e6),
    'eta': Setting('target summed activation of Eq. 8 for u (paper: 1)', 0, 1e6, above=True),
    'eta_exp': Setting('target summed activation for u_exp, the weights of the exploration '
                       'covariance (paper: 20; 25 for the 2-link tasks)', 0, 1e6, above=True),
    'n_opt': Setting('projected gradient steps on Eq. 8 per FQI iteration', 0, 10**6),
    'm_opt': Setting('V is re-estimated (and the trees refitted) every m_opt steps', 1, 10**6),
    'n_opt_exp': Setting('gradient steps for u_exp per update', 0, 10**6),
    'fqi_iterations': Setting('SMDP fitted Q-iterations (Eq. 4) per update', 1, 10**4),
    'n_trees': Setting('M: Extra-Trees of the tree kernel', 1, 10**4),
    'k_splits': Setting('K: candidate splits per tree node', 1, 10**4),
    'n_min': Setting('n_min: fewest samples a tree node needs to be split', 2, 10**6),
    'template_n_min': Setting('n_min per template id, overriding n_min where an entry is not 0 '
                              '([0]: n_min everywhere; [0, 100]: n_min for m0, 100 for m1)',
                              0, 10**6),
    'tree_threads': Setting('threads that grow and apply the Extra-Trees (any number gives the '
                            'same trees: only the time changes)', 1, 1024),
    'template_threads': Setting('threads that learn the templates side by side (any number '
                                'gives the same policy: only the time changes)', 1, 1024),
    'tree_target': Setting('what the Extra-Trees are fitted to: value (V, the paper) or target '
                           '(the FQI targets of the samples)', choices=('value', 'target')),
    'max_neighbors': Setting('Gaussian kernel: at most this many nearest neighbours per state, '
                             'ties kept (0: every one within the cutoff)', 0, 10**9),
    'ridge': Setting('ridge on the slope of every locally weighted regression, in scaled state '
                     'units', 0, 1e6),
    'interpolate': Setting('clip every local estimate to the range of its active neighbours'),
    'min_activation': Setting('below this summed activation sum_i w_i(s) u_i an estimate uses '
                              'the kernel weights alone', 0, 1e6),
    'softmax_temperature': Setting('template selection temperature, in units of the mean |Q|',
                                   0, 1e6, above=True),
    'tau': Setting('greediness of the original LAWER weights (flat baseline: 4)', 0, 1e3),
    'cov_floor': Setting('floor of the exploration standard deviation, a fraction of each '
                         'parameter range', 0, 1),
    'max_samples': Setting('keep at most this many most recent rows per template', 1, 10**9),
    'double_estimator': Setting('the max of Eq. 4 by a double estimator: V from each half of '
                                'a template\'s rows, one half picks the next template, the '
                                'other gives its value'),
    'independent_starts': Setting('S: the run begins S times from the initial distributions, '
                                  'start_batches batches each, and goes on from the best policy '
                                  'a start evaluated (1: one start, the paper)', 1, 1000),
    'start_batches': Setting('batches of each independent start before the choice (at least '
                             '2: a start\'s first batch runs the initial distributions)', 2,
                             10**6),
}
PARAMETER_FIELDS = tuple(SETTINGS)


def _check_setting(name: str, value, default, rule: Setting | None = None):
    """``value`` of setting ``name`` (of the type of ``default``), or ValueError saying why."""
    rule = rule or SETTINGS[name]
    if isinstance(default, bool):
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f'{name} must be true or false, got {value!r}')
        return bool(value)
    if isinstance(default, tuple):  # a list of integers in [low, high]
        if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
            raise ValueError(f'{name} must be a list of integers, got {value!r}')
        return tuple(_check_setting(f'{name}[{i}]', v, 0, rule) for i, v in enumerate(value))
    if isinstance(default, str):
        if value not in rule.choices:
            raise ValueError(f'{name} must be one of {", ".join(rule.choices)}, got {value!r}')
        return value
    if isinstance(default, int):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
            raise ValueError(f'{name} must be an integer, got {value!r}')
        value = int(value)
    elif isinstance(value, bool) or not isinstance(value, (int, float, np.number)) \
            or not np.isfinite(value):
        raise ValueError(f'{name} must be a finite number, got {value!r}')
    else:
        value = float(value)
    if value < rule.low or value > rule.high or (rule.above and value == rule.low):
        low = f'> {rule.low:g}' if rule.above else f'>= {rule.low:g}'
        raise ValueError(f'{name} must be {low} and <= {rule.high:g}, got {value!r}')
    return value


@dataclass(frozen=True)
class LearnerConfig:
    """All learner hyper-parameters; ``LearnerConfig.flat()`` gives the flat LAWER baseline.

    Attributes:
        kernel: ``'tree'`` (adaptive Extra-Trees kernel, section 4.1) or ``'gauss'``.
        beta: continuous-time discount [1/s] of Eq. 4 (paper: 0.2).
        lam: lambda of Eq. 8, trade-off greediness vs. summed-activation error (0.025).
        eta: target summed activation sum_j w_ij u_j of Eq. 8 for u (paper: 1).
        eta_exp: the same for u_exp, the weights of the exploration covariance (20; 25 for
            the 2-link tasks). With the tree kernel sum_j w_ij is the mean size of the
            leaves containing s_i (~n_min/2), so the paper's eta_exp >= n_min cannot be
            reached with u <= 1: u_exp is then ~1 except for clearly bad actions and Sigma
            is the spread of all neighbouring parameters, which narrows as the data
            concentrate around the learned means. A smaller eta_exp (between eta and
            ~n_min/2) makes the covariance use only the better neighbours.
        n_opt: projected gradient steps on Eq. 8 per FQI iteration (paper total: 1000).
        m_opt: V(s_i) is re-estimated (and the tree kernel refitted to it) every m_opt steps,
            counted over the whole update (paper: 100; here 150, see above).
        n_opt_exp: gradient steps for u_exp, once per update after the FQI loop.
        fqi_iterations: SMDP fitted Q-iterations (Eq. 4) per learner update.
        n_trees, k_splits, n_min, exact_k: tree kernel M, K, n_min (see module docstring).
        template_n_min: n_min per template id where an entry is not 0 (the others, and
            templates beyond the list, use n_min). Why: a template whose states lie on a line
            (balance2's m1 decides only right after the push, so its states differ by the push
            alone) gets leaves of n_min samples along that line, a few hundredths of a N s
            wide after 50 batches, and its mean there copies the best one or two samples; a
            larger n_min for it pools the neighbouring pushes (balance2_random: [0, 100]).
        gauss_bandwidth: None, or one entry per template: None or the diagonal of D
            (w = exp(-(s_i - s)^T D (s_i - s))). None uses D = diag(1/state_scale^2).
        gauss_cutoff: Gaussian weights below this are dropped (sparse kernel); the neighbour
            search uses the radius sqrt(-ln cutoff) in scaled units.
        max_neighbors: 0 (default: every neighbour within the cutoff radius) or at most this
            many nearest neighbours per state for the Gaussian kernel, ties with the last
            one included (flat LAWER: dense regions such as the balance point stay sparse).
        ridge: ridge on the local slope of every LWR, in scaled state units (z = s/scale):
            the local covariance of z gets ``ridge * I`` added (1.0; see :mod:`mt_learner.lwr`
            for why not smaller).
        min_activation: a local regression whose summed weight sum_i w_i(s) u_i is below this
            falls back (see :mod:`mt_learner.policy`). Why raise it: where every neighbour's
            u is near 0 (all of them bad), the u-weighted estimate comes from a few far rows
            that carry a little weight (swingup1: V^m5 right after m0 at -0.41, where m5 fails
            at -28), and one update's greedy policy picks that template.
        interpolate: True: every LWR prediction (V, Q and mu) is clipped to the
            range of the targets of the support samples that carry weight at the query
            (w_i(s) u_i > 0), i.e. the estimate interpolates between its neighbours as the
            paper describes ("V is calculated by interpolating between the Q-values of
            locally neighbored state action pairs"); False (default, see the module
            docstring for why it matters): the plain local linear fit, which can
            extrapolate (see :mod:`mt_learner.lwr`). Policies saved before this
            option existed load with False.
        softmax_temperature: template selection temperature in units of the mean |Q| of the
            data (the Z of Eq. 8); 0.05 makes a template 5% worse ~e^-1 as likely.
        weighting: ``'optimized'`` (section 4.2) or ``'tau'`` (original LAWER,
            u = exp(tau * normalised advantage)).
        tau: greediness of the original LAWER weights (paper's flat baseline: 4).
        max_samples: keep at most this many most recent rows per template.
        cov_floor: the exploration covariance gets (cov_floor * (upper - lower))^2 added on
            its diagonal so it stays positive definite with few neighbours.
        double_estimator: the max over the next templates in Eq. 4 by a double estimator
            (van Hasselt 2010; not in the paper): each template's V from its even and from its
            odd rows alone (the same u and kernel), one estimate picks the template, the other
            gives its value, and V(s') is the mean of the two ways. A single estimate's max
            picks whichever template it happens to overestimate (swingup1: the greedy plan
            switched to a longer pumping plan for one update now and then); on in swingup1's
            and swingup2's task files.
        tree_target: what the tree kernel's Extra-Trees are fitted to: ``'value'``, V(s_i)
            (paper section 4.1), or ``'target'``, the FQI targets Q~_i.
        independent_starts, start_batches: S starts of a run from the initial
            distributions, N batches each, then the run goes on from the best policy a
            start's greedy episodes ran (not in the paper; 1, the default: one start). They
            decide which batches an update learns from (:mod:`mt_learner.starts`);
            :func:`~mt_learner.learning.learn` itself does not read them.
    """

    kernel: str = 'tree'
    beta: float = 0.2
    lam: float = 0.025
    eta: float = 1.0
    eta_exp: float = 20.0
    n_opt: int = 100
    m_opt: int = 150
    n_opt_exp: int = 100
    fqi_iterations: int = 3
    n_trees: int = 80
    k_splits: int = 20
    n_min: int = 7
    template_n_min: tuple = (0,)  # a ROS integer array cannot be empty (it would be bytes)
    tree_threads: int = 2
    template_threads: int = 2
    exact_k: bool = False
    gauss_bandwidth: tuple | None = None
    gauss_cutoff: float = 1e-3
    max_neighbors: int = 0
    ridge: float = 1.0
    min_activation: float = 1e-2
    interpolate: bool = False
    softmax_temperature: float = 0.05
    weighting: str = 'optimized'
    tau: float = 4.0
    max_samples: int = 50_000
    cov_floor: float = 0.01
    double_estimator: bool = False
    tree_target: str = 'value'
    independent_starts: int = 1
    start_batches: int = 10

    def __post_init__(self):
        for name in SETTINGS:
            object.__setattr__(self, name, _check_setting(
                name, getattr(self, name), self.__dataclass_fields__[name].default))
        for name in ('beta', 'gauss_cutoff'):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be a finite number > 0, got {v!r}')
        if any(n == 1 for n in self.template_n_min):
            raise ValueError(f'template_n_min entries must be 0 (use n_min) or >= 2, got '
                             f'{list(self.template_n_min)}')
        if not self.min_activation >= 0:
            raise ValueError(f'min_activation must be >= 0, got {self.min_activation!r}')
        if not self.gauss_cutoff < 1:
            raise ValueError(f'gauss_cutoff must be in (0, 1), got {self.gauss_cutoff}')
        if self.gauss_bandwidth is not None:
            bw = []
            for p, d in enumerate(self.gauss_bandwidth):
                if d is None:
                    bw.append(None)
                    continue
                arr = np.asarray(d, dtype=float).reshape(-1)
                if arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
                    raise ValueError(f'gauss_bandwidth[{p}] must be the positive diagonal of D, '
                                     f'got {d!r}')
                bw.append(tuple(float(x) for x in arr))
            object.__setattr__(self, 'gauss_bandwidth', tuple(bw))

    @classmethod
    def flat(cls, **overrides) -> 'LearnerConfig':
        """The paper's flat LAWER baseline: tau = 4 weights, Gaussian kernel, one template
        whose parameters are the torques held for one 50 ms step.

        More FQI iterations per update (10) than for templates: value must travel over
        hundreds of 50 ms decisions, and an iteration costs no optimisation.
        """
        base = dict(kernel='gauss', weighting='tau', tau=4.0, fqi_iterations=10,
                    max_neighbors=100)
        base.update(overrides)
        return cls(**base)

    def replace(self, **changes) -> 'LearnerConfig':
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """JSON-able dict of all fields."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = [list(x) if x is not None else None for x in v] \
                if f.name == 'gauss_bandwidth' and v is not None else v
        return out

    def for_template(self, p: int) -> 'LearnerConfig':
        """The settings template ``p`` is learned with (its ``template_n_min`` entry)."""
        n_min = self.template_n_min[p] if p < len(self.template_n_min) else 0
        return self.replace(n_min=n_min) if n_min else self

    def bandwidth_scale(self, p: int, spec_scale: np.ndarray) -> np.ndarray:
        """Scale used for template p: 1/sqrt(D) if ``gauss_bandwidth`` sets D for p and the
        kernel is Gaussian, else the spec's ``state_scale``."""
        if self.kernel == 'gauss' and self.gauss_bandwidth is not None \
                and p < len(self.gauss_bandwidth) and self.gauss_bandwidth[p] is not None:
            d = np.asarray(self.gauss_bandwidth[p], dtype=float)
            if d.size != np.size(spec_scale):
                raise ValueError(f'gauss_bandwidth[{p}] has {d.size} entries but template {p} '
                                 f'has {np.size(spec_scale)} state dimensions')
            return 1.0 / np.sqrt(d)
        return np.asarray(spec_scale, dtype=float)


def config_from_parameters(values, flat: bool, beta: float) -> LearnerConfig:
    """The learner settings of a run: ``LearnerConfig.flat()`` or the defaults, with the task's
    discount ``beta`` and every :data:`PARAMETER_FIELDS` entry found in ``values`` applied.

    The learner node and in-process loops both build their settings here.
    """
    base = LearnerConfig.flat() if flat else LearnerConfig()
    return base.replace(beta=float(beta),
                        **{k: values[k] for k in PARAMETER_FIELDS if k in values})
