"""The recorder node of `run_graph.py --record`: every topic of the graph into a rosbag2 bag.

    python mt_run/recorder.py BAG_DIR [--expect NODE ...] [--ros-args -r __node:=mt_recorder]

It subscribes to each topic of `mt_ros.topics.TOPIC_TYPES` with raw=True, with its
publishers' reliability and durability (transient local gets the latched /mt/templates and
/mt/policy) and a deep queue, and hands the CDR bytes as they arrive to `mt_run.bag.Bag` (nothing is
deserialised). It is a node like the others: `mt_recorder` in `ros2 node list`, with its
message counts on /diagnostics. run_graph.py starts it first and waits for its line
"recording N topics into BAG_DIR"; then, after starting each node of ``--expect``, for its
line "matched NODE": its subscriptions are matched with every publisher of that node (the
nodes start working as soon as they see each other, and a volatile message sent before the
recorder is matched is not in the bag). It stops the recorder last. On SIGINT or SIGTERM it takes in what
is still queued, closes the bag (metadata.yaml) and exits 0; when the bag cannot be written
it prints one line `[mt_recorder] error: ...` and exits 1.

It needs `rosbags` from PyPI (pinned in requirements.lock), for which ROS has no rosdep key,
so package.xml does not list it.
"""
from __future__ import annotations

import argparse
import importlib
import pathlib
import signal
import sys
import time

import rclpy
from ament_index_python.packages import get_package_share_directory
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from mt_ros import topics
from mt_ros.diagnostics import Diagnostics
from mt_ros.spin import make_ros_executor
from mt_run.bag import MATCHED_MARK, READY_MARK, Bag, BagError, make_typestore, offered_qos

NODE_NAME = 'mt_recorder'
#: the definitions of mt_msgs that the bag embeds (the ones colcon built the nodes' types from)
MSG_DIR = pathlib.Path(get_package_share_directory('mt_msgs')) / 'msg'
#: [-] queue of every subscription: when the recorder's callbacks lag behind for a moment (a
#: chunk compressed, the cores shared), it holds what arrived meanwhile (publishers keep 1-10)
RECORD_DEPTH = 1000
#: [s] at most this long to take in the messages still queued after a stop request
DRAIN_TIMEOUT = 5.0


def message_class(msgtype: str):
    """'mt_msgs/msg/Transition' -> the generated class (needed for the type support only)."""
    package, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


def subscription_qos(offered: QoSProfile) -> QoSProfile:
    """Compatible with the publishers' ``offered`` QoS, and deep."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(offered.depth, RECORD_DEPTH),
                      reliability=offered.reliability, durability=offered.durability)


def resolved(topic: str, namespace: str = '/') -> str:
    """The name a relative topic has in ``namespace``: what the bag records (/a/mt/...)."""
    return f'{namespace.rstrip("/")}/{topic}'


def namespace_of(argv: list[str]) -> str:
    """The node namespace a command line gives (``-r __ns:=/a``), '/' if none."""
    for arg in argv:
        if arg.startswith('__ns:='):
            return '/' + arg.split(':=', 1)[1].strip('/')
    return '/'


def bag_topics(namespace: str = '/') -> dict:
    """{resolved topic: (message type, offered QoS as the bag records it)} of every topic of
    the graph in ``namespace``."""
    return {resolved(topic, namespace): (msgtype, offered_qos(topics.TOPIC_QOS[topic]))
            for topic, msgtype in topics.TOPIC_TYPES.items()}


class RecorderNode(Node):
    """Writes every message of `topics.TOPIC_TYPES` into ``bag`` as it arrives. ``error`` is
    the first write failure (then nothing more is written)."""

    def __init__(self, bag: Bag, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.bag = bag
        self.error: str | None = None
        self.diagnostics = Diagnostics(self, state=lambda: f'recording into {bag.path}')
        self.subscriptions_by_topic = {
            topic: self.create_subscription(message_class(msgtype), topic,
                                            self._writer_of(topic),
                                            subscription_qos(topics.TOPIC_QOS[topic]), raw=True)
            for topic, msgtype in topics.TOPIC_TYPES.items()}

    def matched_nodes(self) -> set[str]:
        """Names of the nodes whose publishers on the recorded topics are all matched with
        this recorder's subscriptions."""
        known, unmatched = set(), set()
        for topic, subscription in self.subscriptions_by_topic.items():
            names = {info.node_name for info in self.get_publishers_info_by_topic(topic)}
            known |= names
            if subscription.get_publisher_count() < len(names):
                unmatched |= names  # which one is not matched yet cannot be told apart
        return known - unmatched

    def _writer_of(self, topic: str):
        name = self.resolve_topic_name(topic)  # as bag_topics named it: /NS/mt/...

        def on_message(data: bytes) -> None:
            if self.error is not None:
                return
            # the receive time, as rosbag2 stamps; taken here because the EventsExecutor of
            # the Jazzy wheels fails on callbacks that ask for the message info
            try:
                self.bag.write(name, time.time_ns(), data)
            except BagError as error:
                self.error = str(error)
                return
            self.diagnostics.counts[topic] += 1
        return on_message

    def received(self) -> int:
        return self.bag.messages


