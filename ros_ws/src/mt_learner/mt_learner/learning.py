"""One learner update: data sets H^p -> a new :class:`~mt_learner.policy.Policy`.

``learn(datasets, specs, config, seed, previous)`` runs SMDP fitted Q-iteration (Eq. 4,
:mod:`mt_learner.fqi`) with one (optimized) LAWER estimate per template
(:mod:`mt_learner.lawer`), then the exploration weights u_exp, and packs everything the
executor needs into a policy. The flat LAWER baseline is the same call with one template
whose parameters are the torques held for one 50 ms step and ``LearnerConfig.flat()``.

Choices the paper leaves open, and where they are made (each module explains why):

* Q(s_i, a_i) of the data points: the FQI target itself (:mod:`mt_learner.lawer`).
* Normalisation of the advantage for tau-LAWER: local w-weighted standardisation
  (:mod:`mt_learner.weights`).
* LWR regularisation: ridge on the local slope, relative to the summed weight, in scaled
  state units (:mod:`mt_learner.lwr`); optionally predictions bounded by the active
  neighbours' targets (``LearnerConfig.interpolate``, off by default, see
  :mod:`mt_learner.config`).
* The tree kernel's V in the first iteration: the first FQI targets on a cold start, the
  previous policy's trees on a warm start (:mod:`mt_learner.lawer`). Its K and n_min map
  onto sklearn as described in :mod:`mt_learner.config`.
* FQI iterations, N_opt, M_opt per update and the warm start that makes few of them
  enough (:mod:`mt_learner.config`, :mod:`mt_learner.fqi`).
* Unexplored templates and the soft-max temperature (:mod:`mt_learner.policy`).
* State scaling: z = s / state_scale before every kernel and regression; the Gaussian
  bandwidth is D = diag(1/state_scale^2) unless ``gauss_bandwidth`` is set
  (:mod:`mt_learner.data`).
* Angle handling: none in the learner. States are treated as Euclidean vectors exactly as
  the task defines them; the task (executor) decides whether angles are wrapped (our tasks:
  0 = upright, wrapped to (-pi, pi], continuous around the goal where precision matters) or
  embedded. A learner-side wrap would be wrong for tasks whose state spaces mix angles with
  other quantities the learner cannot tell apart.
* Low activation: kernel-only weights, then the nearest support state / initial Gaussian
  (:mod:`mt_learner.lawer`, :mod:`mt_learner.policy`).
* Data set size: the most recent ``max_samples`` rows of each template are used (recent
  rows come from the current, better policy; old exploration is the first thing to lose);
  with the default 50,000 the motion-template tasks never reach the cap.
* Warm start: the first FQI targets are Eq. 4 with the previous policy's V at the next
  states, so FQI continues across updates where it stopped; rows the previous policy knew
  (matched exactly by state and parameters) start from its u and u_exp, new rows from the
  cold initialisation; the previous trees (on the new support) are the first kernel. Next
  states equal to a support state of the previous trees (the state of the following
  decision) reuse its leaves, so only the other ones are traversed. ``previous`` must come
  from the same task (same templates and sizes).
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .config import LearnerConfig
from .data import TemplateData, TemplateSpec, keep_recent, validate_datasets
from .fqi import NextStateQueries, dataset_targets, fitted_q_iteration
from .kernels.tree import TreeKernel
from .lawer import TemplateLAWER
from .policy import Policy, TemplateModel

__all__ = ['learn', 'TemplateData', 'TemplateSpec', 'LearnerConfig', 'Policy']


def _row_keys(states, params):
    rows = np.ascontiguousarray(np.concatenate([states, params], axis=1), dtype=np.float64)
    return rows.view(np.dtype((np.void, 8 * rows.shape[1]))).ravel().tolist()


def _check_previous(previous, specs):
    if not isinstance(previous, Policy):
        raise ValueError(f'previous must be a Policy or None, got {type(previous).__name__}')
    if previous.n_templates != len(specs):
        raise ValueError(f'previous policy has {previous.n_templates} templates, the task '
                         f'{len(specs)}; pass previous=None for a different task')
    for p, (a, b) in enumerate(zip(previous.specs, specs)):
        if a.state_dim != b.state_dim or a.param_dim != b.param_dim:
            raise ValueError(f'template {p}: previous policy has state/param dims '
                             f'{a.state_dim}/{a.param_dim}, the task {b.state_dim}/'
                             f'{b.param_dim}; pass previous=None')


def _warm_start(previous, datasets, scales, config, map_fn=map):
    """Per template: warm u, u_exp (NaN for rows the previous policy did not know) and the
    previous trees on the new support; plus the first FQI targets, Eq. 4 with the previous
    policy's V at every next state."""
    def warm_one(p):
        d, w = datasets[p], {}
        sup = previous.support(p)
        n = len(d)
        if sup is not None and n:
            lookup = {k: i for i, k in enumerate(_row_keys(sup['states'], sup['params']))}
            idx = np.fromiter((lookup.get(k, -1) for k in _row_keys(d.states, d.params)),
                              dtype=np.int64, count=n)
            hit = idx >= 0
            for key in ('u', 'u_exp'):
                w[key] = np.where(hit, sup[key][np.maximum(idx, 0)], np.nan)
            kern = previous._entries[p].kernel
            same_scale = np.array_equal(previous._entries[p].kernel_scale, scales[p])
            if config.kernel == 'tree' and isinstance(kern, TreeKernel) and same_scale:
                w['kernel'] = TreeKernel.from_support(kern.ensemble, d.states / scales[p],
                                                      known=kern)
        return w

    warm = list(map_fn(warm_one, range(len(datasets))))
    has = previous.has_data
    fns = [(lambda q, s: previous.values(q, s)) if has[q] and len(datasets[q]) else None
           for q in range(len(datasets))]
    vnext = NextStateQueries(datasets).max_over_templates(fns, previous.value_unexplored,
                                                           map_fn)
    return warm, dataset_targets(datasets, vnext, config.beta)


