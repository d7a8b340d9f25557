"""A stand-in for the `ros2` CLI, which PyPI does not ship (README, "Inspecting a running graph").

    python scripts/topics.py list            topics with their types
    python scripts/topics.py nodes           nodes of the graph
    python scripts/topics.py echo TOPIC [-n N]   print N messages (default: until Ctrl-C)
    python scripts/topics.py hz TOPIC        message rate, printed every second

``--namespace NS`` (a graph started with ``run_graph.py --namespace NS``): list only its topics
and nodes, and resolve a relative TOPIC under it (``echo joint_states`` is
``/NS/joint_states``). With a system ROS 2 the real `ros2 topic list/echo/hz` and
`ros2 node list` do the same.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time

import _env

_env.ensure()

import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402


def message_class(type_name: str):
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def to_plain(msg, depth: int = 0, max_items: int = 12):
    """A message as nested dicts/lists, long arrays shortened so one message stays readable."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return {f: to_plain(getattr(msg, f), depth + 1) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)) or hasattr(msg, 'tolist'):
        items = list(msg)
        shown = [to_plain(v, depth + 1) for v in items[:max_items]]
        return shown + ([f'... ({len(items)} in all)'] if len(items) > max_items else [])
    return msg


def wait_for_type(node: Node, topic: str, timeout: float = 5.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        types = dict(node.get_topic_names_and_types())
        if topic in types:
            return types[topic][0]
        rclpy.spin_once(node, timeout_sec=0.1)
    raise SystemExit(f'topic {topic} not found within {timeout:.0f} s; is the graph running '
                     'in this ROS_DOMAIN_ID? (python scripts/topics.py list)')


def settle(node, quiet_s: float = 2.0, most_s: float = 5.0) -> None:
    """Spin until discovery has settled: the graph's nodes and topics unchanged for
    ``quiet_s`` (at most ``most_s``). A fixed wait missed the nodes of busy processes,
    which announce their names late on a loaded machine."""
    start = time.monotonic()
    seen, changed = None, start
    while time.monotonic() - changed < quiet_s and time.monotonic() - start < most_s:
        rclpy.spin_once(node, timeout_sec=0.1)
        now = (node.get_node_names_and_namespaces(), node.get_topic_names_and_types())
        if now != seen:
            seen, changed = now, time.monotonic()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('command', choices=('list', 'nodes', 'echo', 'hz'))
    parser.add_argument('topic', nargs='?')
    parser.add_argument('-n', type=int, default=0, help='echo: stop after N messages')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='the graph\'s namespace (run_graph.py --namespace): only its '
                             'topics and nodes; a relative TOPIC resolves under it')
    args = parser.parse_args()
    if args.command in ('echo', 'hz') and not args.topic:
        parser.error(f'{args.command} needs a TOPIC, e.g. /joint_states')
    rclpy.init()
    namespace = '/' + args.namespace.strip('/')
    node = Node('mt_topics_cli', namespace=namespace)
    mine = namespace.rstrip('/') + '/'  # what names of this namespace start with
    try:
        if args.command in ('list', 'nodes'):
            settle(node)
            if args.command == 'list':
                for name, types in sorted(node.get_topic_names_and_types()):
                    if name.startswith(mine):
                        print(f'{name} [{", ".join(types)}]')
            else:
                for name, ns in sorted(node.get_node_names_and_namespaces()):
                    full = f'{ns.rstrip("/")}/{name}'
                    if full.startswith(mine) and full != node.get_fully_qualified_name():
                        print(full)  # (not this tool's own node)
            return 0
        topic = node.resolve_topic_name(args.topic)  # as the graph's nodes resolve it
        cls = message_class(wait_for_type(node, topic))
        count, stamps = [0], []

        def on_message(msg):
            count[0] += 1
            if args.command == 'echo':
                print(to_plain(msg), flush=True)
                print('---', flush=True)
            else:
                stamps.append(time.monotonic())

        node.create_subscription(cls, topic, on_message, qos_profile_sensor_data)
        last = time.monotonic()
        while rclpy.ok() and not (args.n and count[0] >= args.n):
            rclpy.spin_once(node, timeout_sec=0.1)
            if args.command == 'hz' and time.monotonic() - last >= 1.0:
                last = time.monotonic()
                recent = [s for s in stamps if s > last - 5.0]
                rate = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 1 else 0.0
                print(f'average rate: {rate:.1f} Hz ({len(recent)} messages in the last 5 s)',
                      flush=True)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
