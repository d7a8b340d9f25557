"""Node-level tests of mt_learner.learner_node: the real simulator, executor and learner nodes
in one process (a Context per test, bounded waits)."""
import csv
import json

import numpy as np
import pytest

from conftest import spin_until, task_sim_node

import rclpy  # the node tests need the built workspace: python scripts/run_tests.py
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from mt_msgs.msg import (EpisodeSummary, LearnerProgress, Policy as PolicyMsg, TaskTemplates,
                         Transition)

from mt_executor.executor_node import ExecutorNode
from mt_executor.tasks import make_task
from mt_learner import spec_msg
from mt_learner.learner_node import LearnerNode
from mt_learner.policy import Policy, read_policy_file
from mt_ros.topics import DATA_QOS, LATCHED_QOS as POLICY_QOS

TASK = dict(task='swingup1', episodes=2, balance_duration=0.5)


def learner(context, run_dir, settings=()):
    return LearnerNode(context=context, parameter_overrides=[
        Parameter('task', value=TASK['task']), Parameter('episodes', value=TASK['episodes']),
        Parameter('balance_duration', value=TASK['balance_duration']),
        Parameter('run_dir', value=str(run_dir)), *settings])


class Watcher:
    """Records /mt/policy and /mt/learner_progress; can inject transitions."""

    def __init__(self, context):
        self.node = Node('watcher', context=context)
        self.policies, self.progress = [], []
        self.node.create_subscription(PolicyMsg, '/mt/policy', self.policies.append, POLICY_QOS)
        self.node.create_subscription(LearnerProgress, '/mt/learner_progress',
                                      self.progress.append, 10)
        self.transitions = self.node.create_publisher(Transition, '/mt/transitions', DATA_QOS)


def wait_for_policies(executor, watcher, count):
    assert spin_until(executor, lambda: len(watcher.policies) >= count), \
        f'policies seen: {[p.version for p in watcher.policies]}'


def graph(context, run_dir, max_batches, settings=()):
    """Simulator, executor, learner and a watcher on one single-threaded executor."""
    task = make_task(TASK['task'], episodes=TASK['episodes'],
                     balance_duration=TASK['balance_duration'])
    sim = task_sim_node(context, task)
    executor_node = ExecutorNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in {**TASK, 'max_batches': max_batches,
                                           'wait_for_policy': True,
                                           'rollout_dir': str(run_dir)}.items()])
    node = learner(context, run_dir, settings)
    watcher = Watcher(context)
    executor = SingleThreadedExecutor(context=context)
    for n in (sim, executor_node, node, watcher.node):
        executor.add_node(n)
    return executor, (sim, executor_node, node, watcher)


def test_learner_publishes_a_policy_per_batch_and_the_executor_uses_it(context, tmp_path):
    origin = {'robot': {'name': 'pendulum1', 'link_mass': [1.0]}, 'task': {'c2': 0.025}}
    executor, (sim, executor_node, node, watcher) = graph(
        context, tmp_path, max_batches=2, settings=[
            Parameter('eta_exp', value=8.0), Parameter('policy_origin', value=json.dumps(origin))])
    try:
        wait_for_policies(executor, watcher, 2)
        assert [p.version for p in watcher.policies[:2]] == [1, 2]
        assert all(p.task == 'swingup1' for p in watcher.policies)
        assert spin_until(executor, lambda: len(watcher.progress) >= 2)
        assert watcher.progress[1].episodes == 6, '2 batches x (2 exploration + 1 greedy)'
        assert sum(watcher.progress[1].dataset_sizes) > sum(watcher.progress[0].dataset_sizes)

        with open(tmp_path / 'learning_curve.csv', newline='') as f:
            rows = list(csv.DictReader(f))
        assert [r['iteration'] for r in rows] == ['1', '2']
        assert (tmp_path / 'policy' / 'policy_0002.npz').exists()
        used = [Policy.load(tmp_path / 'policy' / f'policy_000{v}.npz').info['config']['eta_exp']
                for v in (1, 2)]
        assert used == [8.0, 8.0], 'the node learns with the settings it was given'
        assert read_policy_file(tmp_path / 'policy' / 'policy_0002.npz')[2] == \
            {'version': 2, 'task': 'swingup1', 'origin': origin}, 'what it was learned for'
        logged = (tmp_path / 'data' / 'transitions.jsonl').read_text().splitlines()
        assert len(logged) == len(node.store.transitions) > 0
        versions = {r['policy_version'] for r in node.store.transitions.values()
                    if r['batch_id'] == 1}
        assert versions == {1}, 'batch 1 ran with the policy learned from batch 0'
    finally:
        executor.shutdown()
        for n in (sim, executor_node, node, watcher.node):
            n.destroy_node()


