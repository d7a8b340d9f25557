"""The ros2_control robot mode: the pure core (`mt_executor.robot_loop`) and the robot node
against the free-running simulator, in process (one Context, one executor, bounded waits)."""
import collections
import json
import re
import subprocess

import time

import numpy as np
import pytest

from conftest import script, script_env, spin_until

import rclpy  # noqa: F401  (the node tests need the built workspace: scripts/run_tests.py)
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from mt_executor.robot_loop import (JointMap, RobotEpisode, RobotPorts, RobotRun,
                                    StateWatchdog)
from mt_executor.robot_node import COMMAND_QOS, RobotNode
from mt_executor.rollout import BatchRollout, InitialPolicy, batch_rng
from mt_executor.tasks import make_task
from mt_executor.tasks.task import EpisodeSpec
from mt_sim.batch import BatchSim
from mt_sim.robots import make_robot
from mt_sim.sim_node import SimNode

SHORT = dict(balance_duration=0.5)  #: swingup1 episodes of about 2 s of real time


def lockstep_return(task, policy, condition=None):
    """The same greedy episode in lockstep (`_pure_loop.collect`, the graph's cores called
    directly): the answer the real-time loop should give."""
    from mt_run.pure_loop import collect
    condition = condition or next(iter(task.conditions))
    rollout = BatchRollout(task, policy, [EpisodeSpec(condition, True)],
                           batch_rng(0, 0, evaluation=True))
    sim = BatchSim(make_robot(task.robot, torque_limit=tuple(task.torque_limit)), 1,
                   task.control_period, 4)
    return collect(sim, rollout).pop_episodes()[0]


# --- the pure core ------------------------------------------------------------------------

def test_joint_map_picks_the_tasks_joints_by_name_in_the_tasks_order():
    joints = JointMap(['joint1', 'joint2'])
    q, dq, applied = joints.pick(['gripper', 'joint2', 'joint1'], [9.0, 2.0, 1.0],
                                 [9.0, 20.0, 10.0], [9.0, 0.2, 0.1])
    assert q.tolist() == [1.0, 2.0] and dq.tolist() == [10.0, 20.0]
    assert applied.tolist() == [0.1, 0.2]
    _, _, applied = joints.pick(['joint1', 'joint2'], [1.0, 2.0], [0.0, 0.0], [])
    assert applied is None, 'no efforts reported: the commanded torque counts'
    _, _, applied = joints.pick(['joint1', 'joint2'], [1.0, 2.0], [0.0, 0.0], [np.nan] * 2)
    assert applied is None, 'joint_state_broadcaster\'s NaN: no effort interface'


@pytest.mark.parametrize('names, position, velocity, message', [
    (['joint1'], [0.0], [0.0], "lacks joint(s) ['joint2']"),
    (['joint1', 'joint2'], [0.0, 0.0], [], '2 positions and 0 velocities'),
])
def test_joint_map_refuses_a_state_it_cannot_use_and_says_why(names, position, velocity,
                                                             message):
    with pytest.raises(ValueError, match=re.escape(message)):
        JointMap(['joint1', 'joint2']).pick(names, position, velocity, [])


def test_watchdog_counts_missed_control_periods():
    dog = StateWatchdog(0.01, max_missed=5)
    assert not dog.expired(100.0), 'nothing seen yet: not armed'
    dog.seen(100.0)
    assert dog.missed(100.055) == 5 and not dog.expired(100.055)
    assert dog.missed(100.061) == 6 and dog.expired(100.061)
    dog.seen(100.061)
    assert not dog.expired(100.07)


def test_episode_driven_tick_by_tick_gives_the_lockstep_return():
    task = make_task('swingup1', **SHORT)
    expected = lockstep_return(task, InitialPolicy(task))
    episode = RobotEpisode(task, InitialPolicy(task))
    sim = BatchSim(make_robot('pendulum1', torque_limit=tuple(task.torque_limit)), 1, 0.01, 4)
    position, velocity, _ = episode.start_state()
    sim.reset((), position, velocity, ())
    while not episode.done:
        u = episode.act(sim.state[0, :1], sim.state[0, 1:], sim.applied[0])
        sim.advance(u[None])
    result = episode.result()
    assert result['fault'] is None
    assert result['return'] == pytest.approx(expected.episode_return, rel=1e-12)
    assert result['template_sequence'] == expected.template_sequence
    assert episode.trajectory is not None and episode.trajectory.t.size == result['ticks'] - 1


