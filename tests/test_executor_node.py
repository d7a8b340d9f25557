"""Node-level tests of mt_executor.executor_node against the real simulator node.

In-process: one Context per test, the simulator node, the executor node and a stand-in
learner (records /mt/transitions and /mt/episodes, publishes /mt/policy) on one executor;
every wait is bounded. Needs the built workspace: `python scripts/run_tests.py
tests/test_executor_node.py`.
"""
import dataclasses
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from conftest import spin_until, task_sim_node

import rclpy  # the node tests need the built workspace: python scripts/run_tests.py
import mt_msgs  # noqa: F401

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from mt_msgs.msg import EpisodeSummary, Policy as PolicyMsg, Transition  # noqa: E402

from mt_executor.executor_node import ExecutorNode  # noqa: E402
from mt_ros.topics import (DATA_QOS as TRANSITION_QOS, EPISODE_QOS,  # noqa: E402
                           LATCHED_QOS as POLICY_QOS)
from mt_executor.tasks import make_task  # noqa: E402

TASK = dict(task='swingup1', episodes=2, balance_duration=0.3)


def make_policy_msg(task, version, m0_mean=None, task_name=None):
    """A valid learned-policy message: the initial Gaussians, m0's mean replaced."""
    from mt_learner import policy_msg
    from mt_learner.policy import Policy
    specs = task.template_specs()
    if m0_mean is not None:
        specs[0] = dataclasses.replace(specs[0], init_mean=np.asarray(m0_mean, dtype=float))
    meta, arrays = Policy.initial(specs).to_arrays()
    return policy_msg.to_msg(meta, arrays, version, task_name or task.name)


class Graph:
    """Simulator + executor + stand-in learner on one single-threaded executor."""

    def __init__(self, context, **executor_params):
        params = {**TASK, 'wait_for_policy': False, 'max_batches': 1, **executor_params}
        task_params = {k: v for k, v in params.items() if k in ('episodes', 'balance_duration')}
        self.task = make_task(params['task'], **task_params)
        self.sim = task_sim_node(context, self.task, control_period=self.task.control_period)
        self.node = ExecutorNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        self.learner = Node('fake_learner', context=context)
        self.transitions, self.episodes = [], []
        self.learner.create_subscription(Transition, '/mt/transitions', self.transitions.append,
                                         TRANSITION_QOS)
        self.learner.create_subscription(EpisodeSummary, '/mt/episodes', self.episodes.append,
                                         EPISODE_QOS)
        self.policy_pub = self.learner.create_publisher(PolicyMsg, '/mt/policy', POLICY_QOS)
        self.executor = SingleThreadedExecutor(context=context)
        for n in (self.sim, self.node, self.learner):
            self.executor.add_node(n)

    def spin_until(self, predicate, **kwargs):
        return spin_until(self.executor, predicate, **kwargs)

    def episodes_of(self, batch):
        return [e for e in self.episodes if e.batch_id == batch]

    def publish_policy(self, msg):
        assert self.spin_until(lambda: self.policy_pub.get_subscription_count() > 0)
        self.policy_pub.publish(msg)

    def close(self):
        self.executor.shutdown()
        for n in (self.sim, self.node, self.learner):
            n.destroy_node()


@pytest.fixture
def graph_factory(context):
    made = []

    def make(**params):
        g = Graph(context, **params)
        made.append(g)
        return g
    yield make
    for g in made:
        g.close()


def greedy_m0(graph, batch):
    [greedy] = [e for e in graph.episodes_of(batch) if e.greedy]
    assert greedy.template_sequence[0] == 0
    k = graph.task.templates[0].num_params
    return np.asarray(greedy.params[:k])


def test_batch_against_the_simulator_ends_in_the_expected_numbers(graph_factory, tmp_path):
    g = graph_factory(rollout_dir=str(tmp_path), seed=4)
    B = g.task.batch_size()
    assert g.spin_until(g.node.finished.done), 'the executor did not finish'
    assert g.node.finished.result() == 0
    assert g.spin_until(lambda: len(g.episodes) == B and
                        len(g.transitions) == sum(e.num_transitions for e in g.episodes))
    g.executor.spin_once(timeout_sec=0.2)  # nothing more arrives: the evaluation is not published
    assert len(g.episodes) == B == 3
    assert sorted(e.env_index for e in g.episodes) == list(range(B))
    assert all(e.batch_id == 0 and e.episodes_in_batch == B for e in g.episodes)
    assert len(g.transitions) == sum(e.num_transitions for e in g.episodes)
    for e in g.episodes:
        mine = sorted((t for t in g.transitions if t.episode_id == e.episode_id),
                      key=lambda t: t.decision_index)
        assert [t.template_id for t in mine] == list(e.template_sequence)
        assert mine[-1].terminal and not any(t.terminal for t in mine[:-1])
        assert list(e.template_sequence)[-1] == 5 and not e.diverged
        ret = sum(np.exp(-0.2 * t.start_time) * t.reward for t in mine)
        assert e.episode_return == pytest.approx(ret)
        assert all(t.policy_version == 0 for t in mine)
    np.testing.assert_allclose(greedy_m0(g, 0), g.task.templates[0].init_mean)
    # the evaluation after the last batch writes the greedy rollout and its summary
    lines = (tmp_path / 'greedy_rollout.csv').read_text().splitlines()
    assert lines[0] == 't,template,q1,dq1,u1' and len(lines) > 10
    evaluation = json.loads((tmp_path / 'evaluation.json').read_text())
    assert evaluation['policy_version'] == 0 and evaluation['template_names'][5] == 'm5'
    assert set(evaluation['conditions']) == {'start'}
    start = evaluation['conditions']['start']
    assert start['template_sequence'][0] == 0 and isinstance(start['balanced'], bool)
    assert len(start['final_q']) == 1 and len(start['max_abs_u']) == 1
    assert start['max_abs_u'][0] <= 3.0 + 1e-9


