"""What every node accepted and refused, on /diagnostics (the ROS convention) and at exit.

A node counts its messages in ``Diagnostics.counts`` (a Counter, by kind); the kinds in
``rejected_kinds`` are refusals. Once a second it publishes a diagnostic_msgs/DiagnosticArray
with one status: level WARN when something was refused, the node's state as the message and
every count as a key/value pair (``ros2 topic echo /diagnostics``, rqt_runtime_monitor and
Foxglove show it). At exit it prints one line ``[NODE] counts {json}`` to stderr (its log),
which run_graph.py reads to report refusals at the end of a run and, from ``seconds`` (the
time each node spent in its pure core), where the run's time went.
"""
from __future__ import annotations

import json
import sys
from collections import Counter

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from mt_ros import topics

EXIT_MARK = 'counts '  #: the exit line is ``[NODE] counts {...}``


class Diagnostics:
    def __init__(self, node, rejected_kinds=(), state=None, period: float = 1.0):
        """``state()``: a few words on what the node is doing (default 'running')."""
        self.node = node
        self.counts: Counter = Counter()
        #: [s] time spent in the node's pure core, by kind (where a run's time went)
        self.seconds: Counter = Counter()
        self.rejected_kinds = tuple(rejected_kinds)
        self.state = state or (lambda: 'running')
        self._pub = topics.create_publisher(node, DiagnosticArray, topics.DIAGNOSTICS)
        node.create_timer(period, self.publish)

    def rejected(self) -> dict:
        """{kind: count} of the refusals so far (non-zero only)."""
        return {k: self.counts[k] for k in self.rejected_kinds if self.counts[k]}

    def publish(self) -> None:
        refused = self.rejected()
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if refused else DiagnosticStatus.OK,
            name=self.node.get_fully_qualified_name(), hardware_id='mt',
            message=self.state() + (f'; refused {sum(refused.values())}' if refused else ''),
            values=[KeyValue(key=k, value=str(v)) for k, v in sorted(self.counts.items())]
            + [KeyValue(key=f'{k}_s', value=f'{v:.3f}') for k, v in sorted(self.seconds.items())])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)

    def log(self, text: str) -> None:
        """``text`` in the node's log, as a warning once something was refused. One call
        site per severity: rclpy refuses a call site whose severity changes (ValueError)."""
        if self.rejected():
            self.node.get_logger().warning(text)
        else:
            self.node.get_logger().info(text)

    def print_exit_line(self) -> None:
        """The counts as one line on stderr (works after the context is gone)."""
        print(f'[{self.node.get_name()}] {EXIT_MARK}'
              f'{json.dumps({"counts": dict(self.counts), "rejected": self.rejected(), "seconds": {k: round(v, 3) for k, v in self.seconds.items()}})}',
              file=sys.stderr, flush=True)


def read_exit_lines(log_text: str) -> dict[str, dict]:
    """{node: {'counts', 'rejected'}} of every node's last exit line in a log (a process
    that runs several nodes writes one line per node)."""
    found = {}
    for line in log_text.splitlines():
        head, _, rest = line.partition('] ' + EXIT_MARK)
        if rest and head.startswith('['):
            try:
                found[head[1:]] = json.loads(rest)
            except json.JSONDecodeError:
                pass
    return found
