"""The template-executor node ``mt_executor``: motion-template batches in lockstep with a robot.

Thin layer around `mt_executor.rollout.BatchRollout`: messages <-> numpy, batch sequencing,
policy bookkeeping. Interfaces (all names absolute):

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
  reliable) for every episode.

Batches: batch k (k = first_batch, ..., max_batches - 1) runs L exploration episodes and
one greedy episode per start condition. With ``wait_for_policy`` the executor waits before
batch k > 0 for a policy of version >= k (the learner's answer to batch k - 1; a resumed
run, first_batch > 0, waits for the learner's re-published policy), but at most
``policy_timeout`` seconds, then continues with the policy it has (logged). After the last
batch it runs one evaluation batch (the greedy episode of every start condition, with the
policy of version >= max_batches if it comes in time), writes ``greedy_rollout*.csv`` and
``evaluation.json`` to ``rollout_dir`` and stops; the evaluation is not published (it is
not training data). Every batch's greedy episodes also (over)write ``greedy_rollout*.csv``.
With ``max_batches`` < 0 it never stops. ``policy_file``: replay a saved policy (greedy
episodes only, /mt/policy ignored, no waiting); with max_batches = 0 only the evaluation.

Parameters are declared once (read-only): ``task``, ``seed``, ``max_batches``,
``first_batch``, ``wait_for_policy``, ``policy_timeout``, ``policy_file``, ``rollout_dir``
and every task parameter (`mt_executor.tasks.task_parameters`, e.g. ``episodes`` = L,
``c2``, ``torque_limit``). The simulator may have more environments than a batch needs;
the extra ones get zero torque and are not reset.
"""
from __future__ import annotations

import array
import math
import os
import pathlib
import sys
import time

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future

from mt_msgs.msg import (EffortBatch, EpisodeSummary, Policy as PolicyMsg, StateBatch,
                         TaskTemplates, Transition)
from mt_msgs.srv import ResetEnvs

from mt_learner import policy_msg, spec_msg
from mt_sim import topics
from mt_learner.policy import Policy

from mt_executor.evaluation import evaluation_record, write_evaluation
from mt_executor.rollout import BatchRollout, InitialPolicy, batch_rng, write_rollout_csv
from mt_executor.tasks import make_task, parameter_table, task_parameters

NODE_NAME = 'mt_executor'
RESET_RETRY = 1.0  #: [s] wait before asking again after a refused or lost reset


def _doubles(values) -> array.array:
    """float64[] field value without per-element conversion."""
    return array.array('d', np.ascontiguousarray(values, dtype=np.float64).tobytes())


def _as_array(values) -> np.ndarray:
    if isinstance(values, array.array):
        return np.frombuffer(values, dtype=np.float64)
    return np.asarray(values, dtype=np.float64)


def transition_to_msg(t) -> Transition:
    return Transition(
        batch_id=t.batch_id, episode_id=t.episode_id, env_index=t.env_index,
        decision_index=t.decision_index, policy_version=t.policy_version,
        template_id=t.template_id, greedy=t.greedy, state=_doubles(t.state),
        params=_doubles(t.params), reward=float(t.reward), duration=float(t.duration),
        start_time=float(t.start_time), next_position=_doubles(t.next_position),
        next_velocity=_doubles(t.next_velocity), next_last_effort=_doubles(t.next_last_effort),
        next_allowed=list(t.next_allowed),
        next_states=_doubles(t.next_states), terminal=t.terminal, truncated=t.truncated,
        fallen=t.fallen, diverged=t.diverged)


def episode_to_msg(e) -> EpisodeSummary:
    params, offsets = e.params_flat
    return EpisodeSummary(
        batch_id=e.batch_id, episodes_in_batch=e.episodes_in_batch, episode_id=e.episode_id,
        env_index=e.env_index, policy_version=e.policy_version, greedy=e.greedy,
        condition=e.condition, episode_return=float(e.episode_return),
        duration=float(e.duration), template_sequence=[int(p) for p in e.template_sequence],
        params=_doubles(params), params_offsets=[int(o) for o in offsets],
        num_transitions=e.num_transitions, fallen=e.fallen, diverged=e.diverged)


