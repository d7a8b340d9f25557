"""Open-loop template plans: a fixed template sequence with one parameter vector per episode.

The peer method of the comparisons (`scripts/cma_peer.py`): episodic black-box search, such
as CMA-ES, over the parameters of fixed sequences of the same templates, for example
m0 m3 m4 m5 on the swing-ups (`allowed_sequences` lists those a task allows). A plan is the concatenation of the sequence's parameter
vectors (`PlanSpace`); `SequencePolicy` plays one plan per environment of a `BatchRollout`,
so a whole population is one batch on the same rollout and simulator cores as the learner's.
Unlike a learned policy, the plan does not look at the state: the same plan from another
start state is the same torques in time.
"""
from __future__ import annotations

import numpy as np

from mt_executor.tasks.task import Task


class PlanSpace:
    """The parameter space of the template ``sequence`` (ids or names) of ``task``.

    Checked against the task's ordering rules at each step (with ``elapsed`` 0): a sequence
    the task does not allow raises ValueError naming the step and what is allowed there.
    """

    def __init__(self, task: Task, sequence):
        names = [t.name for t in task.templates]
        ids = []
        for item in sequence:
            if isinstance(item, str) and item in names:
                ids.append(names.index(item))
            elif not isinstance(item, str) and 0 <= int(item) < len(names):
                ids.append(int(item))
            else:
                raise ValueError(f'unknown template {item!r}; {task.name} has {names}')
        if not ids:
            raise ValueError('a plan needs at least one template')
        allowed = task.start_allowed(1)[0]
        for k, p in enumerate(ids):
            if not allowed[p]:
                ok = [names[i] for i in np.flatnonzero(allowed)]
                raise ValueError(f'{" ".join(names[i] for i in ids)}: {names[p]} may not be '
                                 f'template {k + 1} of a {task.name} episode; allowed there: '
                                 f'{", ".join(ok) or "none (the episode has ended)"}')
            allowed = task.allowed_after(np.array([p]), np.array([k]), np.array([0.0]))[0]
        if allowed.any():
            raise ValueError(f'{" ".join(names[i] for i in ids)} does not end an episode of '
                             f'{task.name}: it ends with a non-terminal template; it could '
                             f'go on with {", ".join(names[i] for i in np.flatnonzero(allowed))}')
        self.task = task
        self.sequence = ids
        self.names = [names[i] for i in ids]
        templates = [task.templates[p] for p in ids]
        self.sizes = [t.num_params for t in templates]
        self.lower = np.concatenate([t.lower for t in templates])
        self.upper = np.concatenate([t.upper for t in templates])
        #: the templates' initial Gaussians, where the learner's exploration starts too
        self.init_mean = np.concatenate([t.init_mean for t in templates])
        self.init_std = np.concatenate([t.init_std for t in templates])
        self.param_names = [f'{t.name}.{n}' for t in templates for n in t.param_names]

    @property
    def dimension(self) -> int:
        return int(self.lower.size)

    def split(self, plan) -> list[np.ndarray]:
        """The per-template parameter vectors of one plan (clipped to the bounds)."""
        plan = np.asarray(plan, dtype=float).reshape(-1)
        if plan.size != self.dimension:
            raise ValueError(f'a plan of {" ".join(self.names)} has {self.dimension} '
                             f'parameters, got {plan.size}')
        return np.split(np.clip(plan, self.lower, self.upper), np.cumsum(self.sizes)[:-1])


def allowed_sequences(task: Task, max_length: int) -> list[list[int]]:
    """Every template sequence of at most ``max_length`` templates that ``task``'s ordering
    allows and that ends an episode (``elapsed`` 0 at each step, as in `PlanSpace`), shortest
    first: the sequences a search without a hint has to choose from."""
    found = []

    def extend(sequence, allowed):
        if not allowed.any():
            found.append(sequence)
        elif len(sequence) < max_length:
            for p in np.flatnonzero(allowed):
                extend(sequence + [int(p)], task.allowed_after(
                    np.array([p]), np.array([len(sequence)]), np.array([0.0]))[0])
    extend([], task.start_allowed(1)[0])
    return sorted(found, key=len)


def swapped_plans(space: PlanSpace, plan, other) -> list[tuple[str, np.ndarray]]:
    """Where ``plan`` loses against ``other`` (two plans of ``space``), template by template.

    Returns (label, plan) pairs: ``plan`` itself ('start'); for each template t, ``plan``
    with t's parameters from ``other`` ('only t'), and ``other`` with t's from ``plan``
    ('all but t'); then ``other`` ('all'). 'only t' shows what fixing t alone gains, 'all
    but t' what keeping t alone costs; templates that only pay together (a peak's two halves)
    show in the second.
    """
    mine, theirs = space.split(plan), space.split(other)

    def with_one(base, donor, k):
        parts = list(base)
        parts[k] = donor[k]
        return np.concatenate(parts)
    out = [('start', np.concatenate(mine))]
    for k, name in enumerate(space.names):
        out += [(f'only {name}', with_one(mine, theirs, k)),
                (f'all but {name}', with_one(theirs, mine, k))]
    return out + [('all', np.concatenate(theirs))]


class SequencePolicy:
    """Plays plan e of ``plans`` (B, dimension) in environment e of a `BatchRollout`.

    ``per_environment`` tells the rollout to pass the deciding environments' indices.
    """

    per_environment = True
    version = 0

    def __init__(self, space: PlanSpace, plans):
        plans = np.atleast_2d(np.asarray(plans, dtype=float))
        self.space = space
        self._steps = [space.split(p) for p in plans]
        self._decisions = np.zeros(len(plans), dtype=np.int64)

    def select(self, states_by_template: dict, allowed: np.ndarray, greedy: np.ndarray,
               rng: np.random.Generator, envs: np.ndarray):
        envs = np.asarray(envs, dtype=np.int64)
        if envs.size and envs.max() >= len(self._steps):
            raise ValueError(f'environment {int(envs.max())} has no plan '
                             f'({len(self._steps)} plans)')
        k = np.minimum(self._decisions[envs], len(self.space.sequence) - 1)
        self._decisions[envs] += 1
        templates = np.array([self.space.sequence[i] for i in k], dtype=np.int64)
        return templates, [self._steps[e][i] for e, i in zip(envs, k)]
