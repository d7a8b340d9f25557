"""The executor's batch cycle: which batch runs, with which policy, and where it is (no rclpy).

Phases: ``startup`` (until the simulator answers and, with ``wait_for_policy``, a learner
listens) -> ``waiting`` (for the policy version the batch needs) -> ``resetting`` (the
batch's initial states and pushes asked for; a refused or lost reset is asked again after
`RESET_RETRY`) -> ``running`` (every state of the expected step answered with torques) ->
the next batch's ``waiting`` ... -> ``done`` after the evaluation batch, or on a failure.

Batches (`mt_executor.schedule`): batch k runs L exploration episodes and one greedy
episode per start condition; with ``wait_for_policy`` it waits for policy version k, at most
``policy_timeout`` seconds, then continues with the newest policy it has (logged);
``policy_lag`` 1 runs batch k with version k - 1, so collecting and learning overlap. After
the last batch one evaluation batch writes ``greedy_rollout*.csv`` and ``evaluation.json``
to ``rollout_dir``; its records are not published (not training data). Every batch's
greedy episodes also (over)write ``greedy_rollout*.csv``.

Policies: each arriving one is validated (`mt_executor.policy_check`); a bad one is
rejected with a log line saying why and the previous policy stays in use. A batch uses the
newest valid policy at its start (before any: the task's initial distributions, version 0).

The executor node feeds the cycle the clock, the simulator's states and reset answers, and
the policies, and gives it its ways out (`Ports`); the cycle logs through the node's logger.
"""
from __future__ import annotations

import math
import pathlib
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from mt_executor.evaluation import evaluation_record, write_evaluation
from mt_executor.messages import as_array
from mt_executor.policy_check import checked_policy
from mt_executor.rollout import BatchRollout, write_rollouts
from mt_executor.schedule import BatchSchedule, simulator_mismatch

RESET_RETRY = 1.0  #: [s] wait before asking again after a refused or lost reset


@dataclass
class Ports:
    """What the cycle asks of the node."""

    simulator_ready: Callable[[], bool]   #: the reset service is there
    learner_listens: Callable[[], bool]   #: a learner subscribes to the records
    send_reset: Callable                  #: (env_ids, `ResetRequest`) -> None
    publish_effort: Callable              #: (state message, torques (E, n)) -> None
    publish_records: Callable             #: (transitions, episodes) -> None
    stop: Callable                        #: (0 or the reason) -> None, once


def state_problem(msg, num_envs: int, num_joints: int) -> str:
    """Why StateBatch ``msg`` cannot be answered for a batch of ``num_envs`` environments of
    ``num_joints`` joints ('' if it can): its sizes. Its values may be anything: a
    non-finite state ends its episode as diverged (`mt_executor.rollout`)."""
    E, n = msg.num_envs, msg.num_joints
    sizes = [as_array(values).size for values in (msg.position, msg.velocity, msg.effort)]
    if n != num_joints or E < num_envs or any(size != E * n for size in sizes) \
            or len(msg.fallen) != E:
        return (f'{E} envs x {n} joints with {sizes[0]}/{sizes[1]}/{sizes[2]} values and '
                f'{len(msg.fallen)} fallen flags; need >= {num_envs} envs x {num_joints}')
    return ''