def test_leaving_the_joint_limits_is_a_fall_and_a_fault_has_no_return():
    task = make_task('balance2')
    model = make_robot('balancer2')
    episode = RobotEpisode(task, InitialPolicy(task), 'F10', joint_lower=model.joint_lower,
                           joint_upper=model.joint_upper)
    episode.act([0.0, 0.0], [0.0, 0.0])
    assert not episode.done
    episode.act([-1.0, 0.0], [0.0, 0.0])  # the ankle beyond -0.8 rad
    assert episode.done and episode.result()['fallen'] is True
    assert np.all(episode.act([0.0, 0.0], [0.0, 0.0]) == 0.0), 'zero torque once over'

    faulted = RobotEpisode(task, InitialPolicy(task), 'F10')
    faulted.act([0.0, 0.0], [0.0, 0.0])
    faulted.fault('no joint state')
    result = faulted.result()
    assert faulted.done and result['fault'] == 'no joint state' and 'return' not in result


@pytest.mark.parametrize('when', [0, 3], ids=['first-state', 'mid-episode'])
def test_a_state_that_is_not_finite_is_a_fault_with_zero_torque(when):
    """It ran the whole episode (first state) or ended it as diverged without a fault
    (mid-episode): both exited 0."""
    task = make_task('swingup1', **SHORT)
    episode = RobotEpisode(task, InitialPolicy(task))
    for _ in range(when):
        episode.act([np.pi], [0.0])
    assert np.all(episode.act([np.nan], [0.0]) == 0.0)
    result = episode.result()
    assert episode.done and result['fault'].startswith('a joint state that is not finite')
    assert np.all(episode.act([np.pi], [0.0]) == 0.0), 'zero torque once over'


class Ports:
    """What a `RobotRun` under test asked for."""

    def __init__(self):
        self.commands, self.stopped = [], []

    def ports(self):
        return RobotPorts(None, None, self.commands.append, self.stopped.append)


class Log:
    def __init__(self):
        self.lines = []

    def info(self, text, **_):
        self.lines.append(text)
    error = info


def robot_run(tmp_path, first_state_timeout=30.0, max_missed=5):
    task = make_task('swingup1', **SHORT)
    ports, log = Ports(), Log()
    run = RobotRun(RobotEpisode(task, InitialPolicy(task)), JointMap(['joint1']),
                   StateWatchdog(task.control_period, max_missed), 0, str(tmp_path), log,
                   collections.Counter(), ports.ports(), '', first_state_timeout,
                   '/joint_states')
    return run, ports, log


def test_no_first_state_is_a_fault_after_first_state_timeout(tmp_path):
    """With --no-sim and no robot it waited for ever, without a word."""
    run, ports, _ = robot_run(tmp_path, first_state_timeout=0.0)
    run.on_watchdog()
    assert run.phase == 'done' and len(ports.stopped) == 1
    assert 'no joint state on /joint_states within first_state_timeout = 0 s' in \
        ports.stopped[0]
    assert json.loads((tmp_path / 'robot_result.json').read_text())['fault'].startswith(
        'no joint state on /joint_states')


def test_a_state_stamped_ahead_of_the_clock_is_refused_and_the_fault_names_the_clocks(
        tmp_path):
    """It was reported as "no joint state", which sends a user looking for the robot."""
    run, ports, log = robot_run(tmp_path, first_state_timeout=0.0)
    now = 10**18  # [ns] the node's clock
    run.on_state(now + 3600 * 10**9, ['joint1'], [np.pi], [0.0], [], now_ns=now)
    assert run.counts['future_state'] == 1 and run.phase == 'waiting'
    assert '3600.000 s ahead of this node\'s clock' in log.lines[-1]
    run.on_watchdog()
    assert 'ahead of this node\'s clock; synchronise' in ports.stopped[0]


def test_states_stamped_before_one_far_ahead_are_blamed_on_that_one(tmp_path):
    """A simulator's stamps (simulated time) are far behind the node's clock: one state an
    hour ahead of the others passes the clock check, and every later one is older."""
    run, ports, _ = robot_run(tmp_path, max_missed=1)
    now = 10**18
    run.on_state(3600 * 10**9, ['joint1'], [np.pi], [0.0], [], now_ns=now)
    assert run.phase == 'running'
    for k in range(1, 4):
        time.sleep(0.015)  # more than a control period each
        run.on_state(k * 10**7, ['joint1'], [np.pi], [0.0], [], now_ns=now)
        run.on_watchdog()
    assert run.phase == 'done'
    assert 'stamped up to 3600.0 s before one taken earlier' in ports.stopped[0]