def test_independent_starts_learn_apart_and_the_best_one_goes_on(context, tmp_path):
    """Two starts of two batches: the second begins from the initial distributions and its
    own data, after batch 3 the policy of the best greedy return of the better start is
    published, and the run goes on from it; a learner started again in the folder makes the
    same choice."""
    from mt_learner.policy_folder import PolicyFolder
    from mt_learner.run_store import RunStore
    from mt_learner.starts import learn_batch
    settings = [Parameter('independent_starts', value=2), Parameter('start_batches', value=2),
                Parameter('keep_policy_every', value=0)]
    executor, (sim, executor_node, node, watcher) = graph(context, tmp_path, max_batches=5,
                                                          settings=settings)
    try:
        wait_for_policies(executor, watcher, 5)
        folder = tmp_path / 'policy'
        published = {v: Policy.load(folder / f'policy_000{v}.npz') for v in range(1, 6)}
        assert not published[2].has_data.any(), 'start 1 begins from the initial Gaussians'
        assert published[1].has_data.any() and published[3].has_data.any()

        rows = {b: sum(not r['diverged'] for r in node.store.transitions.values()
                       if r['batch_id'] in b) for b in ((0,), (2,), (0, 1), (2, 3))}
        assert sum(published[3].info['n_support']) == rows[(2,)], 'start 1 forgets start 0'
        greedy = [node.store.batch_returns(b)[0] for b in range(4)]
        scores = [greedy[1], greedy[3]]  # batches 0 and 2 ran the initial distributions
        chosen = int(scores[1] > scores[0])
        kept = json.loads((folder / 'starts.json').read_text())
        assert kept['chosen'] == chosen and kept['scores'] == pytest.approx(scores)
        evaluated = published[1 + 2 * chosen]  # the policy that ran the kept start's best
        for p in range(evaluated.n_templates):
            assert (published[4].support(p) is None) == (evaluated.support(p) is None)
            if evaluated.support(p) is not None:
                np.testing.assert_array_equal(published[4].support(p)['q'],
                                              evaluated.support(p)['q'])
        mine = (0, 1) if chosen == 0 else (2, 3)
        four = sum(not r['diverged'] for r in node.store.transitions.values()
                   if r['batch_id'] == 4)
        assert sum(published[5].info['n_support']) == rows[mine] + four, \
            'after the choice: the kept start\'s batches and the later ones'

        again = learn_batch(RunStore(tmp_path), node.specs, node.config, node.seed, 3,
                            published[3], PolicyFolder(tmp_path, TASK['task']))
        np.testing.assert_array_equal(again.to_arrays()[1]['t0/q'],
                                      published[4].to_arrays()[1]['t0/q'])
    finally:
        executor.shutdown()
        for n in (sim, executor_node, node, watcher.node):
            n.destroy_node()


