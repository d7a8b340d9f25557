"""The learner node: SMDP transitions in, a new policy after every complete batch out.

Subscribes /mt/transitions and /mt/episodes; keeps one data set H^p per motion template
(everything received is logged to the run folder at once, see `run_store`); when all
episodes of a batch and all their transitions have arrived, runs optimized LAWER
(`mt_learner.batch_step`: `mt_learner.learn` through `mt_learner.starts.learn_batch`; with
independent starts it learns from the current start's batches only, and after the last
start publishes the best one's policy) and publishes the next policy version on /mt/policy
(reliable, transient local: a late executor still gets it) plus /mt/learner_progress. Each
policy is also written to run_dir/policy/policy_NNNN.npz and the learning curve to
run_dir/learning_curve.csv. Started in an existing run folder it resumes: it reloads the
logged transitions and re-publishes the newest policy. A malformed message is refused with
the reason (`mt_learner.message_checks`), counted, and never stored; once the specs arrive
the logged records pass the same checks (the refused ones go to data/rejected.jsonl).

What the template ids mean (state sizes, parameter boxes, initial Gaussians) arrives from the
executor on /mt/templates (latched); the learner imports nothing of the executor's tasks.
Transitions that arrive before it wait in memory.
"""
from __future__ import annotations

import pathlib
import sys

from rclpy.node import Node
from rcl_interfaces.msg import ParameterDescriptor

from mt_msgs.msg import (EpisodeSummary, LearnerProgress, Policy as PolicyMsg, TaskTemplates,
                         Transition)

from mt_ros import topics
from mt_ros.diagnostics import Diagnostics
from mt_ros.parameters import declare
from mt_ros.spin import run_node

from mt_learner import policy_msg, spec_msg
from mt_learner.batch_step import BatchLearner
from mt_learner.config import SETTINGS, LearnerConfig, config_from_parameters
from mt_learner.message_checks import episode_problem, transition_problem
from mt_learner.policy import Policy
from mt_learner.run_store import EPISODE_FIELDS, TRANSITION_FIELDS, message_to_record


