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
  torque is commanded, the episode ends, the node exits with status 2.

It runs one greedy episode of ``policy_file`` (empty: the task's initial distributions)
from the state the robot is in, or, with ``reset_service`` set (``mt_sim`` in free-running
mode offers ``mt/reset_envs``), from the task's start condition ``condition`` after a reset.
Then it commands zero torque, writes ``robot_result.json`` and ``greedy_rollout*.csv`` to
``rollout_dir`` and exits 0. It does not learn (no transitions are published): learning
needs the simulator's batches. `mt_executor.robot_loop` holds the logic; this is the adapter.
"""
from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from mt_msgs.srv import ResetEnvs
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from mt_ros import topics
from mt_ros.diagnostics import Diagnostics
from mt_sim.robots import make_robot
from mt_ros.spin import run_node

from mt_executor.executor_node import declare_task
from mt_executor.messages import doubles
from mt_executor.policy_check import policy_from_file
from mt_executor.robot_loop import JointMap, RobotEpisode, StateWatchdog
from mt_executor.rollout import InitialPolicy, write_rollout_csv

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

        def desc(text, **ranges):
            return ParameterDescriptor(description=text, read_only=True, **ranges)

        task_name = self.declare_parameter('task', 'swingup1', desc(
            'task name: swingup1, swingup2, balance2')).value
        self.task = declare_task(self, task_name)
        model = make_robot(self.task.robot)  # joint names and limits by default
        policy_file = self.declare_parameter('policy_file', '', desc(
            'saved policy (.npz from the learner); empty: the initial distributions')).value
        controller = self.declare_parameter('controller', 'effort_controller', desc(
            'forward effort controller whose <controller>/commands takes the torques')).value
        joint_names = self.declare_parameter(
            'joint_names', list(model.joint_names), desc(
                'the task\'s joints in the JointState, in the order of the commands')).value
        timeout = self.declare_parameter('state_timeout_ticks', 5, desc(
            '[-] more control periods than this without a joint state are a fault',
            integer_range=[IntegerRange(from_value=1, to_value=1000, step=1)])).value
        condition = self.declare_parameter('condition', '', desc(
            'start condition of the task (empty: its first)')).value
        self.reset_service = self.declare_parameter('reset_service', '', desc(
            'mt_msgs/ResetEnvs service that puts the robot at the start condition first '
            '(mt_sim: mt/reset_envs); empty: start from the state the robot is in')).value
        self.rollout_dir = self.declare_parameter('rollout_dir', '', desc(
            'folder for robot_result.json and greedy_rollout*.csv (empty: not written)')).value
        self.seed = self.declare_parameter('seed', 0, desc('[-] seed (unused by greedy '
                                                           'episodes; kept for the record)')).value
        lower = self.declare_parameter('joint_lower', Parameter.Type.DOUBLE_ARRAY, desc(
            '[rad] leaving [joint_lower, joint_upper] is a fall; unset: the robot\'s limits')).value
        upper = self.declare_parameter('joint_upper', Parameter.Type.DOUBLE_ARRAY, desc(
            '[rad] see joint_lower')).value
        if len(joint_names) != self.task.num_joints:
            raise ValueError(f"parameter 'joint_names' has {len(joint_names)} names; "
                             f'{self.task.name} drives {self.task.num_joints} joint(s)')
        if condition and condition not in self.task.conditions:
            raise ValueError(f"parameter 'condition' is {condition!r}; {self.task.name} has "
                             f'{", ".join(self.task.conditions)}')
        if policy_file:
            try:
                policy, version = policy_from_file(self.task, policy_file)
            except ValueError as error:
                raise ValueError(f"parameter 'policy_file': {error}") from None
        else:
            policy, version = InitialPolicy(self.task), 0
        self.policy_version = version
        if bool(lower) != bool(upper) or (lower and not len(lower) == len(upper)
                                          == self.task.num_joints):
            raise ValueError(f"parameters 'joint_lower' and 'joint_upper' need "
                             f'{self.task.num_joints} value(s) each, or neither')
        self.episode = RobotEpisode(self.task, policy, condition or None,
                                    joint_lower=lower or model.joint_lower,
                                    joint_upper=upper or model.joint_upper)
        self.joints = JointMap(joint_names)
        self.watchdog = StateWatchdog(self.task.control_period, timeout)
        self.diagnostics = Diagnostics(self, ('malformed_state',), lambda: self.phase)
        self.finished = Future()
        self.phase = 'waiting'  # waiting | resetting | running | done
        self._newest_stamp = -1  # [ns] states not newer than this are repeats or stale
        self._skip_states = 0    # after a reset: one state published before it may still come

        self.command_pub = self.create_publisher(Float64MultiArray, command_topic(controller),
                                                 COMMAND_QOS)
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_state, STATE_QOS)
        self.reset_client = (self.create_client(ResetEnvs, self.reset_service)
                             if self.reset_service else None)
        self.create_timer(self.task.control_period, self._on_watchdog)
        self.get_logger().info(
            f'{self.task.name}: one greedy episode of policy version {version} on '
            f'{topics.JOINT_STATES} -> {command_topic(controller)}, joints '
            f'{", ".join(joint_names)}; a fault after {timeout} missed states')

    # ------------------------------------------------------------------ states in
    def _on_state(self, msg: JointState) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if stamp <= self._newest_stamp:
            return  # a repeat, or a reordered old state
        self._newest_stamp = stamp
        try:
            q, dq, applied = self.joints.pick(msg.name, msg.position, msg.velocity, msg.effort)
        except (ValueError, TypeError) as error:
            self.diagnostics.counts['malformed_state'] += 1
            self.get_logger().error(f'ignored joint state: {error}', throttle_duration_sec=1.0)
            return
        self.watchdog.seen(time.monotonic())
        if self.phase == 'waiting':
            self._begin()
        if self.phase != 'running':
            return
        if self._skip_states:
            self._skip_states -= 1
            return
        u = self.episode.act(q, dq, applied)
        self.diagnostics.counts['state'] += 1
        self._command(u)
        if self.episode.done:
            self._end()

    def _begin(self) -> None:
        if self.reset_client is None:
            self.phase = 'running'
            return
        if not self.reset_client.service_is_ready():
            self.get_logger().info(f'waiting for {self.reset_service}',
                                   throttle_duration_sec=5.0)
            return
        position, velocity, push = self.episode.start_state()
        request = ResetEnvs.Request(position=doubles(position), velocity=doubles(velocity),
                                    push=doubles([push] if push else []))
        self.phase = 'resetting'
        self.reset_client.call_async(request).add_done_callback(self._on_reset)

    def _on_reset(self, future) -> None:
        response = future.result()
        if response is None or not response.success:
            self._stop(f'reset refused: {getattr(response, "message", "no response")}')
            return
        # A reset takes no simulated time, so the state it publishes has the stamp of the
        # one before it: the first newer state may be either. The one after it is not.
        self._skip_states = 1
        self.phase = 'running'
        self.watchdog.seen(time.monotonic())

    # ------------------------------------------------------------------ commands out
    def _command(self, u) -> None:
        self.command_pub.publish(Float64MultiArray(data=doubles(np.asarray(u, dtype=float))))

    def _on_watchdog(self) -> None:
        if self.phase == 'running' and self.watchdog.expired(time.monotonic()):
            missed = self.watchdog.missed(time.monotonic())
            self.episode.fault(f'no joint state for {missed} control periods (more than '
                               f'state_timeout_ticks = {self.watchdog.max_missed})')
            self._end()

    def _end(self) -> None:
        self._command(np.zeros(self.task.num_joints))  # safe: the controller holds zeros
        result = self.episode.result()
        result['policy_version'] = self.policy_version
        if self.rollout_dir:
            folder = pathlib.Path(self.rollout_dir)
            folder.mkdir(parents=True, exist_ok=True)
            (folder / 'robot_result.json').write_text(json.dumps(result, indent=1))
            if self.episode.trajectory is not None:
                write_rollout_csv(folder / self.task.rollout_file_name(self.episode.condition),
                                  self.episode.trajectory)
        if result['fault']:
            self._stop(f'fault: {result["fault"]}; zero torque commanded')
        else:
            self.get_logger().info(
                f'episode done: return {result["return"]:.3f} in {result["ticks"]} ticks, '
                f'templates {" ".join(self.task.template_names[p] for p in result["template_sequence"])}'
                f'{", fell" if result["fallen"] else ""}; zero torque commanded')
            self.phase = 'done'
            if not self.finished.done():
                self.finished.set_result(0)

    def _stop(self, why: str) -> None:
        self.phase = 'done'
        self.get_logger().error(why)
        if not self.finished.done():
            self.finished.set_result(why)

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
