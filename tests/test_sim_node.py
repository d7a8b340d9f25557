"""Node-level tests of mt_sim.sim_node: in-process executors, one Context per test, bounded waits.

Needs the built workspace (mt_msgs); run with `python scripts/run_tests.py tests/test_sim_node.py`.
"""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import spin_until

import rclpy  # the node tests need the built workspace: python scripts/run_tests.py
import mt_msgs  # noqa: F401

from rclpy.exceptions import InvalidParameterValueException  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from mt_msgs.msg import EffortBatch, StateBatch  # noqa: E402
from mt_msgs.srv import ResetEnvs  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from mt_sim import dynamics as dyn  # noqa: E402
from mt_sim.batch import BatchSim  # noqa: E402
from mt_sim.robots import robot_from_parameters  # noqa: E402
from mt_sim.sim_node import SimNode
from mt_ros.spin import make_ros_executor
from mt_ros.topics import TICK_QOS as BATCH_QOS  # noqa: E402



def as_state(msg: StateBatch) -> np.ndarray:
    n = msg.num_joints
    return np.concatenate([np.asarray(msg.position).reshape(-1, n),
                           np.asarray(msg.velocity).reshape(-1, n)], axis=1)


class Harness:
    """A SimNode and a client node (effort publisher, topic recorders, reset client) on one executor."""

    def __init__(self, context, executor=None, **params):
        params.setdefault('republish_period', 0.0)  # only where a test asks for repeats
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.sim = SimNode(context=context, parameter_overrides=overrides)
        self.client = Node('sim_test_client', context=context)
        self.states, self.joints, self.clocks = [], [], []
        self.client.create_subscription(StateBatch, '/mt/state_batch', self.states.append, BATCH_QOS)
        self.client.create_subscription(JointState, '/joint_states', self.joints.append, 10)
        self.client.create_subscription(Clock, '/clock', self.clocks.append, 10)
        self.effort_pub = self.client.create_publisher(EffortBatch, '/mt/effort_batch', BATCH_QOS)
        self.reset_client = self.client.create_client(ResetEnvs, '/mt/reset_envs')
        self.executor = executor or SingleThreadedExecutor(context=context)
        self.executor.add_node(self.sim)
        self.executor.add_node(self.client)
        assert self.spin_until(lambda: self.states and self.effort_pub.get_subscription_count()
                               and self.reset_client.service_is_ready()), 'no initial state'

    def spin_until(self, predicate, **kwargs):
        return spin_until(self.executor, predicate, **kwargs)

    def spin_for(self, seconds):
        self.spin_until(lambda: False, timeout=seconds)

    def send(self, effort, step, num_envs=None, num_joints=None):
        sim = self.sim.sim
        msg = EffortBatch(step=step, num_envs=sim.num_envs if num_envs is None else num_envs,
                          num_joints=sim.num_joints if num_joints is None else num_joints,
                          effort=[float(v) for v in np.ravel(effort)])
        self.effort_pub.publish(msg)

    def reset(self, **fields):
        future = self.reset_client.call_async(ResetEnvs.Request(**fields))
        assert self.spin_until(future.done), 'no reset response'
        return future.result()

    def close(self):
        self.executor.shutdown()
        self.sim.destroy_node()
        self.client.destroy_node()


@pytest.fixture
def harness_factory(context):
    made = []

    def make(**params):
        h = Harness(context, **params)
        made.append(h)
        return h
    yield make
    for h in made:
        h.close()


# ------------------------------------------------------------------ lockstep