class LearnerNode(Node):
    def __init__(self, **kwargs):
        super().__init__('mt_learner', **kwargs)
        read_only = ParameterDescriptor(read_only=True)
        self.task_name = self.declare_parameter('task', 'swingup2', read_only).value
        self.seed = self.declare_parameter('seed', 0, read_only).value
        self.keep_policy_every = self.declare_parameter(
            'keep_policy_every', 10, ParameterDescriptor(
                read_only=True, description='keep every N-th policy file besides the first '
                'and the newest; 0 keeps all')).value
        run_dir = self.declare_parameter('run_dir', '', ParameterDescriptor(
            read_only=True, description='run folder for data, policies and the curve')).value
        self.beta = self.declare_parameter('beta', 0.2, ParameterDescriptor(
            read_only=True, description='[1/s] continuous-time discount rate (Eq. 4); must be '
            'the one the executor integrates the rewards with')).value
        self.flat = self.declare_parameter('flat', False, ParameterDescriptor(
            read_only=True, description='the flat baseline: LearnerConfig.flat() defaults')).value
        origin = self.declare_parameter('policy_origin', '', ParameterDescriptor(
            read_only=True, description='JSON: the robot and task settings of this run (the '
            'launcher sets it), recorded in every policy file')).value
        max_batches = self.declare_parameter('max_batches', -1, ParameterDescriptor(
            read_only=True, description="the executor's batches (the launcher sets it): the "
            'update after the last one publishes the best evaluated policy, the final one; '
            '-1: no last batch')).value
        self.config = self._declare_learner_config()
        self.specs = None  # from /mt/templates
        self.pending: list[Transition] = []  # transitions that came before the specs
        self.run_dir = pathlib.Path(run_dir or f'runs/{self.task_name}-learner').resolve()
        self.learner = BatchLearner(self.run_dir, self.task_name, self.config, self.seed,
                                    self.keep_policy_every, log=self.get_logger().warning,
                                    origin=origin, max_batches=max_batches)
        self.store = self.learner.store
        self.diagnostics = Diagnostics(
            self, ('rejected_transition', 'rejected_episode', 'rejected_templates',
                   'rejected_record'),
            lambda: f'policy version {self.version}' + ('' if self.specs else ', no specs yet'))
        self._count_refused_records()

        self.policy_pub = topics.create_publisher(self, PolicyMsg, topics.POLICY)
        self.progress_pub = topics.create_publisher(self, LearnerProgress, topics.LEARNER_PROGRESS)
        self.create_subscription(TaskTemplates, topics.TEMPLATES, self.on_templates, topics.LATCHED_QOS)
        self.create_subscription(Transition, topics.TRANSITIONS, self.on_transition, topics.DATA_QOS)
        self.create_subscription(EpisodeSummary, topics.EPISODES, self.on_episode, topics.DATA_QOS)
        if self.version:
            self._republish_latest()
        self.get_logger().info(
            f'learner ready: task {self.task_name}, kernel {self.config.kernel}, '
            f'{len(self.store.transitions)} transitions on disk, policy version {self.version}')

    def _declare_learner_config(self) -> LearnerConfig:
        """The learner settings (`mt_learner.config.SETTINGS`) as read-only parameters with
        their descriptions and ranges; defaults: `LearnerConfig` (or `.flat()`)."""
        base = LearnerConfig.flat() if self.flat else LearnerConfig()
        values = {name: declare(self, name, getattr(base, name), s.description, s.low, s.high,
                                choices=s.choices) for name, s in SETTINGS.items()}
        try:
            return config_from_parameters(values, self.flat, self.beta)
        except ValueError as error:
            raise SystemExit(f'bad learner parameter: {error}') from None

    @property
    def version(self) -> int:
        """The newest policy version (0: none learned yet)."""
        return self.learner.version

    @property
    def policy(self) -> Policy | None:
        return self.learner.policy

    # -- persistence -------------------------------------------------------------------
    def _republish_latest(self) -> None:
        path = self.learner.policies.path(self.version)
        try:
            meta, arrays = self.learner.latest()
        except ValueError as error:
            self.get_logger().error(f'cannot resume policy {path}: {error}; starting from the '
                                    'initial distributions')
            return
        self.policy_pub.publish(policy_msg.to_msg(meta, arrays, self.version, self.task_name))
        self.get_logger().info(f'resumed: re-published policy version {self.version}')

    # -- callbacks ---------------------------------------------------------------------
    def on_templates(self, msg: TaskTemplates) -> None:
        try:
            if msg.task != self.task_name:
                raise ValueError(f'they are for task {msg.task!r}, this learner learns '
                                 f'{self.task_name!r}')
            if abs(msg.beta - self.beta) > 1e-12:
                raise ValueError(f'the executor discounts with beta = {msg.beta}, this learner '
                                 f'with {self.beta}; give both the same beta')
            specs = spec_msg.from_msg(msg)
        except ValueError as error:
            self.diagnostics.counts['rejected_templates'] += 1
            self.get_logger().error(f'refused the template specs on /mt/templates: {error}')
            return
        if self.specs is not None:
            if [s.name for s in specs] != [s.name for s in self.specs]:
                self.get_logger().error('refused new template specs: the run already learns '
                                        f'{[s.name for s in self.specs]}')
            return
        self.specs = specs
        self.learner.screen(specs)  # the logged records, as every message is checked
        self._count_refused_records()
        # the logged batches first: a later batch that completes among the pending
        # transitions must not be learned before an earlier one complete on disk
        for batch_id in sorted(self.store.batches):
            self._maybe_learn(batch_id)
        pending, self.pending = self.pending, []
        for transition in pending:
            self.on_transition(transition)

    def on_transition(self, msg: Transition) -> None:
        if self.specs is None:
            self.pending.append(msg)
            return
        # the store refuses a record whose key it holds with other content (append-only)
        if not self._rejected(transition_problem(msg, self.specs) or self.store.add_transition(
                message_to_record(msg, TRANSITION_FIELDS)), 'transition',
                f'transition (episode {msg.episode_id}, decision {msg.decision_index})'):
            self.diagnostics.counts['transition'] += 1
            self._maybe_learn(msg.batch_id)

    def on_episode(self, msg: EpisodeSummary) -> None:
        if not self._rejected(episode_problem(msg, self.specs, self.store.batches) or
                              self.store.add_episode(message_to_record(msg, EPISODE_FIELDS)),
                              'episode', f'episode {msg.episode_id}'):
            self.diagnostics.counts['episode'] += 1
            self._maybe_learn(msg.batch_id)

    @property
    def rejected(self) -> int:
        """How many transitions and episodes were refused so far."""
        return self.diagnostics.counts['rejected_transition'] + \
            self.diagnostics.counts['rejected_episode']

    def _count_refused_records(self) -> None:
        """Logged records refused (unusable lines, or refused by the checks)."""
        if self.store.refused:
            self.diagnostics.counts['rejected_record'] = self.store.refused

    def _rejected(self, problem: str, kind: str, what: str) -> bool:
        """Log and count a malformed message of ``kind``; it is never stored."""
        if problem:
            self.diagnostics.counts[f'rejected_{kind}'] += 1
            self.get_logger().warning(f'rejected {what}: {problem} [{self.rejected} so far]')
        return bool(problem)

    # -- learning ----------------------------------------------------------------------
    def _maybe_learn(self, batch_id: int) -> None:
        if self.specs is None or not self.learner.ready(batch_id):
            return  # no specs yet, an old batch (already learned) or data still in flight
        if batch_id > self.version:
            self.get_logger().warning(f'batch {batch_id} complete but batch {self.version} '
                                      'never was; learning from what is there')
        try:
            step = self.learner.step(self.specs, batch_id)
        except ValueError as error:  # bad data must not kill the node; the data stay logged
            self.get_logger().error(f'update for batch {batch_id} failed: {error}; keeping '
                                    f'policy version {self.version}')
            return
        self.diagnostics.seconds['learning'] += step.seconds
        self._count_refused_records()
        msg = policy_msg.to_msg(step.meta, step.arrays, step.version, self.task_name)
        msg.header.stamp = self.get_clock().now().to_msg()
        # published before its file is written (`mt_learner.batch_step`)
        self.policy_pub.publish(msg)
        self.learner.save(step)
        progress = LearnerProgress(iteration=step.version, episodes=step.episodes,
                                   dataset_sizes=step.sizes, greedy_return=step.greedy,
                                   mean_return=step.mean, update_seconds=step.seconds)
        progress.header.stamp = msg.header.stamp
        self.progress_pub.publish(progress)
        self.get_logger().info(step.summary())
        note = self.learner.start_note(batch_id)
        if note:
            self.get_logger().info(note)

    def destroy_node(self):
        self.learner.close()
        self.diagnostics.print_exit_line()
        return super().destroy_node()


def main(args=None) -> int:
    """``ros2 run mt_learner learner_node`` / ``python -m mt_learner.learner_node``."""
    return run_node(LearnerNode, 'mt_learner', args)


if __name__ == '__main__':
    sys.exit(main())