def test_a_new_policy_changes_the_parameters_chosen(graph_factory):
    g = graph_factory(max_batches=2, wait_for_policy=True, policy_timeout=15.0)
    B = g.task.batch_size()
    assert g.spin_until(lambda: len(g.episodes_of(0)) == B), 'batch 0 did not finish'
    assert g.node.batch_id == 1 and g.node.phase == 'waiting'  # waits for version 1
    new_mean = [2.0, 0.6, 0.3]
    g.publish_policy(make_policy_msg(g.task, 1, m0_mean=new_mean))
    assert g.spin_until(lambda: len(g.episodes_of(1)) == B), 'batch 1 did not finish'
    assert g.node.policy_version == 1
    np.testing.assert_allclose(greedy_m0(g, 0), g.task.templates[0].init_mean)
    np.testing.assert_allclose(greedy_m0(g, 1), new_mean)
    assert {t.policy_version for t in g.transitions if t.batch_id == 1} == {1}
    assert {e.policy_version for e in g.episodes_of(1)} == {1}


def test_with_a_policy_lag_batch_k_runs_with_version_k_minus_1_even_when_newer_ones_came(
        graph_factory):
    g = graph_factory(max_batches=3, wait_for_policy=True, policy_timeout=15.0, policy_lag=1)
    B = g.task.batch_size()
    means = {1: [2.0, 0.6, 0.3], 2: [2.5, 0.5, 0.4], 3: [1.5, 0.7, 0.35]}
    for v in (1, 2):  # both in before batch 2 starts: the batches must not take the newest
        g.publish_policy(make_policy_msg(g.task, v, m0_mean=means[v]))
        assert g.spin_until(lambda: g.node.policy_version == v), f'version {v} not accepted'
    assert g.spin_until(lambda: len(g.episodes_of(2)) == B), 'batch 2 did not finish'
    init = g.task.templates[0].init_mean
    for batch, version, mean in ((0, 0, init), (1, 0, init), (2, 1, means[1])):
        np.testing.assert_allclose(greedy_m0(g, batch), mean)
        assert {t.policy_version for t in g.transitions if t.batch_id == batch} == {version}
    # the evaluation waits for the final version (3 = max_batches), however many lag
    assert g.node.phase == 'waiting' and not g.node.finished.done()
    g.publish_policy(make_policy_msg(g.task, 3, m0_mean=means[3]))
    assert g.spin_until(g.node.finished.done), 'the executor did not finish'
    assert g.node.evaluation['policy_version'] == 3
    np.testing.assert_allclose(g.node.evaluation['conditions']['start']['params'][0], means[3])


def test_a_malformed_policy_is_rejected_and_the_previous_one_stays(graph_factory, capfd):
    # resuming at batch 1: the executor waits for the learner's policy version 1 first
    g = graph_factory(first_batch=1, max_batches=2, wait_for_policy=True, policy_timeout=1.0)
    B = g.task.batch_size()
    good_mean = [2.5, 0.5, 0.4]
    g.publish_policy(make_policy_msg(g.task, 1, m0_mean=good_mean))
    assert g.spin_until(lambda: len(g.episodes_of(1)) == B), 'batch 1 did not finish'
    np.testing.assert_allclose(greedy_m0(g, 1), good_mean)

    broken = make_policy_msg(g.task, 2)
    broken.arrays[0].data = broken.arrays[0].data[:-1]  # shape and data disagree
    bad_json = make_policy_msg(g.task, 2)
    bad_json.meta_json = '{"format": '
    for i, msg in enumerate([broken, make_policy_msg(g.task, 2, task_name='balance2'), bad_json]):
        g.policy_pub.publish(msg)  # depth 1: one at a time
        assert g.spin_until(lambda: len(g.node.rejected_policies) == i + 1), f'message {i}'
    reasons = g.node.rejected_policies
    assert 'values for shape' in reasons[0]
    assert "task 'balance2'" in reasons[1]
    assert 'JSON' in reasons[2]
    assert g.node.policy_version == 1
    # no valid version 2 comes: after policy_timeout the evaluation runs with version 1
    assert g.spin_until(g.node.finished.done), 'the executor did not finish'
    assert g.node.evaluation['policy_version'] == 1
    np.testing.assert_allclose(g.node.evaluation['conditions']['start']['params'][0], good_mean)
    err = capfd.readouterr().err
    assert 'rejected policy version 2' in err and 'keeping version 1' in err