def test_malformed_transition_is_rejected_and_counted_and_resume_republishes(context,
                                                                             tmp_path):
    executor, (sim, executor_node, node, watcher) = graph(context, tmp_path, max_batches=1)
    try:
        assert spin_until(executor, lambda: len(watcher.policies) >= 1)
        bad = Transition(template_id=0, state=[0.0], params=[1.0, 2.0, 3.0])  # state too short
        unknown = Transition(template_id=99)
        # well-formed, but an episode that neither ends nor may go on would stop every update
        dead_end = Transition(template_id=0, state=[np.pi, 0.0], params=[1.0, 0.5, 0.5],
                              reward=-1.0, duration=0.5, terminal=False, next_allowed=[])
        for msg in (bad, unknown, dead_end):
            watcher.transitions.publish(msg)
        episodes = watcher.node.create_publisher(EpisodeSummary, '/mt/episodes', DATA_QOS)
        episodes.publish(EpisodeSummary(batch_id=5, episodes_in_batch=1, num_transitions=1,
                                        template_sequence=[42]))
        # bookkeeping the learner must not trust: a summary without transitions would
        # complete the batch at once, a huge batch id would wrap the policy version
        episodes.publish(EpisodeSummary(batch_id=1, episodes_in_batch=1, num_transitions=0))
        episodes.publish(EpisodeSummary(batch_id=2 ** 32 - 1, episodes_in_batch=1,
                                        num_transitions=1))
        assert spin_until(executor, lambda: node.rejected >= 6)
        assert node.version == 1, 'no update came from the strays'
        # the counts are on /diagnostics, as a warning of the learner
        reports = []
        watcher.node.create_subscription(DiagnosticArray, '/diagnostics', reports.append, 10)
        assert spin_until(executor, lambda: any(
            st.name.endswith('mt_learner') and st.level == DiagnosticStatus.WARN
            for r in reports for st in r.status), timeout=10.0)
        status = next(st for r in reversed(reports) for st in r.status
                      if st.name.endswith('mt_learner'))
        values = {kv.key: int(kv.value) for kv in status.values if not kv.key.endswith('_s')}
        assert values['rejected_transition'] == 3 and values['rejected_episode'] == 3
        stored = len(node.store.transitions)
    finally:
        executor.remove_node(node)
        node.destroy_node()

    # A new learner in the same run folder: the data and the policy version survive.
    again = learner(context, tmp_path)
    late = Watcher(context)
    executor.add_node(again)
    executor.add_node(late.node)
    try:
        assert len(again.store.transitions) == stored
        assert again.version == 1
        assert spin_until(executor, lambda: len(late.policies) >= 1), \
            'the resumed learner re-publishes its newest policy (transient local)'
        assert late.policies[-1].version == 1
    finally:
        executor.shutdown()
        for n in (sim, executor_node, again, watcher.node, late.node):
            n.destroy_node()


def test_learner_keeps_transitions_until_the_template_specs_come_and_refuses_wrong_ones(
        context, tmp_path):
    node = learner(context, tmp_path)
    source = Node('specs_source', context=context)
    transitions = source.create_publisher(Transition, '/mt/transitions', DATA_QOS)
    templates = source.create_publisher(TaskTemplates, '/mt/templates', POLICY_QOS)
    executor = SingleThreadedExecutor(context=context)
    for n in (node, source):
        executor.add_node(n)
    task = make_task(TASK['task'], episodes=TASK['episodes'])
    specs = task.template_specs()
    nxt = [3, 5]  # after m0: the negative peak or the balancer
    good = Transition(template_id=0, state=[np.pi, 0.0], params=list(specs[0].init_mean),
                      reward=-1.0, duration=0.5, next_position=[3.0], next_velocity=[0.1],
                      next_last_effort=[0.0], next_allowed=nxt,
                      next_states=[-3.0, 0.1] + [-3.0, 0.1])
    try:
        assert spin_until(executor, lambda: transitions.get_subscription_count() > 0
                          and templates.get_subscription_count() > 0)
        transitions.publish(good)
        assert spin_until(executor, lambda: len(node.pending) == 1)
        assert not node.store.transitions, 'nothing is stored before the specs say what it is'
        for wrong in (spec_msg.to_msg('swingup2', 0.2, make_task('swingup2').template_specs()),
                      spec_msg.to_msg(TASK['task'], 0.5, specs)):  # another task, another beta
            templates.publish(wrong)
            executor.spin_once(timeout_sec=0.2)
        assert node.specs is None
        templates.publish(spec_msg.to_msg(TASK['task'], 0.2, specs))
        assert spin_until(executor, lambda: node.specs is not None)
        assert len(node.store.transitions) == 1 and not node.pending and node.rejected == 0
        record = next(iter(node.store.transitions.values()))
        assert record['next_states'] == [-3.0, 0.1, -3.0, 0.1]
    finally:
        executor.shutdown()
        for n in (node, source):
            n.destroy_node()


