"""The simulator node ``mt_sim``: a batch of pendulums behind ROS 2 topics (thin layer).

Interfaces (names in `mt_ros.topics`, as they resolve without a namespace; under ``/NS/`` in
namespace NS):

- publishes ``/mt/state_batch`` (mt_msgs/StateBatch, reliable, the last 1000 kept for a
  listener that lags): all B envs;
- subscribes ``/mt/effort_batch`` (mt_msgs/EffortBatch, reliable, depth 10);
- service ``/mt/reset_envs`` (mt_msgs/ResetEnvs): set states, then push (N s);
- publishes ``/joint_states`` (sensor_msgs/JointState, env ``joint_state_env``, names from
  the robot; reliable, the last 1000 kept) and ``/clock`` (rosgraph_msgs/Clock, simulated
  time), with every state, each while someone subscribes (a new subscriber gets the current
  one at once);
- publishes ``/mt/markers`` (visualization_msgs/MarkerArray: the links of env
  ``joint_state_env`` in frame ``world``) at ``marker_rate`` Hz, only while subscribed;
- publishes ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) once a second.

Modes (parameter ``mode``):

- ``lockstep`` (default): a state with step k is published; the EffortBatch with step k
  advances one control period and the state k+1 is published. Commands for another step
  (stale) or with wrong sizes / NaN / inf (malformed) are rejected with a log line saying
  why, counted in ``counts``, and never applied. A successful reset publishes a new state
  (step + 1), so a command in flight for the old step is stale.
  Start-up: the initial state (step 0) is published at construction and again whenever a
  new subscriber of /mt/state_batch matches (messages sent before discovery are lost). If
  no command advanced the simulation for ``republish_period`` s, the current state is
  published again (same step), so an executor that started late or lost a message is
  never stuck. A consumer must therefore answer each step once and ignore repeats; a
  repeated answer is rejected as stale and changes nothing.
- ``free_running``: a wall-clock timer at ``control_period`` advances the batch with the
  last valid command held (zero-order hold; zeros until the first); the command's step is
  not checked. With ``command_topic`` set (one environment), the simulator also takes
  std_msgs/Float64MultiArray torques there, in the order of the robot's joint names: the
  contract of a ros2_control forward effort controller (``<controller>/commands``), next
  to a joint_state_broadcaster's ``joint_states``. `mt_executor.robot_node` drives either.

StateBatch fields: ``effort`` is the torque actually applied during the last period (after
the limits; zero after a reset); ``fallen`` is sticky from the first state outside the joint
limits until that env is reset; ``header.stamp`` is simulated time = control periods
advanced (resets take none, so /clock never runs backwards). Angles are not wrapped.

Parameters (read-only unless noted; from a task's parameter file): ``robot``
(pendulum1 | pendulum2 | balancer2), ``num_envs``, ``control_period`` [s], ``substeps``,
``mode``, the robot's ``torque_limit`` [N m], ``link_length`` [m], ``link_mass`` [kg],
``link_com`` [m], ``link_inertia`` [kg m^2], ``joint_lower``/``joint_upper`` [rad] (one value
per joint each, unset/empty = robot default; an unset COM and inertia follow a changed length
and mass as a uniform rod's: `mt_sim.robots.robot_from_parameters`), ``initial_position``
[rad] (n or B*n values; unset/empty = upright), ``republish_period`` [s] (0 = never),
``joint_state_env`` (may be changed at run time), ``command_topic`` (free-running
``Float64MultiArray`` torques, see Modes). No seed: the simulator has no randomness.

All physics and bookkeeping are in ``mt_sim.batch`` / ``mt_sim.dynamics`` (no rclpy); this
module converts messages <-> numpy. Timers use the steady clock, also with use_sim_time.
"""
from __future__ import annotations

import array
import math
import sys
import time

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock as WallClock, ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter

