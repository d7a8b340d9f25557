"""Is a learned policy usable by this task? The checks the executor runs before it acts.

A policy arrives as (meta, arrays) from a message (`mt_learner.policy_msg`) or a file
(`mt_learner.policy.read_policy_file`). It is
refused, with a reason, when it is for another task, has other templates, or cannot answer a
trial selection at every start condition (greedy and exploring) with allowed templates and
finite parameters of the right size. The caller keeps its previous policy then.
"""
from __future__ import annotations

import numpy as np

from mt_learner.policy import Policy, read_policy_file

from mt_executor.tasks.task import Task


def checked_policy(task: Task, meta: dict, arrays: dict, task_name: str) -> Policy:
    """The Policy of (meta, arrays) for ``task``; ValueError saying what is wrong."""
    if task_name != task.name:
        raise ValueError(f'it is for task {task_name!r}, this executor runs {task.name!r}')
    policy = Policy.from_arrays(meta, arrays)
    if policy.n_templates != task.num_templates:
        raise ValueError(f'it has {policy.n_templates} templates, {task.name} '
                         f'{"(flat) " if task.flat else ""}has '
                         f'{task.num_templates} ({", ".join(task.template_names)})')
    for p, (spec, tmpl) in enumerate(zip(policy.specs, task.templates)):
        if (spec.name, spec.state_dim, len(spec.param_lower)) != \
                (tmpl.name, tmpl.state_dim, tmpl.num_params):
            raise ValueError(f'template {p} is {spec.name} (state {spec.state_dim}, '
                             f'{len(spec.param_lower)} parameters), the task has '
                             f'{tmpl.name} (state {tmpl.state_dim}, {tmpl.num_params})')
    trial_selection(task, policy)
    return policy


def policy_from_file(task: Task, path) -> tuple[Policy, int]:
    """(policy, version) of a saved policy file, checked for ``task``; ValueError if not."""
    meta, arrays, info = read_policy_file(path)
    info = info if isinstance(info, dict) else {}
    policy = checked_policy(task, meta, arrays, info.get('task', task.name))
    return policy, int(info.get('version', 0))


def trial_selection(task: Task, policy) -> None:
    """Ask the policy once for every start condition, greedy and not; check the answers."""
    conds = list(task.conditions.values())
    b = 2 * len(conds)
    q = np.array([c.position for c in conds] * 2, dtype=float).reshape(b, -1)
    dq = np.array([c.velocity for c in conds] * 2, dtype=float).reshape(b, -1)
    states = task.template_states(q, dq, np.zeros_like(q))
    allowed = task.start_allowed(b)
    greedy = np.r_[np.ones(len(conds), bool), np.zeros(len(conds), bool)]
    try:
        templates, params = policy.select(states, allowed, greedy, np.random.default_rng(0))
    except Exception as error:  # noqa: BLE001 -- any failure means: unusable policy
        raise ValueError(f'a trial selection failed ({type(error).__name__}: {error})') \
            from None
    templates = np.asarray(templates)
    if templates.shape != (b,) or len(params) != b:
        raise ValueError('a trial selection returned the wrong number of choices')
    for i, p in enumerate(templates):
        if not (0 <= p < task.num_templates and allowed[i, p]):
            raise ValueError(f'a trial selection chose template {p}, not allowed at the start')
        theta = np.asarray(params[i], dtype=float)
        if theta.shape != (task.templates[p].num_params,) or not np.isfinite(theta).all():
            raise ValueError(f'a trial selection gave parameters {theta} for '
                             f'{task.templates[p].name}')