def test_a_resumed_learner_takes_its_version_from_the_curve_even_after_a_gap(context, tmp_path):
    from mt_learner.policy import Policy, read_policy_file
    task = make_task(TASK['task'], episodes=TASK['episodes'])
    # two updates, the second after a gap in batch ids: versions 1 and 5
    (tmp_path / 'learning_curve.csv').write_text(
        'iteration,episodes,greedy_return,mean_return,wall_s\n1,3,-9,-9,1.0\n5,6,-9,-9,2.0\n')
    (tmp_path / 'policy').mkdir()
    Policy.initial(task.template_specs()).save(tmp_path / 'policy' / 'policy_0005.npz',
                                               version=5, task=TASK['task'])
    node = learner(context, tmp_path)
    watcher = Watcher(context)
    executor = SingleThreadedExecutor(context=context)
    for n in (node, watcher.node):
        executor.add_node(n)
    try:
        assert node.version == 5
        assert spin_until(executor, lambda: len(watcher.policies) >= 1)
        assert watcher.policies[-1].version == 5
    finally:
        executor.shutdown()
        for n in (node, watcher.node):
            n.destroy_node()


def test_a_list_setting_is_an_integer_array_parameter(context, tmp_path):
    """template_n_min (a list) is an integer array parameter: by default [0] (n_min for every
    template); set, it reaches the learner's settings; a bad entry stops the node with a
    message that names it."""
    node = learner(context, tmp_path / 'a')
    assert node.get_parameter('template_n_min').type_ == Parameter.Type.INTEGER_ARRAY
    assert node.config.for_template(1).n_min == node.config.n_min
    node.destroy_node()
    base = [Parameter('task', value=TASK['task']), Parameter('run_dir', value=str(tmp_path / 'b'))]
    node = LearnerNode(context=context, parameter_overrides=[
        *base, Parameter('template_n_min', value=[0, 100])])
    assert node.config.template_n_min == (0, 100)
    assert node.config.for_template(1).n_min == 100
    assert node.config.for_template(0).n_min == node.config.n_min
    node.destroy_node()
    with pytest.raises(SystemExit, match='template_n_min entries must be 0'):
        LearnerNode(context=context, parameter_overrides=[
            *base, Parameter('template_n_min', value=[1])])


def test_a_resumed_learner_refuses_edited_log_lines_and_bad_values_and_goes_on(context,
                                                                               tmp_path):
    """Issue 44, case 5: lines of data/transitions.jsonl edited before --resume (a state one
    value too long, a NaN or 1e308 reward, next_allowed [3, 42], next_states one value short)
    and a live transition with state [1e300, 1e300] are refused and counted; the next update
    learns from the rest (it used to fail every time, crash, or learn wrong values)."""
    from mt_learner.batch_step import BatchLearner
    from mt_learner.config import LearnerConfig
    task = make_task(TASK['task'], episodes=TASK['episodes'],
                     balance_duration=TASK['balance_duration'])
    specs = task.template_specs()
    first = BatchLearner(tmp_path, TASK['task'], LearnerConfig(), seed=0)
    for batch in initial_batches(task, 2):  # batch 0 learned, batch 1 complete: stopped between
        log(first.store, *batch)
    first.save(first.step(specs, 0))
    learned = sum(not r['diverged'] for r in first.store.transitions.values())
    first.close()
    path = tmp_path / 'data' / 'transitions.jsonl'
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    going_on = [i for i, r in enumerate(lines) if r['batch_id'] == 0 and r['next_allowed']]
    edits = [lambda r: {'state': r['state'] + [0.0]}, lambda r: {'reward': float('nan')},
             lambda r: {'reward': 1e308}, lambda r: {'next_allowed': [3, 42]},
             lambda r: {'next_states': r['next_states'][:-1]}]
    for i, edit in zip(going_on, edits):
        lines[i].update(edit(lines[i]))
    path.write_text(''.join(json.dumps(r) + '\n' for r in lines))

    node = learner(context, tmp_path)
    watcher = Watcher(context)
    templates = watcher.node.create_publisher(TaskTemplates, '/mt/templates', POLICY_QOS)
    executor = SingleThreadedExecutor(context=context)
    for n in (node, watcher.node):
        executor.add_node(n)
    try:
        assert node.version == 1
        assert spin_until(executor, lambda: watcher.transitions.get_subscription_count() > 0)
        watcher.transitions.publish(Transition(
            batch_id=1, episode_id=99, template_id=0, state=[1e300, 1e300],
            params=list(specs[0].init_mean), reward=-1.0, duration=0.5, next_allowed=[3, 5],
            next_states=[0.0] * 4))
        templates.publish(spec_msg.to_msg(TASK['task'], 0.2, specs))
        assert spin_until(executor, lambda: any(p.version == 2 for p in watcher.policies)), \
            'the update after batch 1 learns from the rest'
        assert node.diagnostics.counts['rejected_record'] == len(edits)
        assert node.diagnostics.counts['rejected_transition'] == 1
        rejected = [json.loads(line) for line in
                    (tmp_path / 'data' / 'rejected.jsonl').read_text().splitlines()]
        assert len(rejected) == len(edits) and all(r['reason'] for r in rejected)
        assert sum(node.policy.info['n_support']) == learned - len(edits)
        assert len(curve_rows(tmp_path)) == 2
    finally:
        executor.shutdown()
        for n in (node, watcher.node):
            n.destroy_node()