from builtin_interfaces.msg import Time
from mt_msgs.msg import EffortBatch, StateBatch
from mt_msgs.srv import ResetEnvs
from rosgraph_msgs.msg import Clock
from geometry_msgs.msg import Point
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from mt_ros import topics
from mt_sim import dynamics as dyn
from mt_sim.batch import BatchSim
from mt_sim.robots import ROBOT_NAMES, ROBOT_PARAMETERS, robot_from_parameters
from mt_ros.diagnostics import Diagnostics
from mt_ros.spin import run_node

NODE_NAME = 'mt_sim'
MODES = ('lockstep', 'free_running')
MAX_ENVS = 100000  #: [-] upper end of the num_envs range


def _stamp(nanoseconds: int) -> Time:
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


class SimNode(Node):
    """Simulator node; ``**kwargs`` go to ``Node`` (tests pass context=, parameter_overrides=).

    Raises ``ValueError`` (or rclpy's InvalidParameterValueException) at construction for a
    parameter outside its allowed range or set; the message names what is allowed.
    Attributes for tests and tools: ``sim`` (the ``BatchSim``), ``model``, ``mode``,
    ``counts`` (Counter: applied, stale, malformed, resets, resets_refused, republished).
    """

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.diagnostics = Diagnostics(
            self, ('stale', 'malformed', 'resets_refused'),
            lambda: f'step {self.sim.step}' if hasattr(self, 'sim') else 'starting')
        self.counts = self.diagnostics.counts
        try:
            self._declare_parameters()
        except Exception:
            self.destroy_node()  # a refused parameter leaves no half-made node behind
            raise
        log = self.get_logger()

        self.state_pub = topics.create_publisher(
            self, StateBatch, topics.STATE_BATCH,
            event_callbacks=PublisherEventCallbacks(matched=self._on_state_matched))
        self._listening = set()  # of the views /joint_states and /clock (`_count_listeners`)
        self.joint_pub = topics.create_publisher(
            self, JointState, topics.JOINT_STATES,
            event_callbacks=self._count_listeners(topics.JOINT_STATES))
        self.clock_pub = topics.create_publisher(
            self, Clock, topics.CLOCK,
            event_callbacks=self._count_listeners(topics.CLOCK))
        self.effort_sub = self.create_subscription(EffortBatch, topics.EFFORT_BATCH, self._on_effort, topics.TICK_QOS)
        self.reset_srv = self.create_service(ResetEnvs, topics.RESET_ENVS, self._on_reset)
        if self._command_topic:
            self.command_sub = self.create_subscription(
                Float64MultiArray, self._command_topic, self._on_command, topics.TICK_QOS)

        self._state_msg = StateBatch(num_envs=self.sim.num_envs, num_joints=self.sim.num_joints,
                                     control_period=self.sim.control_period)
        self._joint_msg = JointState(name=list(self.model.joint_names))
        self._clock_msg = Clock()
        self._held = np.zeros((self.sim.num_envs, self.sim.num_joints))  # free-running command
        self._subscribers = 0
        self._last_publish = time.monotonic()

        # Timers run on the steady wall clock even if use_sim_time is set: the simulator is
        # the source of /clock, and a timer on its own stalled sim time would never fire.
        steady = WallClock(clock_type=ClockType.STEADY_TIME)
        if self.mode == 'free_running':
            self._tick_timer = self.create_timer(self.sim.control_period, self._on_tick, clock=steady)
        elif self._republish_period > 0.0:
            self._republish_timer = self.create_timer(self._republish_period, self._on_republish_timer,
                                                      clock=steady)
        self._stats_timer = self.create_timer(10.0, self._log_counts, clock=steady)
        self.marker_pub = topics.create_publisher(self, MarkerArray, topics.MARKERS)
        if self._marker_rate > 0.0:
            self._marker_timer = self.create_timer(1.0 / self._marker_rate,
                                                   self._publish_markers, clock=steady)
        self.publish_state()
        limits = ', '.join(f'{n} +-{t:g} N m' for n, t in zip(self.model.joint_names, self.model.torque_limit))
        body = ', '.join(f'{l:g} m {m:g} kg' for l, m in zip(self.model.link_length, self.model.link_mass))
        log.info(f'{self.model.name} x {self.sim.num_envs} envs, {self.mode}, control period '
                 f'{self.sim.control_period * 1e3:g} ms, {self.sim.substeps} RK4 substeps, '
                 f'links {body}, torque limits {limits}')

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        def desc(text, read_only=True, **ranges):
            return ParameterDescriptor(description=text, read_only=read_only, **ranges)

        robot = self.declare_parameter('robot', 'pendulum2', desc(
            f'robot model: one of {", ".join(ROBOT_NAMES)}')).value
        num_envs = self.declare_parameter('num_envs', 1, desc(
            '[-] B, environments simulated together',
            integer_range=[IntegerRange(from_value=1, to_value=MAX_ENVS, step=1)])).value
        period = self.declare_parameter('control_period', dyn.CONTROL_PERIOD, desc(
            '[s] simulated time between two states (one command per period)',
            floating_point_range=[FloatingPointRange(from_value=1e-4, to_value=1.0, step=0.0)])).value
        substeps = self.declare_parameter('substeps', dyn.DEFAULT_SUBSTEPS, desc(
            '[-] RK4 steps per control period',
            integer_range=[IntegerRange(from_value=1, to_value=1000, step=1)])).value
        mode = self.declare_parameter('mode', 'lockstep', desc(
            f'stepping: {" | ".join(MODES)}')).value
        # the robot: one value per joint each (mt_sim.robots.robot_from_parameters)
        robot_values = {name: self.declare_parameter(name, Parameter.Type.DOUBLE_ARRAY, desc(
            text if 'unset' in text else f'{text}; unset or empty = the robot default')).value
            for name, text in ROBOT_PARAMETERS.items()}
        initial = self.declare_parameter('initial_position', Parameter.Type.DOUBLE_ARRAY, desc(
            '[rad] start angles: n (every env) or B*n values; unset or empty = upright')).value
        self._republish_period = self.declare_parameter('republish_period', 0.5, desc(
            '[s] lockstep: publish the current state again after this long without a command '
            '(0 = never)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=60.0, step=0.0)])).value
        self._joint_state_env = self.declare_parameter('joint_state_env', 0, desc(
            '[-] environment shown on /joint_states and /mt/markers (run_graph.py: the first '
            'greedy one)', read_only=False,
            integer_range=[IntegerRange(from_value=0, to_value=num_envs - 1, step=1)])).value
        self._marker_rate = self.declare_parameter('marker_rate', 20.0, desc(
            '[Hz] how often /mt/markers shows the links (only while someone subscribes; '
            '0 = never)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1000.0,
                                                     step=0.0)])).value

        self._command_topic = self.declare_parameter('command_topic', '', desc(
            'free_running, one env: also take std_msgs/Float64MultiArray torques on this topic '
            '(a ros2_control forward effort controller\'s <controller>/commands); empty: none'
        )).value

        if robot not in ROBOT_NAMES:
            raise ValueError(f"parameter 'robot' is {robot!r}; allowed: {', '.join(ROBOT_NAMES)}")
        if mode not in MODES:
            raise ValueError(f"parameter 'mode' is {mode!r}; allowed: {', '.join(MODES)}")
        try:
            self.model = robot_from_parameters(robot, robot_values)
        except ValueError as error:
            raise ValueError(f'robot parameter refused: {error}') from None
        try:
            self.sim = BatchSim(self.model, num_envs, period, substeps, initial_position=initial)
        except ValueError as error:
            raise ValueError(f"parameter refused: {error}") from None
        self.mode = mode
        if self._command_topic and (mode != 'free_running' or num_envs != 1):
            raise ValueError(f"parameter 'command_topic' needs mode free_running and num_envs 1 "
                             f"(one robot in real time), got {mode} and {num_envs}")
        self.add_post_set_parameters_callback(self._on_parameters_set)

    def _on_parameters_set(self, parameters) -> None:
        for p in parameters:  # ranges and read-only were enforced by rclpy already
            if p.name == 'joint_state_env':
                self._joint_state_env = p.value

    # ------------------------------------------------------------------ publishing
    def publish_state(self) -> None:
        """Publish the current batch on /mt/state_batch, one env on /joint_states, and /clock."""
        sim, n = self.sim, self.sim.num_joints
        stamp = _stamp(sim.sim_time_ns)
        msg = self._state_msg
        msg.header.stamp = stamp
        msg.step = sim.step
        msg.position = topics.doubles(sim.state[:, :n])
        msg.velocity = topics.doubles(sim.state[:, n:])
        msg.effort = topics.doubles(sim.applied)
        msg.fallen = sim.fallen.tolist()
        self.state_pub.publish(msg)

        for view in self._listening:
            self._publish_view(view, stamp)
        self._last_publish = time.monotonic()

    def _publish_view(self, topic: str, stamp) -> None:
        """/joint_states (env ``joint_state_env``) or /clock at the current state."""
        sim, n = self.sim, self.sim.num_joints
        if topic == topics.JOINT_STATES:
            e = self._joint_state_env
            joint = self._joint_msg
            joint.header.stamp = stamp
            joint.position = sim.state[e, :n].tolist()
            joint.velocity = sim.state[e, n:].tolist()
            joint.effort = sim.applied[e].tolist()
            self.joint_pub.publish(joint)
        else:
            self._clock_msg.clock = stamp
            self.clock_pub.publish(self._clock_msg)

    def _count_listeners(self, topic: str) -> PublisherEventCallbacks:
        """The views for people and tools cost a conversion each: they are published only
        while someone listens, which these matched events keep track of (asking on every
        tick costs a call into rcl each). A new listener gets the current state at once."""
        def matched(status) -> None:
            if status.current_count:
                self._listening.add(topic)
                if status.current_count_change > 0:
                    self._publish_view(topic, _stamp(self.sim.sim_time_ns))
            else:
                self._listening.discard(topic)
        return PublisherEventCallbacks(matched=matched)

    def _on_state_matched(self, status) -> None:
        count = self.state_pub.get_subscription_count()
        if count > self._subscribers:
            self.get_logger().debug(f'{self.state_pub.topic_name}: {count} subscriber(s); '
                                    f'publishing step {self.sim.step}')
            self.publish_state()
        self._subscribers = count

    def _on_republish_timer(self) -> None:
        if time.monotonic() - self._last_publish >= self._republish_period:
            self.counts['republished'] += 1
            self.publish_state()

    # ------------------------------------------------------------------ commands
    def _on_effort(self, msg: EffortBatch) -> None:
        effort = msg.effort
        effort = np.frombuffer(effort, dtype=np.float64) if isinstance(effort, array.array) else effort
        lockstep = self.mode == 'lockstep'
        torque, error = self.sim.check_effort(effort, msg.num_envs, msg.num_joints,
                                              msg.step if lockstep else None)
        if error is not None:
            kind, why = error
            self.counts[kind] += 1
            self.get_logger().warning(
                f'rejected {kind} EffortBatch (step {msg.step}): {why} '
                f'[stale {self.counts["stale"]}, malformed {self.counts["malformed"]} so far]',
                throttle_duration_sec=1.0)
            return
        self.counts['applied'] += 1
        if lockstep:
            self._advance(torque)
            self.publish_state()
        else:
            self._held = torque.copy()

    def _on_command(self, msg: Float64MultiArray) -> None:
        """A forward effort controller's command: n torques [N m], held until the next."""
        torque, error = self.sim.check_effort(np.asarray(msg.data, dtype=float), 1,
                                              self.sim.num_joints, None)
        if error is not None:
            kind, why = error
            self.counts[kind] += 1
            self.get_logger().warning(f'rejected {kind} command on {self._command_topic}: '
                                      f'{why}', throttle_duration_sec=1.0)
            return
        self.counts['applied'] += 1
        self._held = torque.copy()

    def _advance(self, torque) -> None:
        started = time.perf_counter()
        self.sim.advance(torque)
        self.diagnostics.seconds['physics'] += time.perf_counter() - started

    def _on_tick(self) -> None:
        self._advance(self._held)
        self.publish_state()

    def _on_reset(self, request: ResetEnvs.Request, response: ResetEnvs.Response):
        why = self.sim.reset(request.env_ids, request.position, request.velocity, request.push)
        if why is not None:
            self.counts['resets_refused'] += 1
            self.get_logger().warning(f'refused reset: {why}')
            response.success, response.message, response.step = False, why, self.sim.step
            return response
        self.counts['resets'] += 1
        self.publish_state()
        ids = len(request.env_ids) or self.sim.num_envs
        response.success, response.step = True, self.sim.step
        response.message = f'reset {ids} env(s){", pushed" if len(request.push) else ""}; step {self.sim.step}'
        return response

    def _publish_markers(self) -> None:
        """The links of the shown environment as a line strip in the fixed frame ``world``
        (x horizontal, z up; angle 0 = upright), for RViz or Foxglove."""
        if self.marker_pub.get_subscription_count() == 0:
            return  # nobody looks: no work, no traffic
        q = self.sim.state[self._joint_state_env, :self.sim.num_joints]
        points, angle, x, z = [Point()], 0.0, 0.0, 0.0
        for qj, length in zip(q, self.model.link_length):
            angle += float(qj)  # q2 is relative to link 1
            x, z = x + length * math.sin(angle), z + length * math.cos(angle)
            points.append(Point(x=x, y=0.0, z=z))
        stamp = _stamp(self.sim.sim_time_ns)
        links = Marker(ns='mt_links', id=0, type=Marker.LINE_STRIP, action=Marker.ADD,
                       points=points)
        joints = Marker(ns='mt_joints', id=1, type=Marker.SPHERE_LIST, action=Marker.ADD,
                        points=points)
        for marker, width, rgb in ((links, 0.06, (0.12, 0.47, 0.71)),
                                   (joints, 0.12, (0.2, 0.2, 0.2))):
            marker.header.frame_id, marker.header.stamp = 'world', stamp
            marker.pose.orientation.w = 1.0
            marker.scale.x = marker.scale.y = marker.scale.z = width
            marker.color.r, marker.color.g, marker.color.b = rgb
            marker.color.a = 1.0
        self.marker_pub.publish(MarkerArray(markers=[links, joints]))
        self.counts['markers'] += 1

    def destroy_node(self):
        if hasattr(self, 'sim'):  # a node refused during construction has nothing to count
            print(f'[mt_sim] {self.counts_text()}', file=sys.stderr)  # the context may be gone
            self.diagnostics.print_exit_line()
        return super().destroy_node()

    def counts_text(self) -> str:
        c = self.counts
        return (f'step {self.sim.step}: applied {c["applied"]}, stale {c["stale"]}, malformed '
                f'{c["malformed"]}, resets {c["resets"]} (refused {c["resets_refused"]}), '
                f'republished {c["republished"]}')

    def _log_counts(self) -> None:
        log = self.get_logger().warning if self.diagnostics.rejected() else self.get_logger().info
        log(self.counts_text())


def main(args=None) -> int:
    """``ros2 run mt_sim sim_node`` / ``python -m mt_sim.sim_node [--ros-args ...]``."""
    return run_node(SimNode, 'mt_sim', args)


if __name__ == '__main__':
    sys.exit(main())