# --- the nodes ----------------------------------------------------------------------------

def robot_node(context, tmp_path, **params):
    values = {'task': 'swingup1', 'rollout_dir': str(tmp_path), **SHORT, **params}
    return RobotNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in values.items()])


def test_robot_node_swings_the_free_running_simulator_through_the_ros2_control_contract(
        context, tmp_path):
    task = make_task('swingup1', **SHORT)
    sim = SimNode(context=context, parameter_overrides=[
        Parameter('robot', value='pendulum1'), Parameter('num_envs', value=1),
        Parameter('mode', value='free_running'),
        Parameter('torque_limit', value=[float(v) for v in task.torque_limit]),
        Parameter('command_topic', value='effort_controller/commands')])
    # the contract is under test, not the watchdog (below): a busy machine can stall this
    # process, simulator timer and all, for longer than 5 control periods
    robot = robot_node(context, tmp_path, reset_service='/mt/reset_envs',
                       state_timeout_ticks=50)
    executor = SingleThreadedExecutor(context=context)
    for node in (sim, robot):
        executor.add_node(node)
    try:
        assert spin_until(executor, robot.finished.done), f'stuck in phase {robot.phase}'
        assert robot.finished.result() == 0
        result = json.loads((tmp_path / 'robot_result.json').read_text())
        expected = lockstep_return(task, InitialPolicy(task))
        assert result['template_sequence'] == expected.template_sequence
        # real time: a command that misses its tick is applied one tick late (and paid for)
        assert result['return'] == pytest.approx(expected.episode_return, rel=0.05)
        assert sim.counts['applied'] >= result['ticks'] - 1, 'the commands reached the robot'
        assert (tmp_path / 'greedy_rollout.csv').exists()
        assert spin_until(executor, lambda: np.all(sim.stepping.held == 0.0), timeout=2.0), \
            'zero torque is left commanded at the end'
    finally:
        executor.shutdown()
        robot.destroy_node()
        sim.destroy_node()


def fake_robot(context, robot):
    """(executor, joint state publisher, commands received) of a stand-in robot, matched
    with ``robot`` (a RobotNode)."""
    fake = Node('fake_robot', context=context)
    states = fake.create_publisher(JointState, '/joint_states', 10)
    commands = []
    fake.create_subscription(Float64MultiArray, 'effort_controller/commands',
                             lambda m: commands.append(list(m.data)), COMMAND_QOS)
    executor = SingleThreadedExecutor(context=context)
    for node in (robot, fake):
        executor.add_node(node)
    assert spin_until(executor, lambda: states.get_subscription_count() > 0
                      and robot.command_pub.get_subscription_count() > 0)
    return executor, fake, states, commands


def test_a_robot_that_stops_publishing_is_a_fault_with_zero_torque(context, tmp_path):
    robot = robot_node(context, tmp_path, state_timeout_ticks=3)
    executor, fake, states, commands = fake_robot(context, robot)
    try:
        for k in range(5):  # five states of a hanging pendulum, one every 10 ms
            msg = JointState(name=['joint1'], position=[np.pi], velocity=[0.0])
            msg.header.stamp.nanosec = (k + 1) * 10_000_000
            states.publish(msg)
            spin_until(executor, lambda: len(commands) > k, timeout=2.0)
        bad = JointState(name=['elbow'], position=[0.0], velocity=[0.0])
        bad.header.stamp.sec = 1
        states.publish(bad)  # a malformed state: counted, not fatal
        assert spin_until(executor, robot.finished.done), 'the watchdog did not fire'
        assert 'fault: no joint state for' in robot.finished.result()
        assert robot.diagnostics.counts['malformed_state'] == 1
        assert spin_until(executor, lambda: commands and commands[-1] == [0.0], timeout=2.0)
        assert any(c != [0.0] for c in commands), 'it did command the policy\'s torques first'
        result = json.loads((tmp_path / 'robot_result.json').read_text())
        assert result['fault'].startswith('no joint state') and result['ticks'] == 5
    finally:
        executor.shutdown()
        robot.destroy_node()
        fake.destroy_node()