def initial_batches(task, count):
    """The messages (transitions, episodes) of batches 0 .. count - 1, collected with the
    initial policy on the in-process simulator."""
    from mt_executor.messages import episode_to_msg, transition_to_msg
    from mt_executor.rollout import BatchRollout, InitialPolicy, batch_rng
    from mt_run.pure_loop import collect
    from mt_sim.batch import BatchSim
    from mt_sim.robots import make_robot
    sim = BatchSim(make_robot(task.robot, torque_limit=tuple(task.torque_limit)),
                   task.batch_size(), task.control_period, 4)
    for batch in range(count):
        rollout = collect(sim, BatchRollout(task, InitialPolicy(task), task.episode_specs(),
                                            batch_rng(0, batch), batch_id=batch,
                                            first_episode_id=batch * task.batch_size()))
        yield ([transition_to_msg(t) for t in rollout.pop_transitions()],
               [episode_to_msg(e) for e in rollout.pop_episodes()])


def log(store, transitions, episodes):
    """Log the messages in ``store`` as the learner node does."""
    from mt_learner.run_store import EPISODE_FIELDS, TRANSITION_FIELDS, message_to_record
    for msg in transitions:
        store.add_transition(message_to_record(msg, TRANSITION_FIELDS))
    for msg in episodes:
        store.add_episode(message_to_record(msg, EPISODE_FIELDS))


def test_a_logged_batch_is_learned_before_a_later_one_that_came_before_the_specs(
        context, tmp_path):
    """A resumed learner with batch 0 complete on disk, not learned, receives all of batch 1
    before the executor's template specs (discovery order under load): it learns batch 0,
    then batch 1, in order (it used to learn batch 1 first and skip batch 0)."""
    from mt_learner.run_store import RunStore
    task = make_task(TASK['task'], episodes=TASK['episodes'],
                     balance_duration=TASK['balance_duration'])
    logged, (later, later_episodes) = initial_batches(task, 2)
    store = RunStore(tmp_path)
    log(store, *logged)
    store.close()
    node = learner(context, tmp_path)
    watcher = Watcher(context)
    episodes = watcher.node.create_publisher(EpisodeSummary, '/mt/episodes', DATA_QOS)
    templates = watcher.node.create_publisher(TaskTemplates, '/mt/templates', POLICY_QOS)
    executor = SingleThreadedExecutor(context=context)
    for n in (node, watcher.node):
        executor.add_node(n)
    try:
        assert spin_until(executor, lambda: watcher.transitions.get_subscription_count() > 0
                          and episodes.get_subscription_count() > 0)
        for msg in later:
            watcher.transitions.publish(msg)
        for msg in later_episodes:
            episodes.publish(msg)
        assert spin_until(executor, lambda: len(node.pending) == len(later)
                          and len(node.store.episodes) == 2 * len(later_episodes))
        templates.publish(spec_msg.to_msg(TASK['task'], 0.2, task.template_specs()))
        assert spin_until(executor, lambda: len(watcher.progress) >= 2)
        assert [p.iteration for p in watcher.progress] == [1, 2]
        rows = curve_rows(tmp_path)
        assert [(row['iteration'], row['episodes']) for row in rows] == [('1', '3'), ('2', '6')], \
            'a row counts the episodes up to its batch, not those logged already'
    finally:
        executor.shutdown()
        for n in (node, watcher.node):
            n.destroy_node()


def curve_rows(run_dir):
    with open(run_dir / 'learning_curve.csv', newline='') as f:
        return list(csv.DictReader(f))