def drain(executor, node: RecorderNode, timeout: float = DRAIN_TIMEOUT) -> None:
    """Spin until three waits in a row bring no message (or ``timeout``): what the other
    nodes published before they stopped is in the bag."""
    deadline, quiet = time.monotonic() + timeout, 0
    while quiet < 3 and node.error is None and time.monotonic() < deadline:
        before = node.received()
        executor.spin_once(timeout_sec=0.05)
        quiet = quiet + 1 if node.received() == before else 0


def main() -> int:
    parser = argparse.ArgumentParser(description='Record every topic of the graph into a '
                                                 'rosbag2 bag (MCAP); stop with Ctrl-C.')
    parser.add_argument('bag', type=pathlib.Path, help='bag folder to create')
    parser.add_argument('--expect', nargs='*', default=[], metavar='NODE',
                        help=f'print "{MATCHED_MARK}NODE" once the publishers of NODE are '
                             'matched')
    args = parser.parse_args(remove_ros_args(sys.argv)[1:])

    # A stop request only sets a flag: the bag is closed outside any write, after the queues
    # are drained (rclpy's own handler would end the context before that).
    stop = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda number, frame: stop.append(number))
    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    node = executor = None
    try:
        try:
            typestore = make_typestore(MSG_DIR)
            bag = Bag(args.bag.resolve(), typestore, bag_topics(namespace_of(sys.argv)))
        except BagError as error:
            print(f'[{NODE_NAME}] error: {error}', file=sys.stderr, flush=True)
            return 1
        node = RecorderNode(bag)
        executor = make_ros_executor()
        executor.add_node(node)
        print(f'[{NODE_NAME}] {READY_MARK}{len(topics.TOPIC_TYPES)} topics into {bag.path}',
              file=sys.stderr, flush=True)
        expected = set(args.expect)

        def report_matches() -> None:
            for name in sorted(node.matched_nodes() & expected):
                print(f'[{NODE_NAME}] {MATCHED_MARK}{name}', file=sys.stderr, flush=True)
                expected.discard(name)
            if not expected:
                timer.cancel()
        timer = node.create_timer(0.1, report_matches)
        while not stop and node.error is None:
            executor.spin_once(timeout_sec=0.25)
        drain(executor, node)
        node.diagnostics.print_exit_line()
        if node.error is not None:
            bag.abort()
            print(f'[{NODE_NAME}] error: {node.error}; the bag is incomplete (no metadata.yaml)',
                  file=sys.stderr, flush=True)
            return 1
        try:
            bag.close()
        except BagError as error:
            print(f'[{NODE_NAME}] error: {error}', file=sys.stderr, flush=True)
            return 1
        print(f'[{NODE_NAME}] closed {bag.path}: {bag.messages} messages, '
              f'{bag.size_bytes() / 1e6:.1f} MB', file=sys.stderr, flush=True)
        return 0
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
