"""The learner node: SMDP transitions in, a new policy after every complete batch out.

Subscribes /mt/transitions and /mt/episodes; keeps one data set H^p per motion template
(everything received is logged to the run folder at once, see `run_store`); when all
episodes of a batch and all their transitions have arrived, runs optimized LAWER
(`mt_learner.learn`, through `mt_learner.starts.learn_batch`: with independent starts it
learns from the current start's batches only, and after the last start publishes the
best one's policy) and publishes the next policy version on /mt/policy (reliable,
transient local: a late executor still gets it) plus /mt/learner_progress. Each policy is
also written to run_dir/policy/policy_NNNN.npz and the learning curve to
run_dir/learning_curve.csv. Started in an existing run folder it resumes: it reloads the
logged transitions and re-publishes the newest policy.

What the template ids mean (state sizes, parameter boxes, initial Gaussians) arrives from the
executor on /mt/templates (latched); the learner imports nothing of the executor's tasks.
Transitions that arrive before it wait in memory.
"""
from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np
from rclpy.node import Node
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from mt_msgs.msg import (EpisodeSummary, LearnerProgress, Policy as PolicyMsg, TaskTemplates,
                         Transition)

from mt_ros import topics
from mt_ros.diagnostics import Diagnostics
from mt_ros.spin import run_node

from mt_learner import policy_msg, spec_msg
from mt_learner.curve import append_row, read_curve, start_curve
from mt_learner.config import SETTINGS, LearnerConfig, Setting, config_from_parameters
from mt_learner.policy import Policy, read_policy_file
from mt_learner.policy_folder import PolicyFolder
from mt_learner.run_store import EPISODE_FIELDS, TRANSITION_FIELDS, RunStore, message_to_record
from mt_learner.starts import Starts, learn_batch



def _descriptor(setting: Setting, default) -> ParameterDescriptor:
    d = ParameterDescriptor(read_only=True, description=setting.description)
    if setting.choices:
        d.additional_constraints = f'one of: {", ".join(setting.choices)}'
    elif isinstance(default, int) and not isinstance(default, bool):
        d.integer_range = [IntegerRange(from_value=int(setting.low), to_value=int(setting.high),
                                        step=1)]
    elif isinstance(default, float):
        d.floating_point_range = [FloatingPointRange(from_value=float(setting.low),
                                                     to_value=float(setting.high), step=0.0)]
    return d