def test_lockstep_advances_exactly_once_per_matching_command(harness_factory):
    h = harness_factory(robot='pendulum2', num_envs=3, initial_position=[0.1, -0.2])
    first = h.states[-1]
    assert (first.step, first.num_envs, first.num_joints) == (0, 3, 2)
    assert first.control_period == pytest.approx(0.01)
    x0 = as_state(first)
    np.testing.assert_array_equal(x0[:, :2], np.tile([0.1, -0.2], (3, 1)))
    tau = np.array([[1.0, 0.5], [-2.0, 0.0], [100.0, -100.0]])  # last row beyond the limits
    h.states.clear()
    h.send(tau, step=0)
    assert h.spin_until(lambda: h.states), 'no state after the command'
    h.spin_for(0.2)
    assert [m.step for m in h.states] == [1], 'one command must give exactly one new state'
    expected, applied = dyn.step(h.sim.model, x0, tau)
    np.testing.assert_array_equal(as_state(h.states[0]), expected)
    np.testing.assert_array_equal(np.asarray(h.states[0].effort).reshape(3, 2), applied)
    assert h.states[0].header.stamp.nanosec == 10_000_000
    h.send(tau, step=0)  # the same answer again: stale now
    h.spin_for(0.2)
    assert len(h.states) == 1 and h.sim.counts['stale'] == 1
    h.send(np.zeros((3, 2)), step=1)
    assert h.spin_until(lambda: len(h.states) == 2)
    assert h.states[1].step == 2 and h.sim.counts['applied'] == 2


def test_the_counts_line_turns_to_a_warning_after_a_refusal_without_crashing(harness_factory):
    """The periodic counts line is INFO until something is refused, then WARN; rclpy refuses
    a change of severity at one call site (ValueError), which crashed mt_sim."""
    h = harness_factory(num_envs=1)
    h.sim._log_counts()  # the timer's first line: nothing refused yet
    h.send([0.0], step=5)  # not the current step: refused as stale
    assert h.spin_until(lambda: h.sim.counts['stale'] == 1)
    h.sim._log_counts()


@pytest.mark.parametrize('case', ['stale_old', 'stale_future', 'num_envs', 'num_joints',
                                  'length', 'nan', 'inf'])
def test_bad_commands_are_rejected_counted_and_not_applied(harness_factory, case):
    h = harness_factory(robot='balancer2', num_envs=2, initial_position=[0.05, 0.1])
    h.send(np.zeros((2, 2)), step=0)
    assert h.spin_until(lambda: h.states[-1].step == 1)
    before = h.sim.sim.state.copy()
    h.states.clear()
    good = np.ones(4)
    kwargs = {
        'stale_old': dict(effort=good, step=0),
        'stale_future': dict(effort=good, step=7),
        'num_envs': dict(effort=good, step=1, num_envs=3),
        'num_joints': dict(effort=good, step=1, num_joints=1),
        'length': dict(effort=np.ones(3), step=1),
        'nan': dict(effort=[1.0, np.nan, 0.0, 0.0], step=1),
        'inf': dict(effort=[1.0, 0.0, -np.inf, 0.0], step=1),
    }[case]
    h.send(**kwargs)
    kind = 'stale' if case.startswith('stale') else 'malformed'
    assert h.spin_until(lambda: h.sim.counts[kind] == 1), f'{case} not counted as {kind}'
    h.spin_for(0.1)
    assert h.states == [] and h.sim.sim.step == 1
    np.testing.assert_array_equal(h.sim.sim.state, before)
    assert h.sim.counts['applied'] == 1
    h.send(good, step=1)  # the simulator still answers a good command
    assert h.spin_until(lambda: h.states and h.states[-1].step == 2)


def test_republishes_the_current_state_when_no_command_arrives(harness_factory):
    # use_sim_time must not stall the simulator's own timers (it is the source of /clock)
    h = harness_factory(num_envs=2, republish_period=0.1, use_sim_time=True)
    assert h.spin_until(lambda: len(h.states) >= 3, timeout=2.0)
    assert {m.step for m in h.states} == {0}
    assert h.sim.counts['republished'] >= 1


