"""scripts/topics.py, the stand-in for the ros2 CLI: it lists a live graph's nodes and topics
under a namespace, and nothing of another namespace. The graph: two nodes of this process,
spinning, in the in-process tests' ROS domain."""
import os
import subprocess
import threading

from conftest import ROOT, script

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String


def topics(*args) -> str:
    result = subprocess.run(script('topics', *args), capture_output=True, text=True,
                            timeout=120, env=dict(os.environ), cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def listing(*args, expected) -> list[str]:
    """The lines of ``topics.py ARGS``, asked again (at most 4 times) while some of
    ``expected`` are missing: DDS discovery between two new participants on one machine
    now and then takes longer than the tool's wait. Extra lines are never waited away."""
    for _ in range(4):
        lines = topics(*args).splitlines()
        if set(lines) >= set(expected):
            break
    return lines


def test_nodes_and_list_show_the_namespace_asked_for(context):
    mine = Node('talker', namespace='cli_a', context=context)
    other = Node('talker', namespace='cli_b', context=context)
    executor = SingleThreadedExecutor(context=context)
    for node in (mine, other):
        node.create_publisher(String, 'chatter', 1)
        executor.add_node(node)
    spinning = threading.Thread(target=executor.spin, daemon=True)
    spinning.start()
    try:
        nodes, chatter = ['/cli_a/talker'], ['/cli_a/chatter [std_msgs/msg/String]']
        assert listing('nodes', '--namespace', 'cli_a', expected=nodes) == nodes
        assert listing('list', '--namespace', 'cli_a', expected=chatter) == chatter
    finally:
        executor.shutdown()
        spinning.join(timeout=10)
        mine.destroy_node()
        other.destroy_node()
