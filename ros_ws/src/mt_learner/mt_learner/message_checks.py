"""Why a Transition or EpisodeSummary message cannot be learned from (no rclpy).

The learner node refuses such a message with the reason, counts it and never stores it.
The checks read the message's fields only (mt_msgs/Transition, mt_msgs/EpisodeSummary, or
anything with the same attributes); '' means the message is usable.
"""
from __future__ import annotations

import numpy as np

__all__ = ['MAX_BATCH', 'episode_problem', 'transition_problem']

MAX_BATCH = 2 ** 31  #: batch ids at or above this are refused (the version would wrap)


def episode_problem(msg, specs, batches) -> str:
    """Why episode ``msg`` is refused ('' if it is not); ``specs``: the task's template specs
    (None before they arrived), ``batches``: the store's `BatchStatus` by batch id."""
    if msg.episodes_in_batch == 0:
        return 'episodes_in_batch is 0'
    if msg.num_transitions == 0:
        return 'an episode has at least one transition; this one announces none'
    if msg.batch_id >= MAX_BATCH:
        return f'batch id {msg.batch_id} is implausible (>= {MAX_BATCH})'
    announced = batches.get(msg.batch_id)
    if announced is not None and announced.expected_episodes not in (0,
                                                                    msg.episodes_in_batch):
        return (f'episodes_in_batch {msg.episodes_in_batch}, but batch {msg.batch_id} '
                f'announced {announced.expected_episodes}')
    if specs is not None and any(p >= len(specs) for p in msg.template_sequence):
        return f'template_sequence {list(msg.template_sequence)} names an unknown template'
    if not np.isfinite(msg.episode_return):
        return 'non-finite episode_return'
    return ''


def transition_problem(msg, specs) -> str:
    """Why transition ``msg`` is refused ('' if it is not), for the task's template specs."""
    if msg.batch_id >= MAX_BATCH:
        return f'batch id {msg.batch_id} is implausible (>= {MAX_BATCH})'
    if msg.template_id >= len(specs):
        return f'template_id {msg.template_id} but the task has {len(specs)} templates'
    if any(p >= len(specs) for p in msg.next_allowed):
        return f'next_allowed {list(msg.next_allowed)} names an unknown template'
    if not msg.terminal and not msg.diverged and not msg.next_allowed:
        return 'not terminal, yet no template is allowed next (an episode must go on)'
    spec = specs[msg.template_id]
    sizes = {'state': (len(msg.state), spec.state_dim),
             'params': (len(msg.params), spec.param_dim),
             'next_states': (len(msg.next_states),
                             sum(specs[k].state_dim for k in msg.next_allowed))}
    for name, (got, want) in sizes.items():
        if got != want:
            return f'{name} has {got} values, template {spec.name} needs {want}'
    values = np.concatenate([msg.state, msg.params, msg.next_states,
                             [msg.reward, msg.duration]])
    if not msg.diverged and not np.all(np.isfinite(values)):
        return 'non-finite values in a transition not marked diverged'
    if msg.duration < 0:
        return f'negative duration {msg.duration}'
    return ''
