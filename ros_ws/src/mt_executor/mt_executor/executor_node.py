"""The template-executor node ``mt_executor``: motion-template batches in lockstep with a robot.

An adapter: messages <-> `batch_cycle.BatchCycle` (which batch, which policy, where it is
in it; the batches' rules and the policy checks are described there), which runs
`rollout.BatchRollout` (the ticks of a batch) on `schedule.BatchSchedule`. Interfaces
(names in `mt_ros.topics`, as they resolve without a namespace; under ``/NS/`` in
namespace NS):

- client ``/mt/reset_envs`` (mt_msgs/ResetEnvs): at each batch start, the batch's initial
  states and pushes (the simulator answers with the step of the state it publishes next);
- subscribes ``/mt/state_batch`` (mt_msgs/StateBatch) and answers the state of the
  expected step with ``/mt/effort_batch`` (mt_msgs/EffortBatch, same step); other steps
  (repeats, stale ones) are ignored;
- subscribes ``/mt/policy`` (mt_msgs/Policy, reliable, transient local, depth 1): each
  message is validated (task name, JSON, arrays, template names and sizes, and a trial
  selection at the start states); a bad one is rejected with a log line saying why and
  the previous policy stays in use;
- publishes ``/mt/transitions`` (mt_msgs/Transition, reliable, depth 100000) for every
  executed template, diverged ones marked, and ``/mt/episodes`` (mt_msgs/EpisodeSummary,
  reliable) for every episode, both paced (`mt_ros.topics.PacedPublisher`: a batch of any
  size arrives whole), and once, latched, ``/mt/templates`` (mt_msgs/TaskTemplates: what
  the template ids mean, for the learner).

With ``max_batches`` < 0 it never stops. ``policy_file``: replay a saved policy (greedy
episodes only, /mt/policy ignored, no waiting); with max_batches = 0 only the evaluation.

Parameters are declared once (read-only): those of `executor_parameters` (``task``,
``seed``, ``max_batches``, ``first_batch``, ``wait_for_policy``, ``policy_lag``,
``policy_timeout``, ``policy_file``, ``first_policy_file``, ``policy_origin``,
``rollout_dir``) and every task
parameter (`mt_executor.tasks.task_parameters`, e.g. ``episodes`` = L, ``c2``,
``torque_limit``). A replayed ``policy_file`` learned for another robot or task setting
than ``policy_origin`` names is warned about (`policy_check.replay_warning`). The simulator
may have more environments than a batch needs; the extra ones get zero torque and are not
reset.
"""
from __future__ import annotations

import sys

import numpy as np
from rclpy.node import Node
from rclpy.task import Future

from mt_msgs.msg import (EffortBatch, EpisodeSummary, Policy as PolicyMsg, StateBatch,
                         TaskTemplates, Transition)
from mt_msgs.srv import ResetEnvs

from mt_learner import policy_msg, spec_msg
from mt_ros import topics
from mt_ros.diagnostics import Diagnostics
from mt_ros.parameters import declare
from mt_ros.spin import run_node

from mt_executor.batch_cycle import BatchCycle, Ports
from mt_executor.messages import doubles, episode_to_msg, transition_to_msg
from mt_executor.executor_parameters import EXECUTOR_PARAMETERS
from mt_executor.policy_check import policy_from_file, replay_warning
from mt_executor.rollout import InitialPolicy
from mt_executor.schedule import BatchSchedule
from mt_executor.tasks import make_task, parameter_table, task_parameters

NODE_NAME = 'mt_executor'


def declare_task(node: Node, task_name: str):
    """Declare every parameter of task ``task_name`` on ``node`` (read-only, with its
    description and range) and build the task from their values; ValueError if refused."""
    try:
        table = {p.name: p for p in parameter_table(task_name)}
        defaults = task_parameters(task_name)
    except ValueError as error:
        raise ValueError(f"parameter 'task': {error}") from None
    values = {name: declare(node, name, default, table[name].description, table[name].lower,
                            table[name].upper) for name, default in defaults.items()}
    try:
        return make_task(task_name, **values)
    except ValueError as error:
        raise ValueError(f'task parameters refused: {error}') from None


def _of_cycle(name: str) -> property:
    return property(lambda node: getattr(node.cycle, name), doc=f'`BatchCycle.{name}`')