def learn(datasets: list[TemplateData], specs: list[TemplateSpec], config: LearnerConfig,
          seed: int, previous: Policy | None = None, progress=None) -> Policy:
    """One learner update.

    Args:
        datasets: one :class:`TemplateData` per template (empty ones allowed).
        specs: one :class:`TemplateSpec` per template.
        config: hyper-parameters.
        seed: int seed; the same inputs and seed give an identical policy.
        previous: the last policy of this run, for the warm start (None: a cold start).
        progress: optional callable, called with a dict (``stage``, ``iteration``,
            ``iterations``, ``elapsed_s``) after every FQI iteration and at the end.

    Returns:
        The new policy; ``policy.info`` records sizes and work done,
        ``policy.update_seconds`` the wall time of this call.
    """
    t0 = time.perf_counter()
    if not isinstance(config, LearnerConfig):
        raise ValueError(f'config must be a LearnerConfig, got {type(config).__name__}')
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f'seed must be a non-negative int, got {seed!r}')
    specs = list(specs)
    datasets = keep_recent(validate_datasets(datasets, specs), config.max_samples)
    n_t = len(specs)
    if config.gauss_bandwidth is not None and len(config.gauss_bandwidth) != n_t:
        raise ValueError(f'gauss_bandwidth has {len(config.gauss_bandwidth)} entries for '
                         f'{n_t} templates; give one (or None) per template')
    scales = [config.bandwidth_scale(p, s.state_scale) for p, s in enumerate(specs)]
    rng = np.random.default_rng(int(seed))
    seeds = rng.integers(2 ** 31 - 1, size=n_t)
    models = [TemplateLAWER(config.for_template(p), int(seeds[p])) if len(d) else None
              for p, d in enumerate(datasets)]

    # Templates are learned side by side on threads: the sparse products and the trees
    # release the GIL, and each template has its own random state, so the policy is the
    # same for any number of threads.
    with ThreadPoolExecutor(config.template_threads) as pool:
        map_fn = map if config.template_threads == 1 else pool.map
        warm = initial = None
        if previous is not None:
            _check_previous(previous, specs)
            warm, initial = _warm_start(previous, datasets, scales, config, map_fn)
        iterations = config.fqi_iterations
        models, targets = fitted_q_iteration(datasets, scales, models, config.beta,
                                             iterations, initial, warm, progress, map_fn)
        list(map_fn(lambda m: m.fit_exploration(), [m for m in models if m is not None]))
    entries = []
    for p, (d, spec, model) in enumerate(zip(datasets, specs, models)):
        if model is None:
            entries.append(TemplateModel(spec, scales[p]))
            continue
        support = {'states': d.states.copy(), 'params': d.params.copy(),
                   'q': targets[p].copy(), 'u': model.u_.copy(), 'u_exp': model.u_exp_.copy()}
        entries.append(TemplateModel(spec, scales[p], support, model.kernel_, config.ridge,
                              config.min_activation, config.interpolate))
    live = [t for t, m in zip(targets, models) if m is not None]
    value_unexplored = max(float(t.max()) for t in live) if live else 0.0
    value_scale = float(np.mean(np.abs(np.concatenate(live)))) if live else 0.0
    temperature = config.softmax_temperature * (value_scale if value_scale > 0 else 1.0)
    seconds = time.perf_counter() - t0
    info = {'seed': int(seed), 'warm_start': warm is not None,
            'n_support': [len(d) for d in datasets],
            'kernel_fits': [0 if m is None else m.n_kernel_fits_ for m in models],
            'gradient_steps': [0 if m is None else m.n_gradient_steps_ for m in models],
            'fqi_iterations': iterations, 'config': config.to_dict()}
    policy = Policy.from_config(entries, config, temperature, value_unexplored, info)
    policy.update_seconds = seconds  # wall time; not serialised (same seed -> same arrays)
    if progress is not None:
        progress({'stage': 'done', 'iteration': iterations, 'iterations': iterations,
                  'elapsed_s': seconds})
    return policy