def test_late_subscriber_gets_the_current_state(harness_factory, context):
    h = harness_factory(num_envs=2)
    late = []
    node = Node('late_listener', context=context)
    node.create_subscription(StateBatch, '/mt/state_batch', late.append, BATCH_QOS)
    h.executor.add_node(node)
    try:
        assert h.spin_until(lambda: late), 'a subscriber that matched later got no state'
        assert late[0].step == h.sim.sim.step
    finally:
        h.executor.remove_node(node)
        node.destroy_node()


# ------------------------------------------------------------------ resets and pushes

def test_reset_sets_states_pushes_and_publishes(harness_factory):
    h = harness_factory(robot='balancer2', num_envs=3)
    h.states.clear()
    res = h.reset(env_ids=[2, 0], position=[0.1, 0.2, -0.1, 0.0], velocity=[0.0, 0.5, 0.0, 0.0],
                  push=[15.0, 0.0])
    assert res.success, res.message
    assert res.step == 1
    assert h.spin_until(lambda: h.states)
    x = as_state(h.states[-1])
    assert h.states[-1].step == 1
    pushed = dyn.apply_push(h.sim.model, np.array([[0.1, 0.2, 0.0, 0.5]]), np.array([15.0]))
    np.testing.assert_allclose(x[2], pushed[0], rtol=1e-12)
    np.testing.assert_array_equal(x[0], [-0.1, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(x[1], 0.0)
    # the command for the state before the reset is stale now
    h.send(np.zeros((3, 2)), step=0)
    assert h.spin_until(lambda: h.sim.counts['stale'] == 1)
    res = h.reset()  # empty request: all upright, at rest
    assert res.success and res.step == 2
    np.testing.assert_array_equal(h.sim.sim.state, 0.0)


@pytest.mark.parametrize('fields, why', [
    (dict(env_ids=[5]), 'env_ids must be in [0, 2]'),
    (dict(env_ids=[1, 1]), 'duplicates'),
    (dict(env_ids=[0], position=[0.1]), 'position has 1 values, expected 2'),
    (dict(velocity=[0.0] * 5), 'velocity has 5 values, expected 6'),
    (dict(push=[1.0, float('nan'), 0.0]), 'push contains NaN'),
])
def test_malformed_reset_is_refused_and_changes_nothing(harness_factory, fields, why):
    h = harness_factory(robot='pendulum2', num_envs=3, initial_position=[0.3, 0.0])
    before = h.sim.sim.state.copy()
    res = h.reset(**fields)
    assert not res.success and why in res.message
    assert res.step == 0 and h.sim.sim.step == 0
    np.testing.assert_array_equal(h.sim.sim.state, before)
    assert h.sim.counts['resets_refused'] == 1


def test_fall_flag_is_published_and_cleared_by_reset(harness_factory):
    h = harness_factory(robot='balancer2', num_envs=2)
    assert h.reset(env_ids=[1], position=[0.5, 0.0]).success  # ankle beyond 0.4 rad
    assert h.spin_until(lambda: h.states[-1].step == 1)
    assert list(h.states[-1].fallen) == [False, True]
    h.send(np.zeros((2, 2)), step=1)
    assert h.spin_until(lambda: h.states[-1].step == 2)
    assert list(h.states[-1].fallen) == [False, True]
    assert h.reset(env_ids=[1]).success
    assert h.spin_until(lambda: h.states[-1].step == 3)
    assert list(h.states[-1].fallen) == [False, False]


# ------------------------------------------------------------------ standard topics

def test_joint_states_and_clock_follow_the_selected_env(harness_factory):
    h = harness_factory(robot='balancer2', num_envs=3, joint_state_env=1,
                        initial_position=[0.0, 0.0, 0.1, 0.2, 0.0, 0.0])
    assert h.spin_until(lambda: h.joints and h.clocks)
    assert list(h.joints[-1].name) == ['ankle', 'hip']
    np.testing.assert_array_equal(h.joints[-1].position, [0.1, 0.2])
    h.joints.clear()
    h.send(np.full((3, 2), 5.0), step=0)
    assert h.spin_until(lambda: h.joints and h.clocks[-1].clock.nanosec == 10_000_000)
    np.testing.assert_array_equal(h.joints[-1].position, h.sim.sim.state[1, :2])
    np.testing.assert_array_equal(h.joints[-1].effort, [5.0, 5.0])
    assert h.joints[-1].header.stamp == h.clocks[-1].clock
    # joint_state_env is the one runtime parameter; its range is enforced
    assert h.sim.set_parameters([Parameter('joint_state_env', value=2)])[0].successful
    result = h.sim.set_parameters([Parameter('joint_state_env', value=3)])[0]
    assert not result.successful and 'range' in result.reason.lower()
    h.joints.clear()
    h.send(np.zeros((3, 2)), step=1)
    assert h.spin_until(lambda: h.joints)
    np.testing.assert_array_equal(h.joints[-1].position, h.sim.sim.state[2, :2])
    assert not h.sim.set_parameters([Parameter('num_envs', value=4)])[0].successful  # read-only


# ------------------------------------------------------------------ free running

def test_free_running_steps_on_a_timer_and_holds_the_last_command(harness_factory):
    h = harness_factory(robot='pendulum1', num_envs=2, mode='free_running', control_period=0.01,
                        use_sim_time=True)
    assert h.spin_until(lambda: len(h.states) >= 5)
    steps = [m.step for m in h.states]
    assert steps == sorted(steps) and steps[-1] >= 4
    h.send([2.0, 50.0], step=12345)  # the step is not checked when free running
    assert h.spin_until(lambda: h.sim.counts['applied'] == 1)
    applied_at = h.sim.sim.step  # states after this one were computed with the command

    def held():
        return [m for m in h.states if m.step > applied_at]
    assert h.spin_until(lambda: len(held()) >= 3)
    for m in held():
        np.testing.assert_array_equal(m.effort, [2.0, 10.0])  # held, clipped to +-10 N m
    h.send([np.nan, 0.0], step=0)
    assert h.spin_until(lambda: h.sim.counts['malformed'] == 1)


def test_events_executor_runs_the_lockstep_loop(context):
    executor = make_ros_executor(context=context)
    h = Harness(context, executor=executor, num_envs=4)
    try:
        for k in range(20):
            h.send(np.zeros((4, 2)), step=k)
            assert h.spin_until(lambda: h.states[-1].step == k + 1), f'stuck at step {k}'
        assert h.sim.counts['applied'] == 20 and h.sim.counts['stale'] == 0
    finally:
        h.close()


# ------------------------------------------------------------------ parameters

@pytest.mark.parametrize('params, error, text', [
    ({'num_envs': 0}, InvalidParameterValueException, 'num_envs'),
    ({'control_period': 5.0}, InvalidParameterValueException, 'control_period'),
    ({'substeps': 0}, InvalidParameterValueException, 'substeps'),
    ({'num_envs': 2, 'joint_state_env': 2}, InvalidParameterValueException, 'joint_state_env'),
    ({'mode': 'fast'}, ValueError, 'allowed: lockstep, free_running'),
    ({'robot': 'acrobot'}, ValueError, 'allowed: pendulum1, pendulum2, balancer2'),
    ({'torque_limit': [20.0]}, ValueError, 'torque_limit must have 2 entries'),
    ({'initial_position': [0.1, 0.2, 0.3]}, ValueError, 'initial_position needs 2 or 2 angles'),
])
def test_bad_parameters_are_refused_with_the_allowed_range(context, params, error, text):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    with pytest.raises(error) as info:
        SimNode(context=context, parameter_overrides=overrides)
    assert text in str(info.value)
    if error is InvalidParameterValueException:
        assert 'range' in str(info.value).lower() or 'min' in str(info.value).lower()


def test_torque_limit_parameter_overrides_the_robot(context):
    node = SimNode(context=context, parameter_overrides=[
        Parameter('torque_limit', value=[20.0, 20.0]), Parameter('num_envs', value=51)])
    try:
        assert node.model.torque_limit == (20.0, 20.0)
        assert node.sim.num_envs == 51
    finally:
        node.destroy_node()


def test_robot_parameters_change_the_simulated_dynamics(context):
    """A heavier link (swingup1 --set link_mass=[1.5]) turns slower under the same torques:
    the node builds its robot with mt_sim.robots.robot_from_parameters (a rod of 1.5 kg)."""
    ends = []
    for robot in ({}, {'link_mass': [1.5]}):
        h = Harness(context, robot='pendulum1', num_envs=1, initial_position=[3.0],
                    torque_limit=[3.0], **robot)
        try:  # one simulator at a time: both publish on the same topics
            for step in range(20):
                h.send([2.0], step=step)
                assert h.spin_until(lambda: h.states[-1].step == step + 1), f'no state {step + 1}'
            ends.append(as_state(h.states[-1]))
            model = h.sim.model
        finally:
            h.close()
    heavy = robot_from_parameters('pendulum1', {'link_mass': [1.5], 'torque_limit': [3.0]})
    assert model == heavy and model.link_inertia == (0.125,)
    assert ends[1][0, 1] < ends[0][0, 1] - 0.01, f'velocity {ends[1]} vs default {ends[0]}'


def test_batch_sim_is_usable_without_ros():
    sim = BatchSim(dyn.make_robot('pendulum1'), 2)
    torque, error = sim.check_effort(np.ones(2), 2, 1, step=0)
    assert error is None
    sim.advance(torque)
    assert sim.step == 1 and sim.sim_time_ns == 10_000_000
    assert sim.check_effort(np.ones(2), 2, 1, step=0)[1][0] == 'stale'


# ------------------------------------------------------------------ the console script

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _node_cmd(*ros_args):
    return [sys.executable, '-m', 'mt_sim.sim_node', '--ros-args', *ros_args]


def _node_env():
    """This environment, with mt_sim importable from the source tree like conftest does."""
    env = dict(os.environ)
    src = os.path.join(ROOT, 'ros_ws', 'src', 'mt_sim')
    env['PYTHONPATH'] = os.pathsep.join(p for p in (src, env.get('PYTHONPATH')) if p)
    return env


def test_main_exits_with_a_message_on_a_bad_parameter():
    result = subprocess.run(_node_cmd('-p', 'num_envs:=0'), capture_output=True, text=True,
                            timeout=30, env=_node_env())
    assert result.returncode == 2
    assert 'num_envs' in result.stderr


def test_main_shuts_down_cleanly_on_sigint():
    proc = subprocess.Popen(_node_cmd('-p', 'num_envs:=4', '--log-level', 'info'),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_node_env())
    try:
        deadline = time.monotonic() + 20
        line = ''
        while time.monotonic() < deadline and 'envs' not in line:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                break
        assert 'pendulum2 x 4 envs' in line, line
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0, out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_markers_show_the_chosen_env_only_while_someone_subscribes(harness_factory):
    from visualization_msgs.msg import MarkerArray
    h = harness_factory(num_envs=2, marker_rate=50.0, joint_state_env=1,
                        initial_position=[0.0, 0.0, 0.5, -0.5])  # env 1: q1 = 0.5, q2 = -0.5
    h.spin_for(0.3)
    assert h.sim.counts['markers'] == 0, 'nobody subscribed: nothing was published'
    seen = []
    h.client.create_subscription(MarkerArray, '/mt/markers', seen.append, 10)
    assert h.spin_until(lambda: seen)
    links, joints = seen[-1].markers
    assert links.header.frame_id == 'world' and len(links.points) == 3
    elbow, tip = links.points[1], links.points[2]
    assert (elbow.x, elbow.z) == pytest.approx((np.sin(0.5), np.cos(0.5)))
    assert (tip.x, tip.z) == pytest.approx((np.sin(0.5), np.cos(0.5) + 1.0)), 'q2 relative'
    assert [p.x for p in joints.points] == [p.x for p in links.points]
