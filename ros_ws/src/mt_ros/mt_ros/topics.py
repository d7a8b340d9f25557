"""The graph's wiring: every topic and service name and its QoS, in one place.

All nodes import these from this package, which sits at the bottom beside mt_msgs. See
docs/architecture.md for who publishes what.

The names are relative, so they resolve under the node's namespace: ``mt/state_batch`` is
``/mt/state_batch`` for a node without one (as always) and ``/a/mt/state_batch`` for a node
started with ``-r __ns:=/a`` (``run_graph.py --namespace a``: two graphs in one ROS domain
without crosstalk). Compare or print the resolved name: ``node.resolve_topic_name(name)``.
The simulated clock is namespaced too (``/a/clock``): a ``use_sim_time`` node outside the
graph listens on ``/clock`` and needs ``-r /clock:=/a/clock``.

How arrays travel on them: `doubles` fills a float64[] field, `as_array` reads one
(`mt_ros.arrays`, importable without rclpy).
"""
from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mt_ros.arrays import as_array, doubles  # noqa: F401  (the nodes use them from here)

# simulator <-> executor, one message per control tick
STATE_BATCH = 'mt/state_batch'         #: mt_msgs/StateBatch, simulator -> executor
EFFORT_BATCH = 'mt/effort_batch'       #: mt_msgs/EffortBatch, executor -> simulator
RESET_ENVS = 'mt/reset_envs'           #: mt_msgs/srv/ResetEnvs, served by the simulator
JOINT_STATES = 'joint_states'          #: sensor_msgs/JointState of one environment
CLOCK = 'clock'                        #: rosgraph_msgs/Clock, simulated time
MARKERS = 'mt/markers'                 #: visualization_msgs/MarkerArray, the links of one env
# executor <-> learner
TEMPLATES = 'mt/templates'             #: mt_msgs/TaskTemplates, executor -> learner, latched
TRANSITIONS = 'mt/transitions'         #: mt_msgs/Transition, executor -> learner
EPISODES = 'mt/episodes'               #: mt_msgs/EpisodeSummary, executor -> learner
POLICY = 'mt/policy'                   #: mt_msgs/Policy, learner -> executor, latched
LEARNER_PROGRESS = 'mt/learner_progress'   #: mt_msgs/LearnerProgress, learner -> anyone
DIAGNOSTICS = 'diagnostics'            #: diagnostic_msgs/DiagnosticArray, every node: counts

#: lockstep ticks, subscribers: reliable, a short queue (one message in flight per tick, and
#: a live executor takes fresh states, not a backlog)
TICK_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: lockstep ticks, publishers: the last 1000 ticks stay with the publisher, so a subscriber
#: whose process got no CPU for a moment (a recorder on busy cores) has the ticks it missed
#: resent by reliable delivery; with 10, a stall of more than 10 ticks lost them
TICK_PUB_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
#: the newest message stays for late joiners (policies, template specs)
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         history=HistoryPolicy.KEEP_LAST)
#: learning data: reliable. The publisher keeps the last 100000 transitions (some 35 MB) for
#: a learner that lags, so that a batch of thousands of episodes never makes it wait; beyond
#: that its `PacedPublisher` waits for the learner: a batch of any size arrives whole
DATA_QOS = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)
#: one summary per episode, paced as well
EPISODE_QOS = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST)

#: every topic of the graph -> its message type, for tools that subscribe to all of them
#: without discovery (the recorder of run_graph.py --record)
TOPIC_TYPES = {
    STATE_BATCH: 'mt_msgs/msg/StateBatch',
    EFFORT_BATCH: 'mt_msgs/msg/EffortBatch',
    JOINT_STATES: 'sensor_msgs/msg/JointState',
    CLOCK: 'rosgraph_msgs/msg/Clock',
    MARKERS: 'visualization_msgs/msg/MarkerArray',
    TEMPLATES: 'mt_msgs/msg/TaskTemplates',
    TRANSITIONS: 'mt_msgs/msg/Transition',
    EPISODES: 'mt_msgs/msg/EpisodeSummary',
    POLICY: 'mt_msgs/msg/Policy',
    LEARNER_PROGRESS: 'mt_msgs/msg/LearnerProgress',
    DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
}
#: every topic -> the QoS its publishers offer (a subscriber needs a compatible one: reliable,
#: and transient local on the latched topics to get their last message)
TOPIC_QOS = {
    STATE_BATCH: TICK_PUB_QOS,
    EFFORT_BATCH: TICK_PUB_QOS,
    JOINT_STATES: TICK_PUB_QOS,
    CLOCK: QoSProfile(depth=1),
    MARKERS: QoSProfile(depth=10),
    TEMPLATES: LATCHED_QOS,
    TRANSITIONS: DATA_QOS,
    EPISODES: EPISODE_QOS,
    POLICY: LATCHED_QOS,
    LEARNER_PROGRESS: QoSProfile(depth=10),
    DIAGNOSTICS: QoSProfile(depth=10),
}


def create_publisher(node, msg_type, topic: str, **kwargs):
    """``node``'s publisher on ``topic`` with the QoS of `TOPIC_QOS`, the profile the bag
    records as offered: no publisher of the graph picks its own."""
    return node.create_publisher(msg_type, topic, TOPIC_QOS[topic], **kwargs)



_NO_WAIT = Duration(seconds=0)


class PacedPublisher:
    """A reliable publisher that lets go of no message before its subscribers have it.

    A keep-last publisher drops the oldest message of its history once ``depth`` newer
    ones wait there, whether its subscribers got it or not. A subscriber's queue holds at
    most 5000 messages however deep its QoS (Fast DDS's resource limits), then refuses, and
    DDS resends the refused ones later from the publisher's history: so a batch of 20000
    episodes (some 80000 transitions), published faster than a busy learner took them,
    lost thousands. Once half the depth is unconfirmed, `publish` therefore waits until
    every reliable subscriber confirmed what it got, with a log line every 10 s while it
    waits. Confirmations come with DDS's heartbeats, a second or more apart: it first looks
    without waiting, from a quarter of the depth on. A healthy run publishes the same
    messages in the same order, at most later. (Fast DDS never resends to a subscriber in
    the publisher's own process: the learner runs in a process of its own.)
    """

    def __init__(self, publisher, log):
        self.publisher, self.log = publisher, log
        self.topic_name = publisher.topic_name
        self._limit = max(1, publisher.qos_profile.depth // 2)
        self._unconfirmed = 0  # published since every subscriber last confirmed all

    def publish(self, msg) -> None:
        publisher = self.publisher
        if self._unconfirmed >= self._limit // 2 and publisher.wait_for_all_acked(_NO_WAIT):
            self._unconfirmed = 0
        while self._unconfirmed >= self._limit:
            if publisher.wait_for_all_acked(Duration(seconds=1.0)):
                self._unconfirmed = 0
            else:
                self.log.info(f'{self.topic_name}: waiting for its subscribers to take '
                              f'{self._unconfirmed} messages, so that none is lost',
                              throttle_duration_sec=10.0)
        publisher.publish(msg)
        self._unconfirmed += 1