def _descriptor(text: str, lower=None, upper=None, kind=None) -> ParameterDescriptor:
    d = ParameterDescriptor(description=text, read_only=True)
    if kind is float and lower is not None and upper is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(lower),
                                                     to_value=float(upper), step=0.0)]
    if kind is int and lower is not None and upper is not None:
        d.integer_range = [IntegerRange(from_value=int(lower), to_value=int(upper), step=1)]
    return d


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
        self.batch_log: list[dict] = []
        self.evaluation: dict | None = None  # the final greedy evaluation, once written
        self.policy = InitialPolicy(self.task)
        self.policy_version = 0
        self.replay = bool(self.policy_file)
        if self.replay:
            self._load_policy_file(self.policy_file)

        self.effort_pub = self.create_publisher(EffortBatch, topics.EFFORT_BATCH, topics.TICK_QOS)
        self.transition_pub = self.create_publisher(Transition, topics.TRANSITIONS, topics.DATA_QOS)
        self.episode_pub = self.create_publisher(EpisodeSummary, topics.EPISODES, topics.EPISODE_QOS)
        # latched: what the template ids of the transitions mean, for the learner
        self.templates_pub = self.create_publisher(TaskTemplates, topics.TEMPLATES, topics.LATCHED_QOS)
        self.templates_pub.publish(
            spec_msg.to_msg(self.task.name, self.task.beta, self.task.template_specs()))
        self.create_subscription(StateBatch, topics.STATE_BATCH, self._on_state, topics.TICK_QOS)
        if not self.replay:
            self.create_subscription(PolicyMsg, topics.POLICY, self._on_policy, topics.LATCHED_QOS)
        self.reset_client = self.create_client(ResetEnvs, topics.RESET_ENVS)

        self.batch_id = self.first_batch
        self.rollout: BatchRollout | None = None
        self._phase = 'startup'  # startup | waiting | resetting | running | done
        self._evaluating = False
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
            'before batch k > 0 wait for a policy of version >= k')).value
        self.policy_timeout = self.declare_parameter('policy_timeout', 300.0, _descriptor(
            '[s] longest wait for a new policy (or for the learner to subscribe); then '
            'continue with the policy at hand', 0.0, 1e6, float)).value
        self.policy_file = self.declare_parameter('policy_file', '', _descriptor(
            'replay this saved policy (.npz from the learner), greedy episodes only')).value
        self.rollout_dir = self.declare_parameter('rollout_dir', '', _descriptor(
            'folder for greedy_rollout*.csv and evaluation.json (empty: not written)')).value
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
            values[name] = self.declare_parameter(name, default, _descriptor(
                p.description, p.lower, p.upper, kind)).value
        try:
            self.task = make_task(task_name, **values)
        except ValueError as error:
            raise ValueError(f'task parameters refused: {error}') from None

    # ------------------------------------------------------------------ policies
    def _load_policy_file(self, path: str) -> None:
        try:
            meta, arrays, info = policy_msg.load(pathlib.Path(path))
            version = int(info.get('version', 0)) if isinstance(info, dict) else 0
            task = info.get('task', self.task.name) if isinstance(info, dict) else self.task.name
            self.policy = self._validated_policy(meta, arrays, task)
        except ValueError as error:
            raise ValueError(f"parameter 'policy_file': {error}") from None
        self.policy_version = version
        self.get_logger().info(f'replaying policy {path} (version {version})')

    def _validated_policy(self, meta, arrays, task: str):
        """A learned Policy from (meta, arrays); ValueError saying what is wrong."""
        if task != self.task.name:
            raise ValueError(f'it is for task {task!r}, this executor runs {self.task.name!r}')
        policy = Policy.from_arrays(meta, arrays)
        if policy.n_templates != self.task.num_templates:
            raise ValueError(f'it has {policy.n_templates} templates, {self.task.name} '
                             f'{"(flat) " if self.task.flat else ""}has '
                             f'{self.task.num_templates} ({", ".join(self.task.template_names)})')
        for p, (spec, tmpl) in enumerate(zip(policy.specs, self.task.templates)):
            if (spec.name, spec.state_dim, len(spec.param_lower)) != \
                    (tmpl.name, tmpl.state_dim, tmpl.num_params):
                raise ValueError(f'template {p} is {spec.name} (state {spec.state_dim}, '
                                 f'{len(spec.param_lower)} parameters), the task has '
                                 f'{tmpl.name} (state {tmpl.state_dim}, {tmpl.num_params})')
        self._trial_selection(policy)
        return policy

    def _trial_selection(self, policy) -> None:
        """Ask the policy once for every start condition, greedy and not; check the answers."""
        task = self.task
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

    def _on_policy(self, msg: PolicyMsg) -> None:
        if msg.version <= self.policy_version:
            if msg.version < self.policy_version:
                self.get_logger().info(f'ignored policy version {msg.version}: version '
                                       f'{self.policy_version} is already in use')
            return
        try:
            meta, arrays = policy_msg.from_msg(msg)
            policy = self._validated_policy(meta, arrays, msg.task)
        except ValueError as error:
            reason = f'version {msg.version}: {error}'
            self.rejected_policies.append(reason)
            self.get_logger().error(
                f'rejected policy {reason}; keeping version {self.policy_version} '
                f'[{len(self.rejected_policies)} rejected so far]')
            return
        self.policy, self.policy_version = policy, int(msg.version)
        self.get_logger().info(f'policy version {msg.version} accepted'
                               f'{"; used from the next batch" if self._phase == "running" else ""}')

    # ------------------------------------------------------------------ batch sequencing
    def _needed_version(self) -> int | None:
        """The policy version the next batch should wait for (None: do not wait)."""
        if self.replay or not self.wait_for_policy:
            return None
        target = self.max_batches if self._evaluating else self.batch_id
        return target if target > 0 else None

    def _on_timer(self) -> None:
        now = time.monotonic()
        if self._phase == 'startup':
            self._check_startup(now)
        elif self._phase == 'waiting':
            need = self._needed_version()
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
                self.get_logger().info(f'waiting for the simulator ({topics.STATE_BATCH}, '
                                       f'{topics.RESET_ENVS})')
            return
        need = self.task.batch_size(0 if self.replay else None)
        if msg.num_joints != self.task.num_joints or msg.num_envs < need:
            self._fail(f'the simulator runs {msg.num_envs} env(s) of {msg.num_joints} joint(s); '
                       f'{self.task.name} needs {self.task.num_joints} joint(s) and at least '
                       f'{need} envs (set num_envs = {self.task.batch_size()} for '
                       f'episodes = {self.task.episodes})')
            return
        if self._sim_envs == 0 and not math.isclose(msg.control_period,
                                                    self.task.control_period, rel_tol=1e-9):
            self.get_logger().warning(
                f'the simulator steps {msg.control_period * 1e3:g} ms, the task expects '
                f'{self.task.control_period * 1e3:g} ms; using the simulator\'s period')
        self._control_period = float(msg.control_period)
        self._sim_envs = int(msg.num_envs)
        if self.wait_for_policy and not self.replay and not (
                self.transition_pub.get_subscription_count() and
                self.episode_pub.get_subscription_count()):
            if now - self._startup_since <= self.policy_timeout:
                return  # transitions sent before the learner is matched would be lost
            self.get_logger().warning('nobody subscribes to the transitions; running anyway')
        self._wait_since = now
        self._next_batch()

    def _next_batch(self) -> None:
        """Go to the next batch (or the evaluation, or stop); wait for a policy if needed."""
        if self.max_batches >= 0 and self.batch_id >= self.max_batches:
            if self._evaluating:
                self._phase = 'done'
                self.get_logger().info('evaluation done; stopping')
                if not self.finished.done():
                    self.finished.set_result(0)
                return
            self._evaluating = True
        self._phase = 'waiting'
        self._wait_since = time.monotonic()
        need = self._needed_version()
        if need is not None and self.policy_version < need:
            self.get_logger().info(f'waiting for policy version {need} (have '
                                   f'{self.policy_version})')
        self._on_timer()

    def _start_batch(self) -> None:
        task = self.task
        greedy_only = self.replay or self._evaluating
        specs = task.episode_specs(0 if greedy_only else None)
        self.rollout = BatchRollout(
            task, self.policy, specs, batch_rng(self.seed, self.batch_id, self._evaluating),
            batch_id=self.batch_id, first_episode_id=self.batch_id * task.batch_size(),
            policy_version=self.policy_version, control_period=self._control_period)
        self._batch_started = time.monotonic()
        self._phase = 'resetting'
        self._send_reset()

    def _send_reset(self) -> None:
        req = self.rollout.reset_request()
        B = self.rollout.num_envs
        request = ResetEnvs.Request(
            env_ids=[] if B == self._sim_envs else list(range(B)),
            position=_doubles(req.position.ravel()), velocity=_doubles(req.velocity.ravel()),
            push=_doubles(req.push) if np.any(req.push) else _doubles([]))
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
        pos, vel, eff = _as_array(msg.position), _as_array(msg.velocity), _as_array(msg.effort)
        if msg.num_joints != n or E < B or pos.size != E * n or vel.size != E * n \
                or eff.size != E * n or len(msg.fallen) != E:
            self.get_logger().error(
                f'ignored malformed StateBatch (step {msg.step}): {E} envs x '
                f'{msg.num_joints} joints with {pos.size}/{vel.size}/{eff.size} values and '
                f'{len(msg.fallen)} fallen flags; need >= {B} envs x {n}',
                throttle_duration_sec=1.0)
            return
        self._expected_step = None  # answered; a repeat of this step is ignored
        u = rollout.act(pos.reshape(E, n)[:B], vel.reshape(E, n)[:B],
                        np.asarray(msg.fallen, dtype=bool)[:B], eff.reshape(E, n)[:B])
        self._publish_records()
        if rollout.done:
            self._finish_batch()
            return
        effort = np.zeros((E, n))
        effort[:B] = u
        out = self._effort_msg
        out.header.stamp = self.get_clock().now().to_msg()
        out.step, out.num_envs, out.num_joints = msg.step, E, n
        out.effort = _doubles(effort.ravel())
        self._expected_step = msg.step + 1
        self.effort_pub.publish(out)

    def _publish_records(self) -> None:
        if self._evaluating:  # evaluation data is not training data
            return
        for t in self.rollout.pop_transitions():
            self.transition_pub.publish(transition_to_msg(t))
        for e in self.rollout.pop_episodes():
            self.episode_pub.publish(episode_to_msg(e))

    def _finish_batch(self) -> None:
        rollout = self.rollout
        episodes = rollout.pop_episodes() if self._evaluating else None
        trajectories = rollout.pop_trajectories()
        if self.rollout_dir:
            folder = pathlib.Path(self.rollout_dir)
            folder.mkdir(parents=True, exist_ok=True)
            for traj in trajectories:
                write_rollout_csv(folder / self.task.rollout_file_name(traj.condition), traj)
        wall = time.monotonic() - self._batch_started
        summary = {'batch_id': self.batch_id, 'evaluation': self._evaluating,
                   'policy_version': rollout.policy_version,
                   'ticks': rollout.ticks, 'wall_s': round(wall, 3),
                   'policy_errors': rollout.policy_errors}
        self.batch_log.append(summary)
        if rollout.policy_errors:
            self.get_logger().warning(f'batch {self.batch_id}: {rollout.policy_errors} invalid '
                                      'policy choices replaced by the initial distributions')
        if self._evaluating:
            self._write_evaluation(episodes, trajectories)
        else:
            self.get_logger().info(
                f'batch {self.batch_id} done: {rollout.num_envs} episodes with policy version '
                f'{rollout.policy_version}, {rollout.ticks} ticks in {wall:.1f} s')
            self.batch_id += 1
        self._next_batch()

    def _write_evaluation(self, episodes, trajectories) -> None:
        """evaluation.json (`mt_executor.evaluation`) of the final greedy batch."""
        evaluation = evaluation_record(self.task, self.policy_version, episodes,
                                       self.rollout.pop_transitions(), trajectories)
        self.evaluation = evaluation
        self.get_logger().info(
            f'evaluation with policy version {self.policy_version}: ' + ', '.join(
                f'{c} {v["return"]:.3f}' for c, v in evaluation['conditions'].items()))
        if self.rollout_dir:
            write_evaluation(self.rollout_dir, evaluation)

    def _fail(self, why: str) -> None:
        self._phase = 'done'
        self.get_logger().error(why)
        if not self.finished.done():
            self.finished.set_result(why)


def make_executor(context=None):
    """EventsExecutor (faster round trips) when this rclpy has it, else single-threaded;
    ``MT_EXECUTOR=single`` forces the SingleThreadedExecutor."""
    if os.environ.get('MT_EXECUTOR', 'events') != 'single':
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor(context=context)
        except (ImportError, AttributeError, RuntimeError):
            pass
    return SingleThreadedExecutor(context=context)


def main(args=None) -> int:
    """``ros2 run mt_executor executor_node`` / ``python -m mt_executor.executor_node``.

    Exit status 0 when the batches and the evaluation are done (or on Ctrl-C), 2 when a
    parameter or the simulator does not fit the task.
    """
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        try:
            node = ExecutorNode()
        except (ValueError, InvalidParameterValueException, InvalidParameterTypeException) as error:
            print(f'[mt_executor] error: {error}', file=sys.stderr)
            return 2
        executor = make_executor()
        executor.add_node(node)
        try:
            while not node.finished.done():  # bounded spins: Ctrl-C and shutdown get through
                executor.spin_until_future_complete(node.finished, timeout_sec=1.0)
        finally:
            executor.shutdown()
        result = node.finished.result() if node.finished.done() else 0
        code = 0 if result == 0 else 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
