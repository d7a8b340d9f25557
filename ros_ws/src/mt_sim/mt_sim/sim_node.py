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

Modes (parameter ``mode``, `mt_sim.stepping`): ``lockstep`` (default) advances one period
per EffortBatch of the current step; a stale or malformed one is rejected with a log line
saying why, counted in ``counts``, never applied. ``free_running`` advances on a wall-clock
timer with the last valid command held (also from ``command_topic``, a forward effort
controller's contract). `mt_executor.robot_node` drives either.

StateBatch: its fields in mt_msgs/StateBatch.msg, steps, simulated time (``header.stamp``,
also /clock) and sticky falls in `mt_sim.batch`; angles are not wrapped.
Parameters: `mt_sim.sim_parameters`. All physics and bookkeeping are in ``mt_sim.batch`` /
``mt_sim.dynamics`` / ``mt_sim.stepping``, the markers in ``mt_sim.markers`` (no rclpy); this
module converts messages <-> numpy. Timers use the steady clock, also with use_sim_time.
"""
from __future__ import annotations

import sys

from rclpy.clock import Clock as WallClock, ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter

from builtin_interfaces.msg import Time
from mt_msgs.msg import EffortBatch, StateBatch
from mt_msgs.srv import ResetEnvs
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from mt_ros import topics
from mt_ros.diagnostics import Diagnostics
from mt_ros.parameters import declare
from mt_ros.spin import run_node
from mt_sim.markers import link_markers
from mt_sim.sim_parameters import SIM_PARAMETERS, sim_from_parameters
from mt_sim.stepping import Stepping

NODE_NAME = 'mt_sim'


def _stamp(nanoseconds: int) -> Time:
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


class SimNode(Node):
    """Simulator node; ``**kwargs`` go to ``Node`` (tests pass context=, parameter_overrides=).

    Raises ``ValueError`` (or rclpy's InvalidParameterValueException) at construction for a
    parameter outside its allowed range or set; the message names what is allowed.
    For tests and tools: ``sim`` (the ``BatchSim``), ``model``, ``mode``, ``stepping`` (the
    `mt_sim.stepping.Stepping`, with the held command), ``counts`` (its Counter)."""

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

        self.state_pub = topics.create_publisher(
            self, StateBatch, topics.STATE_BATCH,
            event_callbacks=PublisherEventCallbacks(matched=self._on_state_matched))
        self._listening = set()  # of the views /joint_states and /clock (`_count_listeners`)
        self.joint_pub, self.clock_pub = (
            topics.create_publisher(self, kind, topic, event_callbacks=self._count_listeners(topic))
            for kind, topic in ((JointState, topics.JOINT_STATES), (Clock, topics.CLOCK)))
        self.effort_sub = self.create_subscription(EffortBatch, topics.EFFORT_BATCH, self._on_effort, topics.TICK_QOS)
        self.reset_srv = self.create_service(ResetEnvs, topics.RESET_ENVS, self._on_reset)
        if self._command_topic:
            self.command_sub = self.create_subscription(
                Float64MultiArray, self._command_topic, self._on_command, topics.TICK_QOS)

        self._state_msg = StateBatch(num_envs=self.sim.num_envs, num_joints=self.sim.num_joints,
                                     control_period=self.sim.control_period)
        self._joint_msg = JointState(name=list(self.model.joint_names))
        self._clock_msg = Clock()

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
        self.get_logger().info(self.stepping.describe())

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        values = {}
        for name, (default, text, lower, upper) in SIM_PARAMETERS.items():
            shown = name == 'joint_state_env'  # may change at run time, within the batch
            values[name] = declare(
                self, name, Parameter.Type.DOUBLE_ARRAY if default is None else default, text,
                lower, values['num_envs'] - 1 if shown else upper, read_only=not shown)
        v = values
        self._republish_period, self._joint_state_env = v['republish_period'], v['joint_state_env']
        self._marker_rate, self._command_topic = v['marker_rate'], v['command_topic']
        self.sim = sim_from_parameters(values)
        self.model, self.mode = self.sim.model, values['mode']
        self.stepping = Stepping(self.sim, self.mode, self.counts, self.diagnostics.seconds,
                                 self._republish_period)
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
        self.stepping.published()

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
        """The views for people and tools cost a conversion each: published only while
        someone listens, which these matched events track (asking every tick costs a call
        into rcl). A new listener gets the current state at once."""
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
        if self.stepping.more_subscribers(count):
            self.get_logger().debug(f'{self.state_pub.topic_name}: {count} subscriber(s); '
                                    f'publishing step {self.sim.step}')
            self.publish_state()

    def _on_republish_timer(self) -> None:
        if self.stepping.republish_due():
            self.publish_state()

    # ------------------------------------------------------------------ commands
    def _on_effort(self, msg: EffortBatch) -> None:
        problem = self.stepping.effort(topics.as_array(msg.effort), msg.num_envs,
                                       msg.num_joints, msg.step)
        if problem:
            self.get_logger().warning(problem, throttle_duration_sec=1.0)
        elif self.stepping.lockstep:
            self.publish_state()

    def _on_command(self, msg: Float64MultiArray) -> None:
        """A forward effort controller's command: n torques [N m], held until the next."""
        problem = self.stepping.command(msg.data, self._command_topic)
        if problem:
            self.get_logger().warning(problem, throttle_duration_sec=1.0)

    def _on_tick(self) -> None:
        self.stepping.tick()
        self.publish_state()

    def _on_reset(self, request: ResetEnvs.Request, response: ResetEnvs.Response):
        response.success, response.message = self.stepping.reset(
            request.env_ids, request.position, request.velocity, request.push)
        if not response.success:
            self.get_logger().warning(f'refused reset: {response.message}')
        else:
            self.publish_state()
        response.step = self.sim.step
        return response

    def _publish_markers(self) -> None:
        """The links of the shown environment (`mt_sim.markers`)."""
        if self.marker_pub.get_subscription_count() == 0:
            return  # nobody looks: no work, no traffic
        q = self.sim.state[self._joint_state_env, :self.sim.num_joints]
        self.marker_pub.publish(link_markers(q, self.model.link_length,
                                             _stamp(self.sim.sim_time_ns)))
        self.counts['markers'] += 1

    def destroy_node(self):
        if hasattr(self, 'stepping'):  # a node refused during construction has nothing to count
            print(f'[mt_sim] {self.stepping.counts_text()}', file=sys.stderr)  # the context may be gone
            self.diagnostics.print_exit_line()
        return super().destroy_node()

    def _log_counts(self) -> None:
        self.diagnostics.log(self.stepping.counts_text())


def main(args=None) -> int:
    """``ros2 run mt_sim sim_node`` / ``python -m mt_sim.sim_node [--ros-args ...]``."""
    return run_node(SimNode, 'mt_sim', args)


if __name__ == '__main__':
    sys.exit(main())