def test_replay_of_a_saved_policy_runs_greedy_episodes_only(graph_factory, tmp_path):
    from mt_learner.policy import Policy, write_policy_file
    task = make_task('swingup1', episodes=2, balance_duration=0.3)
    specs = task.template_specs()
    specs[0] = dataclasses.replace(specs[0], init_mean=np.array([3.0, 0.4, 0.5]))
    meta, arrays = Policy.initial(specs).to_arrays()
    path = tmp_path / 'policy_0007.npz'
    write_policy_file(path, meta, arrays, version=7, task='swingup1')
    g = graph_factory(policy_file=str(path), max_batches=0, rollout_dir=str(tmp_path))
    assert g.spin_until(g.node.finished.done), 'the executor did not finish'
    assert g.node.finished.result() == 0 and g.episodes == []
    evaluation = json.loads((tmp_path / 'evaluation.json').read_text())
    assert evaluation['policy_version'] == 7
    np.testing.assert_allclose(evaluation['conditions']['start']['params'][0], [3.0, 0.4, 0.5])
    assert (tmp_path / 'greedy_rollout.csv').exists()


def test_a_replayed_policy_learned_for_another_robot_is_warned_about(graph_factory, tmp_path,
                                                                    capfd):
    """The executor's policy_file: one warning line naming what differs from the run's
    policy_origin (the launcher sets it); a file or run that records none gets a note."""
    from mt_executor.policy_check import policy_origin
    from mt_learner.policy import Policy, write_policy_file
    from mt_sim.robots import robot_from_parameters
    task = make_task('swingup1', episodes=2, balance_duration=0.3)
    meta, arrays = Policy.initial(task.template_specs()).to_arrays()
    here = policy_origin(task, robot_from_parameters(task.robot, {'torque_limit': [3.0]}))
    learned = json.loads(json.dumps(here))
    learned['robot']['link_mass'] = [1.5]
    path = tmp_path / 'heavy.npz'
    write_policy_file(path, meta, arrays, version=2, task='swingup1', origin=learned)
    g = graph_factory(policy_file=str(path), max_batches=0, policy_origin=json.dumps(here))
    assert g.spin_until(g.node.finished.done) and g.node.finished.result() == 0
    err = capfd.readouterr().err
    assert f'replaying {path}, learned for another robot or task setting: link_mass [1.5] ' \
        '(here [1.0])' in err
    write_policy_file(path, meta, arrays, version=2, task='swingup1')  # records none
    graph_factory(policy_file=str(path), max_batches=0, policy_origin=json.dumps(here))
    assert f'{path} does not record the robot and task it was learned for' in \
        capfd.readouterr().err
    graph_factory(policy_file=str(path), max_batches=0)  # started without a launcher
    assert 'this run does not say which robot and task it is (no policy_origin)' in \
        capfd.readouterr().err


def test_the_first_batch_waits_for_the_learner_not_for_any_subscriber(context):
    g = Graph(context, wait_for_policy=True, policy_timeout=60.0)
    monitor = Node('monitor', context=context)  # subscribes to the transitions and episodes
    seen = []
    monitor.create_subscription(Transition, '/mt/transitions', seen.append, TRANSITION_QOS)
    monitor.create_subscription(EpisodeSummary, '/mt/episodes', seen.append, EPISODE_QOS)
    g.executor.add_node(monitor)
    g.executor.remove_node(g.learner)
    g.learner.destroy_node()  # only the monitor listens now
    try:
        g.spin_until(lambda: False, timeout=3.0)
        assert g.node.batch_log == [] and not seen, 'batch 0 ran before a learner listened'
        g.learner = Node('late_learner', context=context)
        g.learner.create_subscription(Transition, '/mt/transitions', g.transitions.append,
                                      TRANSITION_QOS)
        g.learner.create_subscription(EpisodeSummary, '/mt/episodes', g.episodes.append,
                                      EPISODE_QOS)
        g.policy_pub = g.learner.create_publisher(PolicyMsg, '/mt/policy', POLICY_QOS)
        g.executor.add_node(g.learner)
        assert g.spin_until(lambda: len(g.episodes) == g.task.batch_size()), \
            'batch 0 did not start once the learner listened'
    finally:
        monitor.destroy_node()
        g.close()


