"""The template-executor node ``mt_executor``: motion-template batches in lockstep with a robot.

An adapter: messages <-> the pure modules `rollout.BatchRollout` (the ticks of a batch),
`schedule.BatchSchedule` (which batch, which policy version it waits for, its seed),
`policy_check` and `evaluation`. Interfaces (names in `mt_ros.topics`, as they resolve
without a namespace; under ``/NS/`` in namespace NS):

- client ``/mt/reset_envs`` (mt_msgs/ResetEnvs): at each batch start, the batch's initial
  states and pushes (the simulator answers with the step of the state it publishes next);
- subscribes ``/mt/state_batch`` (mt_msgs/StateBatch) and answers the state of the
  expected step with ``/mt/effort_batch`` (mt_msgs/EffortBatch, same step); other steps
  (repeats, stale ones) are ignored;
- subscribes ``/mt/policy`` (mt_msgs/Policy, reliable, transient local, depth 1): each
  message is validated (task name, JSON, arrays, template names and sizes, and a trial
  selection at the start states); a bad one is rejected with a log line saying why and
  the previous policy stays in use. A batch uses the newest valid policy at its start
  (before any: the task's initial distributions, version 0);
- publishes ``/mt/transitions`` (mt_msgs/Transition, reliable, depth 10000) for every
  executed template, diverged ones marked, and ``/mt/episodes`` (mt_msgs/EpisodeSummary,
  reliable) for every episode, and once, latched, ``/mt/templates`` (mt_msgs/TaskTemplates:
  what the template ids mean, for the learner).

Batches (`mt_executor.schedule`): batch k runs L exploration episodes and one greedy
episode per start condition; with ``wait_for_policy`` it waits for policy version k, at most
``policy_timeout`` seconds, then continues with the newest policy it has (logged);
``policy_lag`` 1 runs batch k with version k - 1 instead, so collecting and learning overlap
(`mt_executor.schedule`; run_graph.py --overlap). After the
last batch one evaluation batch writes ``greedy_rollout*.csv`` and ``evaluation.json`` to
``rollout_dir``; it is not published (not training data). Every batch's greedy episodes also
(over)write ``greedy_rollout*.csv``. With ``max_batches`` < 0 it never stops.
``policy_file``: replay a saved policy (greedy episodes only, /mt/policy ignored, no
waiting); with max_batches = 0 only the evaluation.

Parameters are declared once (read-only): ``task``, ``seed``, ``max_batches``,
``first_batch``, ``wait_for_policy``, ``policy_lag``, ``policy_timeout``, ``policy_file``,
``rollout_dir``
and every task parameter (`mt_executor.tasks.task_parameters`, e.g. ``episodes`` = L,
``c2``, ``torque_limit``). The simulator may have more environments than a batch needs;
the extra ones get zero torque and are not reset.
"""
from __future__ import annotations

import math
import pathlib
import sys
import time

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.task import Future

from mt_msgs.msg import (EffortBatch, EpisodeSummary, Policy as PolicyMsg, StateBatch,
                         TaskTemplates, Transition)
from mt_msgs.srv import ResetEnvs

from mt_learner import policy_msg, spec_msg
from mt_ros import topics
from mt_ros.diagnostics import Diagnostics
from mt_ros.spin import run_node

from mt_executor.evaluation import evaluation_record, write_evaluation
from mt_executor.messages import as_array, doubles, episode_to_msg, transition_to_msg
from mt_executor.policy_check import checked_policy, policy_from_file
from mt_executor.rollout import BatchRollout, InitialPolicy, write_rollouts
from mt_executor.schedule import BatchSchedule, simulator_mismatch
from mt_executor.tasks import make_task, parameter_table, task_parameters

NODE_NAME = 'mt_executor'
RESET_RETRY = 1.0  #: [s] wait before asking again after a refused or lost reset


def _descriptor(text: str, lower=None, upper=None, kind=None) -> ParameterDescriptor:
    d = ParameterDescriptor(description=text, read_only=True)
    if kind is float and lower is not None and upper is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(lower),
                                                     to_value=float(upper), step=0.0)]
    if kind is int and lower is not None and upper is not None:
        d.integer_range = [IntegerRange(from_value=int(lower), to_value=int(upper), step=1)]
    return d