MAX_BATCH = 2 ** 31  #: batch ids at or above this are refused (the version would wrap)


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
        self.config = self._declare_learner_config()
        self.specs = None  # from /mt/templates
        self.pending: list[Transition] = []  # transitions that came before the specs
        self.run_dir = pathlib.Path(run_dir or f'runs/{self.task_name}-learner').resolve()
        self.policies = PolicyFolder(self.run_dir, self.task_name, self.keep_policy_every)
        self.store = RunStore(self.run_dir, log=self.get_logger().warning)
        start_curve(self.run_dir)
        self.learned = read_curve(self.run_dir)
        # the newest row's version (after a gap in batch ids it is more than the row count)
        self.version = int(self.learned[-1]['iteration']) if self.learned else 0
        self.wall_offset = float(self.learned[-1]['wall_s']) if self.learned else 0.0
        self.started = time.monotonic()
        self.policy: Policy | None = None
        self.diagnostics = Diagnostics(
            self, ('rejected_transition', 'rejected_episode', 'rejected_templates'),
            lambda: f'policy version {self.version}' + ('' if self.specs else ', no specs yet'))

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
        values = {name: self.declare_parameter(name, getattr(base, name),
                                               _descriptor(SETTINGS[name], getattr(base, name))
                                               ).value
                  for name in SETTINGS}
        try:
            return config_from_parameters(values, self.flat, self.beta)
        except ValueError as error:
            raise SystemExit(f'bad learner parameter: {error}') from None

    # -- persistence -------------------------------------------------------------------
    def _republish_latest(self) -> None:
        path = self.policies.path(self.version)
        try:
            meta, arrays, _ = read_policy_file(path)
            self.policy = Policy.from_arrays(meta, arrays)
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
        pending, self.pending = self.pending, []
        for transition in pending:
            self.on_transition(transition)
        for batch_id in sorted(self.store.batches):
            self._maybe_learn(batch_id)

    def on_transition(self, msg: Transition) -> None:
        if self.specs is None:
            self.pending.append(msg)
            return
        if not self._rejected(self._check_transition(msg), 'transition',
                              f'transition (episode {msg.episode_id}, decision '
                              f'{msg.decision_index})'):
            self.store.add_transition(message_to_record(msg, TRANSITION_FIELDS))
            self.diagnostics.counts['transition'] += 1
            self._maybe_learn(msg.batch_id)

    def on_episode(self, msg: EpisodeSummary) -> None:
        if not self._rejected(self._check_episode(msg), 'episode', f'episode {msg.episode_id}'):
            self.store.add_episode(message_to_record(msg, EPISODE_FIELDS))
            self.diagnostics.counts['episode'] += 1
            self._maybe_learn(msg.batch_id)

    @property
    def rejected(self) -> int:
        """How many transitions and episodes were refused so far."""
        return self.diagnostics.counts['rejected_transition'] + \
            self.diagnostics.counts['rejected_episode']

    def _rejected(self, problem: str, kind: str, what: str) -> bool:
        """Log and count a malformed message of ``kind``; it is never stored."""
        if problem:
            self.diagnostics.counts[f'rejected_{kind}'] += 1
            self.get_logger().warning(f'rejected {what}: {problem} [{self.rejected} so far]')
        return bool(problem)

    def _check_episode(self, msg: EpisodeSummary) -> str:
        if msg.episodes_in_batch == 0:
            return 'episodes_in_batch is 0'
        if msg.num_transitions == 0:
            return 'an episode has at least one transition; this one announces none'
        if msg.batch_id >= MAX_BATCH:
            return f'batch id {msg.batch_id} is implausible (>= {MAX_BATCH})'
        announced = self.store.batches.get(msg.batch_id)
        if announced is not None and announced.expected_episodes not in (0,
                                                                        msg.episodes_in_batch):
            return (f'episodes_in_batch {msg.episodes_in_batch}, but batch {msg.batch_id} '
                    f'announced {announced.expected_episodes}')
        if self.specs is not None and any(p >= len(self.specs) for p in msg.template_sequence):
            return f'template_sequence {list(msg.template_sequence)} names an unknown template'
        if not np.isfinite(msg.episode_return):
            return 'non-finite episode_return'
        return ''

    def _check_transition(self, msg: Transition) -> str:
        specs = self.specs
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

    # -- learning ----------------------------------------------------------------------
    def _maybe_learn(self, batch_id: int) -> None:
        if (self.specs is None or batch_id < self.version
                or not self.store.batch_complete(batch_id)):
            return  # no specs yet, an old batch (already learned) or data still in flight
        if batch_id > self.version:
            self.get_logger().warning(f'batch {batch_id} complete but batch {self.version} '
                                      'never was; learning from what is there')
        started = time.monotonic()
        try:
            self.policy = learn_batch(self.store, self.specs, self.config, self.seed, batch_id,
                                      self.policy, self.policies)
        except ValueError as error:  # bad data must not kill the node; the data stay logged
            self.get_logger().error(f'update for batch {batch_id} failed: {error}; keeping '
                                    f'policy version {self.version}')
            return
        seconds = time.monotonic() - started
        self.diagnostics.seconds['learning'] += seconds
        self.version = batch_id + 1
        meta, arrays = self.policy.to_arrays()
        msg = policy_msg.to_msg(meta, arrays, self.version, self.task_name)
        msg.header.stamp = self.get_clock().now().to_msg()
        # Published before its file is written: the executor starts the next batch while
        # this process deflates the file on the other core. The curve row still follows the
        # file, so a learner that dies in between resumes at the previous version and
        # learns this one again from the same data and seed (the same policy).
        self.policy_pub.publish(msg)
        greedy, mean = self.store.batch_returns(batch_id)
        # the batch's greedy episode evaluated the policy it ran with: the best so far?
        self.policies.record(self.store.batch_policy_version(batch_id), greedy)
        self.policies.save(meta, arrays, self.version)

        wall = self.wall_offset + time.monotonic() - self.started
        append_row(self.run_dir, self.version, self.store.num_episodes(), greedy, mean, wall)
        sizes = self.policy.info.get('n_support', [])
        progress = LearnerProgress(iteration=self.version, episodes=self.store.num_episodes(),
                                   dataset_sizes=sizes, greedy_return=greedy,
                                   mean_return=mean, update_seconds=seconds)
        progress.header.stamp = msg.header.stamp
        self.progress_pub.publish(progress)
        with open(self.run_dir / 'timing.jsonl', 'a') as f:
            f.write(json.dumps({'iteration': self.version, 'update_s': round(seconds, 3),
                                'sizes': sizes}) + '\n')
        self.get_logger().info(f'policy {self.version}: greedy return {greedy:.2f}, exploration '
                               f'mean {mean:.2f}, data {sizes}, update {seconds:.1f} s')
        starts = Starts.of(self.config)
        if starts.ends_start(batch_id):
            start = starts.start_of(batch_id)
            kept = self.policies.starts() if start + 1 == starts.count else None
            self.get_logger().info(
                f'independent start {start} ended; ' + (f'start {start + 1} begins from the '
                'initial distributions' if kept is None else f'start {kept["chosen"]} is kept, '
                'its best policy published (best greedy returns of the starts: '
                f'{", ".join("none" if v is None else f"{v:.2f}" for v in kept["scores"])})'))

    def destroy_node(self):
        self.store.close()
        self.diagnostics.print_exit_line()
        return super().destroy_node()


def main(args=None) -> int:
    """``ros2 run mt_learner learner_node`` / ``python -m mt_learner.learner_node``."""
    return run_node(LearnerNode, 'mt_learner', args)


if __name__ == '__main__':
    sys.exit(main())
