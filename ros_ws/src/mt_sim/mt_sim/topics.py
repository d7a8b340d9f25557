"""The graph's wiring: every topic and service name and its QoS, in one place.

All three nodes import these (mt_sim is the package that imports no other project package,
so the names of the executor's and learner's topics live here too). See the README,
"Architecture", for who publishes what.

The names are relative, so they resolve under the node's namespace: ``mt/state_batch`` is
``/mt/state_batch`` for a node without one (as always) and ``/a/mt/state_batch`` for a node
started with ``-r __ns:=/a`` (``run_graph.py --namespace a``: two graphs in one ROS domain
without crosstalk). Compare or print the resolved name: ``node.resolve_topic_name(name)``.
The simulated clock is namespaced too (``/a/clock``): a ``use_sim_time`` node outside the
graph listens on ``/clock`` and needs ``-r /clock:=/a/clock``.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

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

#: lockstep ticks: reliable, a short queue (one message in flight per tick)
TICK_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: the newest message stays for late joiners (policies, template specs)
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         history=HistoryPolicy.KEEP_LAST)
#: learning data: reliable, deep enough for a whole batch in flight
DATA_QOS = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)
#: one summary per episode
EPISODE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST)