class BatchCycle:
    """The cycle of one executor (module docstring). ``counts``/``seconds``: the node's
    diagnostics; ``waiting_note``: the log line while the simulator is missing."""

    def __init__(self, task, schedule: BatchSchedule, policy, policy_version: int, *,
                 seed: int, wait_for_policy: bool, policy_timeout: float, replay: bool,
                 rollout_dir: str, log, counts, seconds, ports: Ports, waiting_note: str):
        self.task, self.schedule, self.seed = task, schedule, seed
        self.wait_for_policy, self.policy_timeout = wait_for_policy, policy_timeout
        self.replay, self.rollout_dir = replay, rollout_dir
        self.log, self.counts, self.seconds, self.ports = log, counts, seconds, ports
        self.waiting_note = waiting_note
        self.policy, self.policy_version = policy, policy_version  # the newest policy
        # the versions a later batch may still run with (more than one with a policy_lag)
        self._held = {policy_version: policy}
        self.rejected_policies: list[str] = []
        self.batch_log: list[dict] = []
        self.evaluation: dict | None = None  # the final greedy evaluation, once written
        self.rollout: BatchRollout | None = None
        self.phase = 'startup'  # startup | waiting | resetting | running | done
        self._expected_step: int | None = None
        self._last_state = None
        self._sim_envs = 0
        self._control_period = task.control_period
        self._wait_since = self._startup_since = self._startup_log = time.monotonic()
        self._retry_at = 0.0
        self._batch_started = 0.0

    # ------------------------------------------------------------------ policies
    def offer_policy(self, version: int, task_name: str, decode) -> None:
        """Policy ``version`` for ``task_name`` arrived; ``decode()`` gives its (meta,
        arrays) or raises ValueError."""
        if version <= self.policy_version:
            if version < self.policy_version:
                self.log.info(f'ignored policy version {version}: version '
                              f'{self.policy_version} is already in use')
            return
        try:
            meta, arrays = decode()
            policy = checked_policy(self.task, meta, arrays, task_name)
        except ValueError as error:
            reason = f'version {version}: {error}'
            self.rejected_policies.append(reason)
            self.counts['rejected_policy'] += 1
            self.log.error(f'rejected policy {reason}; keeping version {self.policy_version} '
                           f'[{len(self.rejected_policies)} rejected so far]')
            return
        self.policy, self.policy_version = policy, int(version)
        self._held[self.policy_version] = policy
        self.counts['policy'] += 1
        self.log.info(f'policy version {version} accepted'
                      f'{"; used from the next batch" if self.phase == "running" else ""}')

    # ------------------------------------------------------------------ batch sequencing
    def on_timer(self) -> None:
        now = time.monotonic()
        if self.phase == 'startup':
            self._check_startup(now)
        elif self.phase == 'waiting':
            need = self.schedule.needed_version()
            if need is None or self.policy_version >= need:
                self._start_batch()
            elif now - self._wait_since > self.policy_timeout:
                self.log.warning(f'no policy of version >= {need} within '
                                 f'{self.policy_timeout:g} s; continuing with version '
                                 f'{self.policy_version}')
                self._start_batch()
        elif self.phase == 'resetting' and self._retry_at and now >= self._retry_at:
            self._retry_at = 0.0
            self._send_reset()

    def _check_startup(self, now: float) -> None:
        msg = self._last_state
        if msg is None or not self.ports.simulator_ready():
            if now - self._startup_log > 10.0:
                self._startup_log = now
                self.log.info(self.waiting_note)
            return
        mismatch = simulator_mismatch(self.task, msg.num_envs, msg.num_joints, self.replay)
        if mismatch:
            self.fail(mismatch)
            return
        if self._sim_envs == 0 and not math.isclose(msg.control_period,
                                                    self.task.control_period, rel_tol=1e-9):
            self.log.warning(f'the simulator steps {msg.control_period * 1e3:g} ms, the task '
                             f'expects {self.task.control_period * 1e3:g} ms; using the '
                             'simulator\'s period')
        self._control_period = float(msg.control_period)
        self._sim_envs = int(msg.num_envs)
        if self.wait_for_policy and not self.replay and not self.ports.learner_listens():
            if now - self._startup_since <= self.policy_timeout:
                return  # transitions sent before the learner is matched would be lost
            self.log.warning('no learner subscribes to the transitions; running anyway')
        self._wait_since = now
        self.schedule.next()
        self._next_batch()

    def _next_batch(self) -> None:
        """Wait for the next batch's policy, or stop after the evaluation."""
        if self.schedule.done:
            self.phase = 'done'
            self.log.info('evaluation done; stopping')
            self.ports.stop(0)
            return
        self.phase = 'waiting'
        self._wait_since = time.monotonic()
        need = self.schedule.needed_version()
        if need is not None and self.policy_version < need:
            self.log.info(f'waiting for policy version {need} (have {self.policy_version})')
        self.on_timer()

    def _start_batch(self) -> None:
        version = self.schedule.policy_version()
        if version not in self._held:  # replaying, not waiting, or the wait timed out
            version = self.policy_version
        self._held = {v: p for v, p in self._held.items() if v >= version}  # never needed again
        self.rollout = self.schedule.rollout(self.task, self._held[version], version,
                                             self.seed, self._control_period)
        self._batch_started = time.monotonic()
        self.phase = 'resetting'
        self._send_reset()

    def _send_reset(self) -> None:
        B = self.rollout.num_envs
        self._expected_step = None
        self.ports.send_reset([] if B == self._sim_envs else list(range(B)),
                              self.rollout.reset_request())

    def on_reset_result(self, step: int | None, why: str | None) -> None:
        """The simulator's answer to the reset: the step of the state it publishes next,
        or why it refused (or the call was lost)."""
        if self.phase != 'resetting':
            return
        if why is not None:
            self.log.error(f'reset refused: {why}; retrying in {RESET_RETRY:g} s')
            self._retry_at = time.monotonic() + RESET_RETRY
            return
        self._expected_step = int(step)
        self.phase = 'running'
        last = self._last_state
        if last is not None and last.step == self._expected_step:
            self._answer(last)  # the state came before the response

    # ------------------------------------------------------------------ lockstep
    def on_state(self, msg) -> None:
        """A StateBatch (or anything with its fields) from the simulator."""
        self._last_state = msg
        if self.phase == 'running' and msg.step == self._expected_step:
            self._answer(msg)

    def _answer(self, msg) -> None:
        rollout = self.rollout
        B, n, E = rollout.num_envs, self.task.num_joints, msg.num_envs
        problem = state_problem(msg, B, n)
        if problem:
            self.counts['malformed_state'] += 1
            self.log.error(f'ignored malformed StateBatch (step {msg.step}): {problem} '
                           f'[{self.counts["malformed_state"]} so far]',
                           throttle_duration_sec=1.0)
            return
        pos, vel, eff = as_array(msg.position), as_array(msg.velocity), as_array(msg.effort)
        self._expected_step = None  # answered; a repeat of this step is ignored
        self.counts['state'] += 1
        started = time.perf_counter()
        # the batch's envs come first (act copies and reshapes them)
        u = rollout.act(pos[:B * n], vel[:B * n], msg.fallen[:B], eff[:B * n])
        self.seconds['templates'] += time.perf_counter() - started
        self._publish_records()
        if rollout.done:
            self._finish_batch()
            return
        if E > B:  # the simulator's extra envs get zero torque
            u = np.concatenate((u, np.zeros((E - B, n))))
        self._expected_step = msg.step + 1
        self.ports.publish_effort(msg, u)

    def _publish_records(self) -> None:
        # evaluation data is not training data
        if self.schedule.evaluating or not self.rollout.has_records:
            return
        self.ports.publish_records(self.rollout.pop_transitions(), self.rollout.pop_episodes())

    def _finish_batch(self) -> None:
        rollout = self.rollout
        episodes = rollout.pop_episodes() if self.schedule.evaluating else None
        trajectories = rollout.pop_trajectories()
        if self.rollout_dir:
            folder = pathlib.Path(self.rollout_dir)
            folder.mkdir(parents=True, exist_ok=True)
            write_rollouts(folder, self.task, trajectories)
        wall = time.monotonic() - self._batch_started
        batch_id = self.schedule.batch_id
        self.batch_log.append({'batch_id': batch_id, 'evaluation': self.schedule.evaluating,
                               'policy_version': rollout.policy_version,
                               'ticks': rollout.ticks, 'wall_s': round(wall, 3),
                               'policy_errors': rollout.policy_errors})
        if rollout.policy_errors:
            self.log.warning(f'batch {batch_id}: {rollout.policy_errors} invalid policy '
                             'choices replaced by the initial distributions')
        if self.schedule.evaluating:
            self._write_evaluation(episodes, trajectories)
        else:
            self.log.info(f'batch {batch_id} done: {rollout.num_envs} episodes with policy '
                          f'version {rollout.policy_version}, {rollout.ticks} ticks in '
                          f'{wall:.1f} s')
        self.schedule.finished_batch()
        self._next_batch()

    def _write_evaluation(self, episodes, trajectories) -> None:
        """evaluation.json (`mt_executor.evaluation`) of the final greedy batch."""
        version = self.rollout.policy_version
        evaluation = evaluation_record(self.task, version, episodes,
                                       self.rollout.pop_transitions(), trajectories)
        self.evaluation = evaluation
        self.log.info(f'evaluation with policy version {version}: ' + ', '.join(
            f'{c} {v["return"]:.3f}' for c, v in evaluation['conditions'].items()))
        if self.rollout_dir:
            write_evaluation(self.rollout_dir, evaluation)

    def fail(self, why: str) -> None:
        self.phase = 'done'
        self.log.error(why)
        self.ports.stop(why)
