"""The batch protocol of a run, without ROS: which batch comes next, what it waits for and
how it is seeded.

A run collects batches ``first_batch .. max_batches - 1`` (each: L exploration episodes plus
one greedy episode per start condition), then one greedy-only evaluation batch, then stops;
``max_batches < 0`` never stops. Batch k runs with policy version k (the learner's update
after batch k - 1) and waits for it, the evaluation with version ``max_batches``, unless it
replays a saved policy or ``wait_for_policy`` is off. With ``policy_lag`` 1 (an option, not
the paper) batch k runs with version k - 1, so the executor collects batch k while the
learner learns from batch k - 1; the evaluation still waits for the final version. Batch k
draws its exploration from the stream (seed, k) (`rollout.batch_rng`), so a resumed run
continues the same random sequence.
"""
from __future__ import annotations

from mt_executor.rollout import BatchRollout, batch_rng
from mt_executor.tasks.task import Task


class BatchSchedule:
    """Where a run is in its sequence of batches (``batch_id``, ``evaluating``, ``done``)."""

    def __init__(self, first_batch: int, max_batches: int, replay: bool = False,
                 wait_for_policy: bool = True, policy_lag: int = 0):
        self.batch_id = int(first_batch)
        self.max_batches = int(max_batches)
        self.replay = bool(replay)
        self.wait_for_policy = bool(wait_for_policy)
        self.policy_lag = int(policy_lag)
        if self.policy_lag < 0:
            raise ValueError(f'policy_lag must be >= 0, got {policy_lag}')
        self.evaluating = False
        self.done = False

    def policy_version(self) -> int | None:
        """The policy version the current batch runs with (None: whatever is newest)."""
        if self.replay or not self.wait_for_policy:
            return None
        if self.evaluating:
            return self.max_batches
        return max(0, self.batch_id - self.policy_lag)

    def needed_version(self) -> int | None:
        """The policy version the next batch waits for (None: do not wait; version 0, the
        initial distributions, is always at hand)."""
        version = self.policy_version()
        return version if version else None

    def next(self) -> None:
        """After the last collected batch the evaluation comes, after it the end."""
        if 0 <= self.max_batches <= self.batch_id:
            if self.evaluating:
                self.done = True
            self.evaluating = True

    def finished_batch(self) -> None:
        """The current batch is done: count it (the evaluation batch is not counted)."""
        if not self.evaluating:
            self.batch_id += 1
        self.next()

    def rollout(self, task: Task, policy, policy_version: int, seed: int,
                control_period: float | None = None) -> BatchRollout:
        """The current batch's episodes: greedy only when evaluating or replaying."""
        greedy_only = self.replay or self.evaluating
        return BatchRollout(
            task, policy, task.evaluation_specs() if greedy_only else task.episode_specs(),
            batch_rng(seed, self.batch_id, self.evaluating), batch_id=self.batch_id,
            first_episode_id=self.batch_id * task.batch_size(), policy_version=policy_version,
            control_period=control_period)


def simulator_mismatch(task: Task, num_envs: int, num_joints: int, replay: bool) -> str:
    """Why a simulator of ``num_envs`` environments of ``num_joints`` joints cannot run this
    task's batches ('' if it can)."""
    need = len(task.evaluation_specs()) if replay else task.num_envs()
    if num_joints != task.num_joints or num_envs < need:
        return (f'the simulator runs {num_envs} env(s) of {num_joints} joint(s); {task.name} '
                f'needs {task.num_joints} joint(s) and at least {need} envs (set num_envs = '
                f'{task.num_envs()} for episodes = {task.episodes})')
    return ''
