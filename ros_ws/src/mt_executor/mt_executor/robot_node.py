"""The robot executor node ``mt_robot``: a saved policy on a ros2_control robot, in real time.

The contract of a ros2_control robot with a joint_state_broadcaster and a forward effort
controller (``effort_controllers/JointGroupEffortController`` or
``forward_command_controller``), with one environment:

- subscribes ``joint_states`` (sensor_msgs/JointState, best effort or reliable, depth 10):
  every new state (a newer ``header.stamp``) is one control tick; the task's joints are
  taken by name (``joint_names``), angles [rad], 0 = upright, velocities [rad/s], and
  ``effort`` [N m], if given, as the torque the robot really applied;
- publishes ``<controller>/commands`` (std_msgs/Float64MultiArray, reliable, depth 10):
  the torques [N m] in the order of ``joint_names``, one message per state;
- a state missing for more than ``state_timeout_ticks`` control periods is a fault: zero
  torque is commanded, the episode ends, the node exits with status 2; so is no first state
  within ``first_state_timeout`` seconds, a state that is not finite, and a diverging
  episode. A state stamped ahead of the node's clock is refused and counted
  (``future_state``); a fault then names the clocks.

It runs one greedy episode of ``policy_file`` (empty: the task's initial distributions)
from the state the robot is in, or, with ``reset_service`` set (``mt_sim`` in free-running
mode offers ``mt/reset_envs``), from the task's start condition ``condition`` after a reset.
Then it commands zero torque, writes ``robot_result.json`` and ``greedy_rollout*.csv`` to
``rollout_dir`` and exits 0. It does not learn (no transitions are published): learning
needs the simulator's batches. `mt_executor.robot_loop` holds the logic (`RobotRun`); this is
the adapter.
"""
from __future__ import annotations

import functools
import sys

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from mt_msgs.srv import ResetEnvs
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from mt_ros import topics
from mt_ros.diagnostics import Diagnostics
from mt_ros.parameters import declare
from mt_ros.spin import run_node
from mt_sim.robots import make_robot

from mt_executor.executor_node import declare_task
from mt_executor.messages import doubles
from mt_executor.robot_loop import JointMap, RobotPorts, RobotRun, StateWatchdog, robot_episode

NODE_NAME = 'mt_robot'
#: joint states: accept best-effort publishers too (a reliable subscriber would not match them)
STATE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def command_topic(controller: str) -> str:
    """``<controller>/commands``: where a forward effort controller takes its torques."""
    return f'{controller.rstrip("/")}/commands'


class RobotNode(Node):
    """``**kwargs`` go to ``Node``. For tests: ``episode`` (a `RobotEpisode`), ``phase``,
    ``finished`` (a Future: 0, or the fault or error message)."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        declare_ = functools.partial(declare, self)
        task_name = declare_('task', 'swingup1', 'task name: swingup1, swingup2, balance2')
        self.task = declare_task(self, task_name)
        model = make_robot(self.task.robot)  # joint names and limits by default
        policy_file = declare_('policy_file', '', 'saved policy (.npz from the learner); '
                               'empty: the initial distributions')
        controller = declare_('controller', 'effort_controller', 'forward effort controller '
                              'whose <controller>/commands takes the torques')
        joint_names = declare_('joint_names', list(model.joint_names), 'the task\'s joints in '
                               'the JointState, in the order of the commands')
        timeout = declare_('state_timeout_ticks', 5, '[-] more control periods than this '
                           'without a joint state are a fault', 1, 1000)
        first_timeout = declare_('first_state_timeout', 30.0, '[s] longest wait for the first '
                                 'joint state (and the reset); then a fault', 0.0, 1e6)
        condition = declare_('condition', '', 'start condition of the task (empty: its first)')
        self.reset_service = declare_(
            'reset_service', '', 'mt_msgs/ResetEnvs service that puts the robot at the start '
            'condition first (mt_sim: mt/reset_envs); empty: start from the state the robot is '
            'in')
        self.rollout_dir = declare_('rollout_dir', '', 'folder for robot_result.json and '
                                    'greedy_rollout*.csv (empty: not written)')
        self.seed = declare_('seed', 0, '[-] seed (unused by greedy episodes; kept for the '
                             'record)')
        lower = declare_('joint_lower', Parameter.Type.DOUBLE_ARRAY, '[rad] leaving '
                         '[joint_lower, joint_upper] is a fall; unset: the robot\'s limits')
        upper = declare_('joint_upper', Parameter.Type.DOUBLE_ARRAY, '[rad] see joint_lower')
        self.episode, version = robot_episode(self.task, policy_file, joint_names, condition,
                                              lower, upper, model)
        self.policy_version = version
        self.diagnostics = Diagnostics(self, ('malformed_state', 'future_state'),
                                       lambda: self.phase)
        self.finished = Future()

        self.command_pub = self.create_publisher(Float64MultiArray, command_topic(controller),
                                                 COMMAND_QOS)
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_state, STATE_QOS)
        self.reset_client = (self.create_client(ResetEnvs, self.reset_service)
                             if self.reset_service else None)
        self.run = RobotRun(
            self.episode, JointMap(joint_names), StateWatchdog(self.task.control_period, timeout),
            version, self.rollout_dir, self.get_logger(), self.diagnostics.counts,
            RobotPorts(self._send_reset if self.reset_client else None,
                       self.reset_client.service_is_ready if self.reset_client else None,
                       self._command, self._finish), self.reset_service, first_timeout,
            self.resolve_topic_name(topics.JOINT_STATES))
        self.create_timer(self.task.control_period, self.run.on_watchdog)
        self.get_logger().info(
            f'{self.task.name}: one greedy episode of policy version {version} on '
            f'{topics.JOINT_STATES} -> {command_topic(controller)}, joints '
            f'{", ".join(joint_names)}; a fault after {timeout} missed states, or without a '
            f'first state within {first_timeout:g} s')

    @property
    def phase(self) -> str:
        """waiting | resetting | running | done (`RobotRun`)."""
        return self.run.phase

    def _on_state(self, msg: JointState) -> None:
        self.run.on_state(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                          msg.name, msg.position, msg.velocity, msg.effort,
                          self.get_clock().now().nanoseconds)

    def _send_reset(self, position, velocity, push) -> None:
        request = ResetEnvs.Request(position=doubles(position), velocity=doubles(velocity),
                                    push=doubles([push] if push else []))
        self.reset_client.call_async(request).add_done_callback(self._on_reset)

    def _on_reset(self, future) -> None:
        response = future.result()
        self.run.on_reset_result(response is not None and response.success,
                                 getattr(response, 'message', 'no response'))

    def _command(self, u) -> None:
        self.command_pub.publish(Float64MultiArray(data=doubles(np.asarray(u, dtype=float))))

    def _finish(self, result) -> None:
        if not self.finished.done():
            self.finished.set_result(result)

    def destroy_node(self):
        if hasattr(self, 'command_pub'):  # stopped mid-episode (Ctrl-C): leave zero torque
            try:
                self._command(np.zeros(self.task.num_joints))
            except Exception:  # noqa: BLE001 -- the context may already be shut down
                pass
            self.diagnostics.print_exit_line()
        return super().destroy_node()


def main(args=None) -> int:
    """``python -m mt_executor.robot_node --ros-args ...``: exit 0 after the episode, 2 on a
    fault or a refused parameter."""
    return run_node(RobotNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
