"""Why a Transition or EpisodeSummary, as a message or a logged record, cannot be learned
from (no rclpy).

The learner node refuses such a message with the reason, counts it and never stores it; a
record of the run folder's log (`mt_learner.run_store`, read back on --resume) that fails
the same checks is moved to data/rejected.jsonl. The checks read the fields only
(mt_msgs/Transition, mt_msgs/EpisodeSummary, or anything with the same attributes;
`as_message` wraps a logged record); '' means usable.

A transition not marked diverged is learned from, so everything in it must be what a robot
and the executor can produce, checked against the template specs:

* sizes: state, params and next_states as the templates of template_id and next_allowed
  need; ids within the task's templates, no template twice in next_allowed;
* finite values within bounds: |s / state_scale| <= `MAX_SCALED` for the state and each
  next state, parameters within one range of their bounds (the executor records a draw at
  most that far off, `mt_executor.rollout`), |reward| <= `MAX_MAGNITUDE` and
  0 <= duration <= `MAX_MAGNITUDE`.

An episode's template_sequence, params_offsets and params must fit together and the
templates' parameter counts, and its parameters lie within one range of their bounds.

A diverged transition is never learned from; it needs only its sizes and ids (its batch
must still complete).
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

__all__ = ['MAX_BATCH', 'MAX_MAGNITUDE', 'MAX_SCALED', 'as_message', 'episode_problem',
           'transition_problem']

MAX_BATCH = 2 ** 31  #: ids (batch, episode, ...) at or above this are refused (wrap-around)
#: [state scales] the largest |s / state_scale| of a state learned from. The kernels and
#: local regressions work on z = s / state_scale and square it; at 1e9 rad/s a state made
#: the regressions singular, while every physical state is far below 1e6 scales: angles
#: are wrapped (|q| <= pi), joints faster than the task's divergence_velocity (100 rad/s,
#: some 170 scales) end as diverged, torques stay within their limits.
MAX_SCALED = 1e6
#: the largest |reward| [-] and duration [s] learned from: any larger is a broken record
#: (the paper's templates earn a few units in a few seconds)
MAX_MAGNITUDE = 1e9


def as_message(record: dict) -> SimpleNamespace:
    """A logged record (a dict of the message's fields) as the checks read it."""
    return SimpleNamespace(**record)


def _id_problem(msg, names) -> str:
    """Why an id of ``msg`` is refused: a logged record may hold any int, a message only
    uint32, whose top half would wrap the policy version."""
    for name in names:
        value = getattr(msg, name)
        if value < 0 or value >= MAX_BATCH:
            return f'{name} {value} is implausible (not in [0, {MAX_BATCH}))'
    return ''


def episode_problem(msg, specs, batches) -> str:
    """Why episode ``msg`` is refused ('' if it is not); ``specs``: the task's template specs
    (None before they arrived), ``batches``: the store's `BatchStatus` by batch id."""
    if msg.episodes_in_batch <= 0:
        return f'episodes_in_batch is {msg.episodes_in_batch}'
    if msg.num_transitions <= 0:
        return 'an episode has at least one transition; this one announces none'
    problem = _id_problem(msg, ('batch_id', 'episode_id', 'env_index', 'policy_version'))
    if problem:
        return problem
    announced = batches.get(msg.batch_id)
    if announced is not None and announced.expected_episodes not in (0,
                                                                    msg.episodes_in_batch):
        return (f'episodes_in_batch {msg.episodes_in_batch}, but batch {msg.batch_id} '
                f'announced {announced.expected_episodes}')
    if specs is not None:
        problem = _layout_problem(msg, specs)
        if problem:
            return problem
    if not abs(msg.episode_return) <= MAX_MAGNITUDE:
        return f'episode_return {msg.episode_return} is not finite or beyond {MAX_MAGNITUDE:g}'
    if not 0 <= msg.duration <= MAX_MAGNITUDE:
        return f'duration {msg.duration} s is not in [0, {MAX_MAGNITUDE:g}]'
    return ''


def _layout_problem(msg, specs) -> str:
    """Why an episode's template_sequence, params_offsets and params do not fit together
    and the templates' parameter counts ('' if they do)."""
    sequence = list(msg.template_sequence)
    if any(not 0 <= p < len(specs) for p in sequence):
        return f'template_sequence {sequence} names an unknown template'
    offsets = np.cumsum([0] + [specs[p].param_dim for p in sequence]).tolist()
    if list(msg.params_offsets) != offsets[:-1]:
        return (f'params_offsets {list(msg.params_offsets)} do not fit template_sequence '
                f'{sequence}: its templates\' parameters start at {offsets[:-1]}')
    if len(msg.params) != offsets[-1]:
        return (f'params has {len(msg.params)} values, template_sequence {sequence} needs '
                f'{offsets[-1]}')
    if not sequence:
        return ''
    try:  # a logged record's ints may be beyond any float
        params = np.asarray(msg.params, dtype=float)
    except OverflowError:
        return 'params: a value beyond the range of a float'
    lower = np.concatenate([specs[p].param_lower for p in sequence])
    upper = np.concatenate([specs[p].param_upper for p in sequence])
    span = upper - lower
    bad = ~((params >= lower - span) & (params <= upper + span))  # NaN fails it too
    if bad.any():
        i = int(np.argmax(bad))
        name = specs[sequence[int(np.searchsorted(offsets, i, side='right')) - 1]].name
        return (f'params[{i}] = {params[i]:g} is outside [{lower[i] - span[i]:g}, '
                f'{upper[i] + span[i]:g}] (one range beyond the bounds of {name})')
    return ''


def transition_problem(msg, specs) -> str:
    """Why transition ``msg`` is refused ('' if it is not), for the task's template specs."""
    problem = _id_problem(msg, ('batch_id', 'episode_id', 'env_index', 'decision_index',
                                'policy_version'))
    if problem:
        return problem
    if not 0 <= msg.template_id < len(specs):
        return f'template_id {msg.template_id} but the task has {len(specs)} templates'
    nxt = list(msg.next_allowed)
    if any(not 0 <= p < len(specs) for p in nxt):
        return f'next_allowed {nxt} names an unknown template'
    if len(set(nxt)) != len(nxt):
        return f'next_allowed {nxt} names a template twice'
    if not msg.terminal and not msg.diverged and not nxt:
        return 'not terminal, yet no template is allowed next (an episode must go on)'
    spec = specs[msg.template_id]
    sizes = {'state': (len(msg.state), spec.state_dim),
             'params': (len(msg.params), spec.param_dim),
             'next_states': (len(msg.next_states), sum(specs[k].state_dim for k in nxt))}
    for name, (got, want) in sizes.items():
        if got != want:
            return f'{name} has {got} values, template {spec.name} needs {want}'
    if msg.duration < 0:
        return f'negative duration {msg.duration}'
    if msg.diverged:
        return ''  # never learned from
    return _value_problem(msg, spec, [specs[k] for k in nxt])


def _value_problem(msg, spec, next_specs) -> str:
    """Why the values of a transition to learn from are refused ('' if they are not): one
    comparison with the bounds of every value (NaN fails it too)."""
    try:  # a logged record's ints may be beyond any float
        values = np.concatenate([np.asarray(msg.state, dtype=float),
                                 np.asarray(msg.params, dtype=float),
                                 np.asarray(msg.next_states, dtype=float),
                                 np.array([msg.reward, msg.duration], dtype=float)])
    except OverflowError:
        return 'a value beyond the range of a float'
    span = spec.param_upper - spec.param_lower
    state = [MAX_SCALED * s.state_scale for s in [spec] + next_specs]
    high = np.concatenate([state[0], spec.param_upper + span, *state[1:],
                           [MAX_MAGNITUDE, MAX_MAGNITUDE]])
    low = np.concatenate([-state[0], spec.param_lower - span, *(-s for s in state[1:]),
                          [-MAX_MAGNITUDE, 0.0]])
    bad = ~((values >= low) & (values <= high))
    if not bad.any():
        return ''
    i = int(np.argmax(bad))
    names = ['state'] * spec.state_dim + ['params'] * spec.param_dim + \
        ['next_states'] * (values.size - 2 - spec.state_dim - spec.param_dim) + \
        ['reward', 'duration']
    where = names[i] + ('' if i >= values.size - 2 else f'[{i - names.index(names[i])}]')
    if not np.isfinite(values[i]):
        return f'non-finite {where} ({values[i]}) in a transition not marked diverged'
    why = (f'{MAX_SCALED:g} state scales: not a physical state' if 'state' in names[i] else
           f'one range beyond the bounds of {spec.name}' if names[i] == 'params' else
           'a broken record')
    return f'{where} = {values[i]:g} is outside [{low[i]:g}, {high[i]:g}] ({why})'
