"""The executor's records and batches as mt_msgs messages (no rclpy node needed).

`smdp.TransitionRecord` -> mt_msgs/Transition and `smdp.EpisodeRecord` -> mt_msgs/EpisodeSummary,
as the executor node publishes them (and `mt_run/pure_loop.py` logs them); float64[] fields
travel as ``array.array`` so that no element is converted on its own.
"""
from __future__ import annotations

from mt_msgs.msg import EpisodeSummary, Transition
from mt_ros.arrays import as_array, doubles  # noqa: F401  (re-exported for the executor)


def transition_to_msg(t) -> Transition:
    return Transition(
        batch_id=t.batch_id, episode_id=t.episode_id, env_index=t.env_index,
        decision_index=t.decision_index, policy_version=t.policy_version,
        template_id=t.template_id, greedy=t.greedy, state=doubles(t.state),
        params=doubles(t.params), reward=float(t.reward), duration=float(t.duration),
        start_time=float(t.start_time), next_position=doubles(t.next_position),
        next_velocity=doubles(t.next_velocity), next_last_effort=doubles(t.next_last_effort),
        next_allowed=list(t.next_allowed),
        next_states=doubles(t.next_states), terminal=t.terminal, truncated=t.truncated,
        fallen=t.fallen, diverged=t.diverged)


def episode_to_msg(e) -> EpisodeSummary:
    params, offsets = e.params_flat
    return EpisodeSummary(
        batch_id=e.batch_id, episodes_in_batch=e.episodes_in_batch, episode_id=e.episode_id,
        env_index=e.env_index, policy_version=e.policy_version, greedy=e.greedy,
        condition=e.condition, episode_return=float(e.episode_return),
        duration=float(e.duration), template_sequence=[int(p) for p in e.template_sequence],
        params=doubles(params), params_offsets=[int(o) for o in offsets],
        num_transitions=e.num_transitions, fallen=e.fallen, diverged=e.diverged)