#: a learner in a process of its own, busy for 3 s when the batch begins (as with an update
#: in an --overlap run), counting what it got; it publishes /mt/policy: it counts as a learner
SLOW_LEARNER = """
import json, sys, time
import rclpy
from mt_msgs.msg import EpisodeSummary, Policy, Transition
from mt_ros import topics
rclpy.init()
node = rclpy.create_node('slow_learner')
node.create_publisher(Policy, 'mt/policy', topics.LATCHED_QOS)
keys, announced = set(), {}

def on_transition(msg):
    if not keys:
        time.sleep(3.0)  # busy for a while, as with an update
    keys.add((msg.batch_id, msg.episode_id, msg.decision_index))

def on_episode(msg):
    announced[msg.episode_id] = msg.num_transitions

node.create_subscription(Transition, 'mt/transitions', on_transition, topics.DATA_QOS)
node.create_subscription(EpisodeSummary, 'mt/episodes', on_episode, topics.DATA_QOS)
print('ready', flush=True)
idle = time.monotonic()
while time.monotonic() < idle + 20 and not (
        len(announced) == int(sys.argv[1]) and len(keys) == sum(announced.values())):
    before = len(keys) + len(announced)
    rclpy.spin_once(node, timeout_sec=0.1)
    if len(keys) + len(announced) > before:
        idle = time.monotonic()
print(json.dumps({'episodes': len(announced), 'announced': sum(announced.values()),
                  'transitions': len(keys)}), flush=True)
"""


def test_a_batch_beyond_the_topic_depth_reaches_a_busy_learner_whole(context):
    """A batch of 1001 flat episodes of 20 decisions: 20020 transitions, twice the depth of
    /mt/transitions, published faster than the learner takes them (this one lost 1480; at
    20000 episodes a batch lost 9379 of its 78816, never completed, and the executor waited
    for its policy for the whole policy_timeout)."""
    params = dict(task='swingup1', flat=True, episodes=1000, flat_horizon=1.0,
                  eval_horizon=1.0)
    task = make_task('swingup1', **{k: v for k, v in params.items() if k != 'task'})
    learner = subprocess.Popen([sys.executable, '-c', SLOW_LEARNER, str(task.batch_size())],
                               stdout=subprocess.PIPE, text=True,
                               cwd=pathlib.Path(__file__).resolve().parents[1])
    sim = node = None
    try:
        assert learner.stdout.readline().strip() == 'ready'
        sim = task_sim_node(context, task, control_period=task.control_period)
        node = ExecutorNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in {**params, 'max_batches': 1}.items()])
        executor = SingleThreadedExecutor(context=context)
        for n in (sim, node):
            executor.add_node(n)
        assert spin_until(executor, lambda: node.batch_log, timeout=240), 'no batch ran'
        got = json.loads(learner.communicate(timeout=120)[0].splitlines()[-1])
        assert got['announced'] == task.batch_size() * 20 > 2 * 10000  # the old depth
        assert got == {'episodes': task.batch_size(), 'announced': got['announced'],
                       'transitions': got['announced']}, 'transitions were lost'
    finally:
        learner.kill()
        learner.wait()
        for n in (sim, node):
            if n is not None:
                n.destroy_node()


class FakePublisher:
    """Stands for an rclpy publisher of depth 8 whose subscribers confirm what they got only
    after ``confirm_after`` waits (a busy learner): a look without waiting finds nothing."""

    def __init__(self, confirm_after: int):
        self.qos_profile, self.topic_name = TRANSITION_QOS.__class__(depth=8), '/mt/transitions'
        self.sent, self.asked, self.confirm_after = [], 0, confirm_after
        self.unconfirmed = self.most_unconfirmed = 0

    def publish(self, msg):
        self.sent.append(msg)
        self.unconfirmed += 1
        self.most_unconfirmed = max(self.most_unconfirmed, self.unconfirmed)

    def wait_for_all_acked(self, timeout):
        if timeout.nanoseconds == 0:
            return False
        self.asked += 1
        if self.asked % self.confirm_after:
            return False
        self.unconfirmed = 0
        return True


def test_a_paced_publisher_never_lets_half_its_depth_go_unconfirmed():
    from mt_ros.topics import PacedPublisher
    fake, lines = FakePublisher(confirm_after=3), []

    class Log:
        def info(self, text, **_):
            lines.append(text)
    paced = PacedPublisher(fake, Log())
    for k in range(40):
        paced.publish(k)
    assert fake.sent == list(range(40)), 'every message, in order'
    assert fake.most_unconfirmed == 4, 'at most half the depth unconfirmed'
    assert lines and 'waiting for its subscribers to take 4 messages' in lines[0]