class ExecutorNode(Node):
    """The executor node; ``**kwargs`` go to ``Node`` (tests pass context=,
    parameter_overrides=). Construction raises ValueError for bad parameters.

    For tests and tools: ``task``, ``batch_id``, ``phase``, ``policy_version``,
    ``rejected_policies`` (list of reasons), ``finished`` (a Future done when the executor
    stopped on its own; its result is 0, or an error message), ``batch_log`` (one dict per
    finished batch), ``evaluation``.
    """

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declare_parameters()
        self.finished = Future()
        self.diagnostics = Diagnostics(self, ('malformed_state', 'rejected_policy'),
                                       lambda: f'{self.phase}, batch {self.batch_id}')
        policy, version = InitialPolicy(self.task), 0
        self.replay = bool(self.policy_file)
        name = 'policy_file' if self.replay else 'first_policy_file'
        if getattr(self, name):
            try:
                policy, version = policy_from_file(self.task, getattr(self, name))
            except ValueError as error:
                raise ValueError(f"parameter '{name}': {error}") from None
            self.get_logger().info(f'{"replaying" if self.replay else "first batch with"} '
                                   f'policy {getattr(self, name)} (version {version})')
            warning = self.replay and replay_warning(self.policy_file, self.policy_origin)
            if warning:
                self.get_logger().warning(warning)

        self.effort_pub = topics.create_publisher(self, EffortBatch, topics.EFFORT_BATCH)
        self.transition_pub, self.episode_pub = (
            topics.PacedPublisher(topics.create_publisher(self, kind, topic), self.get_logger())
            for kind, topic in ((Transition, topics.TRANSITIONS),
                                (EpisodeSummary, topics.EPISODES)))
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
        names = ', '.join(self.resolve_topic_name(t) for t in (topics.STATE_BATCH,
                                                                topics.RESET_ENVS))
        self.cycle = BatchCycle(
            self.task, self.schedule, policy, version, seed=self.seed,
            wait_for_policy=self.wait_for_policy, policy_timeout=self.policy_timeout,
            replay=self.replay, rollout_dir=self.rollout_dir, log=self.get_logger(),
            counts=self.diagnostics.counts, seconds=self.diagnostics.seconds,
            ports=Ports(self.reset_client.service_is_ready, self._learner_listens,
                        self._send_reset, self._publish_effort, self._publish_records,
                        self._stop), waiting_note=f'waiting for the simulator ({names})')
        self._effort_msg = EffortBatch()
        self.create_timer(0.02, self.cycle.on_timer)
        self.get_logger().info(
            f'{self.task.name}{" (flat)" if self.task.flat else ""}: '
            f'{self.task.num_templates} templates, batch of {self.task.batch_size()} '
            f'episodes ({len(self.task.conditions)} start condition(s) x '
            f'({self.task.episodes} + 1 greedy)), batches {self.first_batch}..'
            f'{"inf" if self.max_batches < 0 else self.max_batches - 1}'
            f'{", replaying " + self.policy_file if self.replay else ""}')

    def _declare_parameters(self) -> None:
        for name, (default, text, lower, upper) in EXECUTOR_PARAMETERS.items():
            setattr(self, name, declare(self, name, default, text, lower, upper))
        self.task = declare_task(self, self.task)

    # ------------------------------------------------------------------ the cycle's state
    phase = _of_cycle('phase')
    policy_version = _of_cycle('policy_version')
    rejected_policies = _of_cycle('rejected_policies')
    batch_log = _of_cycle('batch_log')
    evaluation = _of_cycle('evaluation')

    @property
    def batch_id(self) -> int:
        return self.schedule.batch_id

    # ------------------------------------------------------------------ messages in
    def _on_policy(self, msg: PolicyMsg) -> None:
        self.cycle.offer_policy(msg.version, msg.task, lambda: policy_msg.from_msg(msg))

    def _on_state(self, msg: StateBatch) -> None:
        self.cycle.on_state(msg)

    def _learner_listens(self) -> bool:
        """A learner (a node that publishes /mt/policy) subscribes to the transitions and the
        episodes; any other subscriber, a monitor for example, does not count. rclpy resolves
        the relative names in this node's namespace: another namespace's learner is not ours."""
        def nodes(infos):
            return {(i.node_namespace, i.node_name) for i in infos}
        learners = nodes(self.get_publishers_info_by_topic(topics.POLICY))
        return bool(learners & nodes(self.get_subscriptions_info_by_topic(topics.TRANSITIONS))
                    & nodes(self.get_subscriptions_info_by_topic(topics.EPISODES)))

    def _on_reset_done(self, future) -> None:
        try:
            response = future.result()
        except Exception as error:  # noqa: BLE001 -- a lost service call: try again
            response, why = None, f'{type(error).__name__}: {error}'
        else:
            why = None if response is not None and response.success else (
                response.message if response is not None else 'no response')
        self.cycle.on_reset_result(response.step if why is None else None, why)

    # ------------------------------------------------------------------ messages out
    def _send_reset(self, env_ids, req) -> None:
        request = ResetEnvs.Request(
            env_ids=env_ids, position=doubles(req.position.ravel()),
            velocity=doubles(req.velocity.ravel()),
            push=doubles(req.push) if np.any(req.push) else doubles([]))
        self.reset_client.call_async(request).add_done_callback(self._on_reset_done)

    def _publish_effort(self, state: StateBatch, u) -> None:
        out = self._effort_msg
        out.header.stamp = state.header.stamp  # the simulated time of the state it answers
        out.step, out.num_envs, out.num_joints = state.step, state.num_envs, self.task.num_joints
        out.effort = doubles(u)
        self.effort_pub.publish(out)

    def _publish_records(self, transitions, episodes) -> None:
        for t in transitions:
            self.transition_pub.publish(transition_to_msg(t))
        for e in episodes:
            self.episode_pub.publish(episode_to_msg(e))

    def _stop(self, result) -> None:
        if not self.finished.done():
            self.finished.set_result(result)

    def destroy_node(self):
        if hasattr(self, 'diagnostics'):  # not when the parameters were refused
            self.diagnostics.print_exit_line()
        return super().destroy_node()


def main(args=None) -> int:
    """``ros2 run mt_executor executor_node`` / ``python -m mt_executor.executor_node``.

    Exit status 0 when the batches and the evaluation are done (or on Ctrl-C), 2 when a
    parameter or the simulator does not fit the task.
    """
    return run_node(ExecutorNode, 'mt_executor', args)


if __name__ == '__main__':
    sys.exit(main())