def joint_state(stamp_ns: int, position: float) -> JointState:
    msg = JointState(name=['joint1'], position=[position], velocity=[0.0])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    return msg


def test_a_robot_reporting_nan_mid_episode_stops_the_node_with_the_fault(context, tmp_path):
    """It ended the episode as diverged, with `"fault": null` and exit status 0."""
    robot = robot_node(context, tmp_path, state_timeout_ticks=100)
    executor, fake, states, commands = fake_robot(context, robot)
    try:
        now = robot.get_clock().now().nanoseconds
        for k, q in enumerate([np.pi, np.pi, np.nan]):
            states.publish(joint_state(now + k * 10**7, q))
            spin_until(executor, lambda: len(commands) > k or robot.finished.done(), timeout=2.0)
        assert spin_until(executor, robot.finished.done)
        assert robot.finished.result().startswith('fault: a joint state that is not finite')
        result = json.loads((tmp_path / 'robot_result.json').read_text())
        assert result['fault'].startswith('a joint state that is not finite')
        assert spin_until(executor, lambda: commands[-1] == [0.0], timeout=2.0)
    finally:
        executor.shutdown()
        robot.destroy_node()
        fake.destroy_node()


def test_a_robot_whose_clock_is_ahead_is_named_as_such(context, tmp_path):
    robot = robot_node(context, tmp_path, first_state_timeout=1.0)
    executor, fake, states, _ = fake_robot(context, robot)
    try:
        states.publish(joint_state(robot.get_clock().now().nanoseconds + 3600 * 10**9, np.pi))
        assert spin_until(executor, robot.finished.done)
        assert robot.diagnostics.counts['future_state'] == 1
        assert 'stamped up to 3600.0 s ahead of this node\'s clock' in robot.finished.result()
    finally:
        executor.shutdown()
        robot.destroy_node()
        fake.destroy_node()


def test_run_robot_without_a_robot_ends_with_a_fault_line_and_status_1(tmp_path):
    """--no-sim and nothing publishes joint states: it waited for ever, without a word."""
    result = subprocess.run(
        script('run_robot', 'swingup1', '--no-sim', '--first-state-timeout', '1',
               '--out', tmp_path / 'robot'),
        capture_output=True, text=True, timeout=120, env=script_env(23, base=215, span=18))
    assert result.returncode == 1, result.stderr[-4000:]
    assert 'fault: no joint state on /joint_states within first_state_timeout = 1 s' in \
        result.stderr
    assert json.loads(result.stdout.splitlines()[-1])['fault'].startswith('no joint state')


def test_bad_robot_parameters_are_refused_with_a_reason(context, tmp_path):
    with pytest.raises(ValueError, match="'joint_names' has 2 names"):
        robot_node(context, tmp_path, joint_names=['a', 'b'])
    with pytest.raises(ValueError, match="'condition' is 'F99'"):
        robot_node(context, tmp_path, condition='F99')
    with pytest.raises(ValueError, match='command_topic.*free_running'):
        SimNode(context=context, parameter_overrides=[
            Parameter('robot', value='pendulum1'),
            Parameter('command_topic', value='effort_controller/commands')])


def test_free_running_simulator_refuses_a_malformed_command_and_keeps_the_last(context):
    sim = SimNode(context=context, parameter_overrides=[
        Parameter('robot', value='pendulum2'), Parameter('num_envs', value=1),
        Parameter('mode', value='free_running'),
        Parameter('command_topic', value='effort_controller/commands')])
    fake = Node('fake_controller_user', context=context)
    pub = fake.create_publisher(Float64MultiArray, 'effort_controller/commands', COMMAND_QOS)
    executor = SingleThreadedExecutor(context=context)
    for node in (sim, fake):
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: pub.get_subscription_count() > 0)
        pub.publish(Float64MultiArray(data=[1.0, -0.5]))
        assert spin_until(executor, lambda: sim.counts['applied'] == 1)
        for bad in ([1.0], [float('nan'), 0.0]):  # one torque too few, a NaN
            pub.publish(Float64MultiArray(data=bad))
        assert spin_until(executor, lambda: sim.counts['malformed'] == 2)
        assert sim.stepping.held.tolist() == [[1.0, -0.5]], 'the last valid command is held'
    finally:
        executor.shutdown()
        sim.destroy_node()
        fake.destroy_node()
