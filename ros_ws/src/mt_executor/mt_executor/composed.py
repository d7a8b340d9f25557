"""The simulator and the executor nodes in one process: ``python -m mt_executor.composed``.

The same two nodes with the same names, topics and parameters as when each runs in a
process of its own (the ros2 CLI sees both), on one rclpy executor. What it saves is the
trip between two processes on every control tick: no tick waits for the other process to
be scheduled (on two cores, three busy processes take turns), and the lockstep topics
(/mt/state_batch, /mt/effort_batch) are handed over within the process instead of through
DDS (`mt_ros.local_topics`, what rclcpp calls intra-process communication; they still go
over DDS too while someone else subscribes). ``run_graph.py`` starts them this way by
default (``--separate`` for one process each; ``MT_LOCAL_TOPICS=off`` keeps the
one process but sends the lockstep through DDS). Exit status as `mt_ros.spin.run_node`: 0
when the executor finished.
"""
from __future__ import annotations

import sys

from mt_ros import topics
from mt_sim.sim_node import SimNode
from mt_ros.spin import run_nodes

from mt_executor.executor_node import ExecutorNode


def main(args=None) -> int:
    return run_nodes([('mt_sim', SimNode), ('mt_executor', ExecutorNode)], args,
                     local_topics=(topics.STATE_BATCH, topics.EFFORT_BATCH))


if __name__ == '__main__':
    sys.exit(main())
