"""SMDP fitted Q-iteration over several motion templates (paper sections 3.1 and 4).

For every row i of every data set H^p (Eq. 4):

    Q~(i) = r_i + exp(-beta d_i) V(s'_i),   V(sigma) = max_{q in A(sigma)} V^q(s'^q_i),

where s'^q_i is the next state in template q's own state space and A(sigma) the templates
allowed next. Terminal rows are absorbing: Q~(i) = r_i. Each V^q comes from the template's
LAWER estimate (:class:`mt_learner.lawer.TemplateLAWER`).

Templates without data take no part in the max. A live row whose allowed templates all lack
data gets the "unexplored value": the largest FQI target of the previous iteration over all
templates (optimism: an untried template is assumed as good as the best decision seen, so
it is tried soon), or the previous policy's unexplored value in the first iteration.

Number of iterations: ``LearnerConfig.fqi_iterations`` (3) per learner update. On a warm
start the first targets use the previous policy's V (r + exp(-beta d) V_prev(s')), so
values keep propagating across updates (3 more decisions per update) instead of being
recomputed from zero every time. A cold start begins with V = 0 (Q~ = r, the one-template
return).
"""
from __future__ import annotations

import time

import numpy as np

__all__ = ['smdp_targets', 'dataset_targets', 'NextStateQueries', 'fitted_q_iteration']


def smdp_targets(rewards, durations, terminal, next_values, beta) -> np.ndarray:
    """Eq. 4: r_i + exp(-beta d_i) V(s'_i), with V(s'_i) := 0 for terminal rows."""
    rewards = np.asarray(rewards, dtype=float)
    cont = np.exp(-beta * np.asarray(durations, dtype=float)) * np.asarray(next_values, float)
    return rewards + np.where(np.asarray(terminal, bool), 0.0, cont)


def dataset_targets(datasets, next_values, beta) -> list:
    """Eq. 4 for every data set; ``next_values[p]`` is V(s'_i) of H^p's rows."""
    return [smdp_targets(d.rewards, d.durations, d.terminal, v, beta)
            for d, v in zip(datasets, next_values)]


class NextStateQueries:
    """The next states of all data sets grouped by the template q they are allowed into.

    ``self.rows[q][p]`` are the rows of H^p that allow q and ``self.states[q]`` their next
    states in q's space (raw, concatenated over p), so each V^q is evaluated once per
    iteration on one batch.
    """

    def __init__(self, datasets):
        n_t = len(datasets)
        self.n_templates = n_t
        self.sizes = [len(d) for d in datasets]
        self.terminal = [np.asarray(d.terminal, bool) for d in datasets]
        self.rows = {}
        self.states = {}
        for q in range(n_t):
            rows = [np.nonzero(d.next_allowed[:, q])[0] for d in datasets]
            if sum(r.size for r in rows) == 0:
                continue
            self.rows[q] = rows
            self.states[q] = np.concatenate([d.next_states[q][r] for d, r in
                                             zip(datasets, rows) if r.size], axis=0)

    def max_over_templates(self, value_fns, unexplored: float, map_fn=map) -> list[np.ndarray]:
        """V(sigma'_i) for every row: max over allowed q with a value function.

        ``value_fns[q]`` is None (no data) or a callable (q, raw states) -> values (n,), or
        two independent estimates (2, n) (the double estimator, van Hasselt 2010: each
        estimate picks the template, the other one gives its value, V is the mean of the
        two); ``map_fn`` evaluates them (a thread pool's ``map`` evaluates several templates
        at once). Terminal rows get 0.
        """
        best = [np.full((2, n), -np.inf) for n in self.sizes]   # the picking estimates
        given = [np.full((2, n), np.nan) for n in self.sizes]   # the other at the pick
        live = [q for q in self.rows if value_fns[q] is not None]
        values = map_fn(lambda q: np.atleast_2d(np.asarray(value_fns[q](q, self.states[q]),
                                                           dtype=float)), live)
        for q, v in zip(live, values):
            rows = self.rows[q]
            start = 0
            for p, r in enumerate(rows):
                if r.size:
                    pick = v[:, start:start + r.size]
                    better = pick > best[p][:, r]
                    best[p][:, r] = np.where(better, pick, best[p][:, r])
                    given[p][:, r] = np.where(better, pick[::-1], given[p][:, r])
                    start += r.size
        out = []
        for p in range(len(best)):
            v = given[p].mean(axis=0)
            v[np.isinf(best[p][0])] = unexplored
            v[self.terminal[p]] = 0.0
            out.append(v)
        return out


def fitted_q_iteration(datasets, scales, models, beta, n_iterations, initial_targets=None,
                       warm=None, progress=None, map_fn=map):
    """Run ``n_iterations`` of Eq. 4 with one :class:`TemplateLAWER` per template.

    Args:
        datasets: validated :class:`~mt_learner.data.TemplateData` list.
        scales: per-template state scales (z = s / scale).
        models: per template an unfitted ``TemplateLAWER`` (None for templates without data).
        beta: discount rate [1/s].
        initial_targets: optional per-template (N_p,) targets of the first iteration (warm
            start, see :mod:`mt_learner.learning`); default Eq. 4 with V = 0, i.e. r_i.
        warm: optional per-template dict with ``kernel``, ``u``, ``u_exp`` for ``fit``.
        progress: optional callable receiving a dict after every iteration.
        map_fn: how the templates' estimates are advanced and evaluated, each template
            alone: ``map`` one after the other, a thread pool's ``map`` several at once
            (each template has its own random state, so the result is the same).

    Returns:
        (models, targets): fitted models and the last targets per template.
    """
    queries = NextStateQueries(datasets)
    z_support = [np.asarray(d.states, float) / s for d, s in zip(datasets, scales)]
    z_next = {q: queries.states[q] / scales[q] for q in queries.states}

    def value_fn(q, _states):
        return models[q].predict_values(z_next[q], cache_key=('next', q),
                                        halves=models[q].config.double_estimator)

    fns = [value_fn if m is not None else None for m in models]
    targets = [None] * len(datasets)
    t0 = time.perf_counter()
    warm = warm or [None] * len(models)

    def advance(p, k):
        if k == 0:
            w = warm[p] or {}
            models[p].fit(z_support[p], targets[p], kernel=w.get('kernel'),
                          u_init=w.get('u'), u_exp_init=w.get('u_exp'))
        else:
            models[p].update(targets[p])

    live = [p for p, m in enumerate(models) if m is not None]
    for k in range(int(n_iterations)):
        if k == 0:
            vnext = [np.zeros(len(d)) for d in datasets]
        else:
            unexplored = max((float(np.max(targets[p])) for p in live if targets[p].size),
                             default=0.0)
            vnext = queries.max_over_templates(fns, unexplored, map_fn)
        if k == 0 and initial_targets is not None:
            targets = [np.asarray(t, dtype=float) for t in initial_targets]
        else:
            targets = dataset_targets(datasets, vnext, beta)
        targets = [np.zeros(0) if m is None else t for m, t in zip(models, targets)]
        list(map_fn(lambda p: advance(p, k), live))
        if progress is not None:
            progress({'stage': 'fqi', 'iteration': k + 1, 'iterations': int(n_iterations),
                      'elapsed_s': time.perf_counter() - t0})
    return models, targets