def declare_task(node: Node, task_name: str):
    """Declare every parameter of task ``task_name`` on ``node`` (read-only, with its
    description and range) and build the task from their values; ValueError if refused."""
    try:
        table = {p.name: p for p in parameter_table(task_name)}
        defaults = task_parameters(task_name)
    except ValueError as error:
        raise ValueError(f"parameter 'task': {error}") from None
    values = {}
    for name, default in defaults.items():
        p = table[name]
        kind = float if isinstance(default, float) else (
            int if isinstance(default, int) and not isinstance(default, bool) else None)
        values[name] = node.declare_parameter(name, default, _descriptor(
            p.description, p.lower, p.upper, kind)).value
    try:
        return make_task(task_name, **values)
    except ValueError as error:
        raise ValueError(f'task parameters refused: {error}') from None


class ExecutorNode(Node):
    """The executor node; ``**kwargs`` go to ``Node`` (tests pass context=,
    parameter_overrides=). Construction raises ValueError for bad parameters.

    For tests and tools: ``task``, ``batch_id``, ``policy_version``, ``rejected_policies``
    (list of reasons), ``finished`` (a Future done when the executor stopped on its own;
    its result is 0, or an error message), ``batch_log`` (one dict per finished batch).
    """

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declare_parameters()
        log = self.get_logger()
        self.finished = Future()
        self.rejected_policies: list[str] = []
        self.diagnostics = Diagnostics(self, ('malformed_state', 'rejected_policy'),
                                       lambda: f'{self._phase}, batch {self.batch_id}')
        self.batch_log: list[dict] = []
        self.evaluation: dict | None = None  # the final greedy evaluation, once written
        self.policy = InitialPolicy(self.task)  # the newest policy
        self.policy_version = 0
        self.replay = bool(self.policy_file)
        if self.replay:
            self._load_policy_file(self.policy_file)
        # the versions a later batch may still run with (more than one with a policy_lag)
        self._held = {self.policy_version: self.policy}

        self.effort_pub = topics.create_publisher(self, EffortBatch, topics.EFFORT_BATCH)
        self.transition_pub = topics.create_publisher(self, Transition, topics.TRANSITIONS)
        self.episode_pub = topics.create_publisher(self, EpisodeSummary, topics.EPISODES)
        # latched: what the template ids of the transitions mean, for the learner
        self.templates_pub = topics.create_publisher(self, TaskTemplates, topics.TEMPLATES)
        self.templates_pub.publish(
            spec_msg.to_msg(self.task.name, self.task.beta, self.task.template_specs()))
        self.create_subscription(StateBatch, topics.STATE_BATCH, self._on_state, topics.TICK_QOS)
        if not self.replay:
            self.create_subscription(PolicyMsg, topics.POLICY, self._on_policy, topics.LATCHED_QOS)
        self.reset_client = self.create_client(ResetEnvs, topics.RESET_ENVS)

        self.schedule = BatchSchedule(self.first_batch, self.max_batches, self.replay,
                                      self.wait_for_policy, self.policy_lag)
        self.rollout: BatchRollout | None = None
        self._phase = 'startup'  # startup | waiting | resetting | running | done
        self._expected_step: int | None = None
        self._last_state: StateBatch | None = None
        self._sim_envs = 0
        self._control_period = self.task.control_period
        self._wait_since = self._startup_since = self._startup_log = time.monotonic()
        self._retry_at = 0.0
        self._batch_started = 0.0
        self._effort_msg = EffortBatch()
        self.create_timer(0.02, self._on_timer)
        log.info(f'{self.task.name}{" (flat)" if self.task.flat else ""}: '
                 f'{self.task.num_templates} templates, batch of {self.task.batch_size()} '
                 f'episodes ({len(self.task.conditions)} start condition(s) x '
                 f'({self.task.episodes} + 1 greedy)), batches {self.first_batch}..'
                 f'{"inf" if self.max_batches < 0 else self.max_batches - 1}'
                 f'{", replaying " + self.policy_file if self.replay else ""}')

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        task_name = self.declare_parameter('task', 'swingup2', _descriptor(
            'task name: swingup1, swingup2, balance2 (see mt_executor.tasks)')).value
        self.seed = self.declare_parameter('seed', 0, _descriptor(
            '[-] seed of the run; batch k draws from the stream (seed, k)', 0, 2**31 - 1,
            int)).value
        self.max_batches = self.declare_parameter('max_batches', -1, _descriptor(
            '[-] data-collection batches to run, then a greedy evaluation and stop '
            '(< 0: never stop)', -1, 10**9, int)).value
        self.first_batch = self.declare_parameter('first_batch', 0, _descriptor(
            '[-] id of the first batch (> 0 when resuming a run)', 0, 10**9, int)).value
        self.wait_for_policy = self.declare_parameter('wait_for_policy', True, _descriptor(
            'before batch k > 0 wait for policy version k (k - policy_lag)')).value
        self.policy_lag = self.declare_parameter('policy_lag', 0, _descriptor(
            '[-] batch k runs with policy version k - policy_lag: 0 collects, then learns '
            '(the paper); 1 collects batch k while the learner learns from batch k - 1',
            0, 1000, int)).value
        self.policy_timeout = self.declare_parameter('policy_timeout', 300.0, _descriptor(
            '[s] longest wait for a new policy (or for the learner to subscribe); then '
            'continue with the policy at hand', 0.0, 1e6, float)).value
        self.policy_file = self.declare_parameter('policy_file', '', _descriptor(
            'replay this saved policy (.npz from the learner), greedy episodes only')).value
        self.rollout_dir = self.declare_parameter('rollout_dir', '', _descriptor(
            'folder for greedy_rollout*.csv and evaluation.json (empty: not written)')).value
        self.task = declare_task(self, task_name)

    # ------------------------------------------------------------------ policies
    def _load_policy_file(self, path: str) -> None:
        try:
            self.policy, self.policy_version = policy_from_file(self.task, path)
        except ValueError as error:
            raise ValueError(f"parameter 'policy_file': {error}") from None
        self.get_logger().info(f'replaying policy {path} (version {self.policy_version})')

    def _on_policy(self, msg: PolicyMsg) -> None:
        if msg.version <= self.policy_version:
            if msg.version < self.policy_version:
                self.get_logger().info(f'ignored policy version {msg.version}: version '
                                       f'{self.policy_version} is already in use')
            return
        try:
            meta, arrays = policy_msg.from_msg(msg)
            policy = checked_policy(self.task, meta, arrays, msg.task)
        except ValueError as error:
            reason = f'version {msg.version}: {error}'
            self.rejected_policies.append(reason)
            self.diagnostics.counts['rejected_policy'] += 1
            self.get_logger().error(
                f'rejected policy {reason}; keeping version {self.policy_version} '
                f'[{len(self.rejected_policies)} rejected so far]')
            return
        self.policy, self.policy_version = policy, int(msg.version)
        self._held[self.policy_version] = policy
        self.diagnostics.counts['policy'] += 1
        self.get_logger().info(f'policy version {msg.version} accepted'
                               f'{"; used from the next batch" if self._phase == "running" else ""}')

    # ------------------------------------------------------------------ batch sequencing
    @property
    def batch_id(self) -> int:
        return self.schedule.batch_id

    def _on_timer(self) -> None:
        now = time.monotonic()
        if self._phase == 'startup':
            self._check_startup(now)
        elif self._phase == 'waiting':
            need = self.schedule.needed_version()
            if need is None or self.policy_version >= need:
                self._start_batch()
            elif now - self._wait_since > self.policy_timeout:
                self.get_logger().warning(
                    f'no policy of version >= {need} within {self.policy_timeout:g} s; '
                    f'continuing with version {self.policy_version}')
                self._start_batch()
        elif self._phase == 'resetting' and self._retry_at and now >= self._retry_at:
            self._retry_at = 0.0
            self._send_reset()

    def _check_startup(self, now: float) -> None:
        msg = self._last_state
        if msg is None or not self.reset_client.service_is_ready():
            if now - self._startup_log > 10.0:
                self._startup_log = now
                self.get_logger().info(
                    f'waiting for the simulator ({self.resolve_topic_name(topics.STATE_BATCH)}, '
                    f'{self.resolve_topic_name(topics.RESET_ENVS)})')
            return
        mismatch = simulator_mismatch(self.task, msg.num_envs, msg.num_joints, self.replay)
        if mismatch:
            self._fail(mismatch)
            return
        if self._sim_envs == 0 and not math.isclose(msg.control_period,
                                                    self.task.control_period, rel_tol=1e-9):
            self.get_logger().warning(
                f'the simulator steps {msg.control_period * 1e3:g} ms, the task expects '
                f'{self.task.control_period * 1e3:g} ms; using the simulator\'s period')
        self._control_period = float(msg.control_period)
        self._sim_envs = int(msg.num_envs)
        if self.wait_for_policy and not self.replay and not self._learner_listens():
            if now - self._startup_since <= self.policy_timeout:
                return  # transitions sent before the learner is matched would be lost
            self.get_logger().warning('no learner subscribes to the transitions; running anyway')
        self._wait_since = now
        self.schedule.next()
        self._next_batch()

    def _learner_listens(self) -> bool:
        """A learner (a node that publishes /mt/policy) subscribes to the transitions and the
        episodes; any other subscriber, a monitor for example, does not count. rclpy resolves
        the relative names in this node's namespace: another namespace's learner is not ours."""
        def nodes(infos):
            return {(i.node_namespace, i.node_name) for i in infos}
        learners = nodes(self.get_publishers_info_by_topic(topics.POLICY))
        return bool(learners & nodes(self.get_subscriptions_info_by_topic(topics.TRANSITIONS))
                    & nodes(self.get_subscriptions_info_by_topic(topics.EPISODES)))

    def _next_batch(self) -> None:
        """Wait for the next batch's policy, or stop after the evaluation."""
        if self.schedule.done:
            self._phase = 'done'
            self.get_logger().info('evaluation done; stopping')
            if not self.finished.done():
                self.finished.set_result(0)
            return
        self._phase = 'waiting'
        self._wait_since = time.monotonic()
        need = self.schedule.needed_version()
        if need is not None and self.policy_version < need:
            self.get_logger().info(f'waiting for policy version {need} (have '
                                   f'{self.policy_version})')
        self._on_timer()

    def _start_batch(self) -> None:
        version = self.schedule.policy_version()
        if version not in self._held:  # replaying, not waiting, or the wait timed out
            version = self.policy_version
        self._held = {v: p for v, p in self._held.items() if v >= version}  # never needed again
        self.rollout = self.schedule.rollout(self.task, self._held[version], version,
                                             self.seed, self._control_period)
        self._batch_started = time.monotonic()
        self._phase = 'resetting'
        self._send_reset()

    def _send_reset(self) -> None:
        req = self.rollout.reset_request()
        B = self.rollout.num_envs
        request = ResetEnvs.Request(
            env_ids=[] if B == self._sim_envs else list(range(B)),
            position=doubles(req.position.ravel()), velocity=doubles(req.velocity.ravel()),
            push=doubles(req.push) if np.any(req.push) else doubles([]))
        self._expected_step = None
        future = self.reset_client.call_async(request)
        future.add_done_callback(self._on_reset_done)

    def _on_reset_done(self, future) -> None:
        if self._phase != 'resetting':
            return
        try:
            response = future.result()
        except Exception as error:  # noqa: BLE001 -- a lost service call: try again
            response, why = None, f'{type(error).__name__}: {error}'
        else:
            why = None if response is not None and response.success else (
                response.message if response is not None else 'no response')
        if why is not None:
            self.get_logger().error(f'reset refused: {why}; retrying in {RESET_RETRY:g} s')
            self._retry_at = time.monotonic() + RESET_RETRY
            return
        self._expected_step = int(response.step)
        self._phase = 'running'
        last = self._last_state
        if last is not None and last.step == self._expected_step:
            self._answer(last)  # the state came before the response

    # ------------------------------------------------------------------ lockstep
    def _on_state(self, msg: StateBatch) -> None:
        self._last_state = msg
        if self._phase == 'running' and msg.step == self._expected_step:
            self._answer(msg)

    def _answer(self, msg: StateBatch) -> None:
        rollout = self.rollout
        B, n, E = rollout.num_envs, self.task.num_joints, msg.num_envs
        pos, vel, eff = as_array(msg.position), as_array(msg.velocity), as_array(msg.effort)
        if msg.num_joints != n or E < B or pos.size != E * n or vel.size != E * n \
                or eff.size != E * n or len(msg.fallen) != E:
            self.diagnostics.counts['malformed_state'] += 1
            self.get_logger().error(
                f'ignored malformed StateBatch (step {msg.step}): {E} envs x '
                f'{msg.num_joints} joints with {pos.size}/{vel.size}/{eff.size} values and '
                f'{len(msg.fallen)} fallen flags; need >= {B} envs x {n} '
                f'[{self.diagnostics.counts["malformed_state"]} so far]',
                throttle_duration_sec=1.0)
            return
        self._expected_step = None  # answered; a repeat of this step is ignored
        self.diagnostics.counts['state'] += 1
        started = time.perf_counter()
        # the batch's envs come first (act copies and reshapes them)
        u = rollout.act(pos[:B * n], vel[:B * n], msg.fallen[:B], eff[:B * n])
        self.diagnostics.seconds['templates'] += time.perf_counter() - started
        self._publish_records()
        if rollout.done:
            self._finish_batch()
            return
        if E > B:  # the simulator's extra envs get zero torque
            u = np.concatenate((u, np.zeros((E - B, n))))
        out = self._effort_msg
        out.header.stamp = msg.header.stamp  # the simulated time of the state it answers
        out.step, out.num_envs, out.num_joints = msg.step, E, n
        out.effort = doubles(u)
        self._expected_step = msg.step + 1
        self.effort_pub.publish(out)

    def _publish_records(self) -> None:
        # evaluation data is not training data
        if self.schedule.evaluating or not self.rollout.has_records:
            return
        for t in self.rollout.pop_transitions():
            self.transition_pub.publish(transition_to_msg(t))
        for e in self.rollout.pop_episodes():
            self.episode_pub.publish(episode_to_msg(e))

    def _finish_batch(self) -> None:
        rollout = self.rollout
        episodes = rollout.pop_episodes() if self.schedule.evaluating else None
        trajectories = rollout.pop_trajectories()
        if self.rollout_dir:
            folder = pathlib.Path(self.rollout_dir)
            folder.mkdir(parents=True, exist_ok=True)
            write_rollouts(folder, self.task, trajectories)
        wall = time.monotonic() - self._batch_started
        summary = {'batch_id': self.batch_id, 'evaluation': self.schedule.evaluating,
                   'policy_version': rollout.policy_version,
                   'ticks': rollout.ticks, 'wall_s': round(wall, 3),
                   'policy_errors': rollout.policy_errors}
        self.batch_log.append(summary)
        if rollout.policy_errors:
            self.get_logger().warning(f'batch {self.batch_id}: {rollout.policy_errors} invalid '
                                      'policy choices replaced by the initial distributions')
        if self.schedule.evaluating:
            self._write_evaluation(episodes, trajectories)
        else:
            self.get_logger().info(
                f'batch {self.batch_id} done: {rollout.num_envs} episodes with policy version '
                f'{rollout.policy_version}, {rollout.ticks} ticks in {wall:.1f} s')
        self.schedule.finished_batch()
        self._next_batch()

    def _write_evaluation(self, episodes, trajectories) -> None:
        """evaluation.json (`mt_executor.evaluation`) of the final greedy batch."""
        version = self.rollout.policy_version
        evaluation = evaluation_record(self.task, version, episodes,
                                       self.rollout.pop_transitions(), trajectories)
        self.evaluation = evaluation
        self.get_logger().info(
            f'evaluation with policy version {version}: ' + ', '.join(
                f'{c} {v["return"]:.3f}' for c, v in evaluation['conditions'].items()))
        if self.rollout_dir:
            write_evaluation(self.rollout_dir, evaluation)

    def destroy_node(self):
        if hasattr(self, 'diagnostics'):  # not when the parameters were refused
            self.diagnostics.print_exit_line()
        return super().destroy_node()

    def _fail(self, why: str) -> None:
        self._phase = 'done'
        self.get_logger().error(why)
        if not self.finished.done():
            self.finished.set_result(why)


def main(args=None) -> int:
    """``ros2 run mt_executor executor_node`` / ``python -m mt_executor.executor_node``.

    Exit status 0 when the batches and the evaluation are done (or on Ctrl-C), 2 when a
    parameter or the simulator does not fit the task.
    """
    return run_node(ExecutorNode, 'mt_executor', args)


if __name__ == '__main__':
    sys.exit(main())
