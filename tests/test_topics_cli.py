"""scripts/topics.py, the stand-in for the ros2 CLI: it lists a live graph's nodes and topics
under a namespace, and nothing of another namespace. The graph: two nodes of this process,
in the in-process tests' ROS domain."""
import os
import subprocess

from conftest import ROOT, script

from rclpy.node import Node
from std_msgs.msg import String


def topics(*args) -> str:
    result = subprocess.run(script('topics', *args), capture_output=True, text=True,
                            timeout=120, env=dict(os.environ), cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def test_nodes_and_list_show_the_namespace_asked_for(context):
    mine = Node('talker', namespace='cli_a', context=context)
    other = Node('talker', namespace='cli_b', context=context)
    mine.create_publisher(String, 'chatter', 1)
    other.create_publisher(String, 'chatter', 1)
    try:
        assert topics('nodes', '--namespace', 'cli_a').split() == ['/cli_a/talker']
        assert topics('list', '--namespace', 'cli_a').splitlines() == \
            ['/cli_a/chatter [std_msgs/msg/String]']
    finally:
        mine.destroy_node()
        other.destroy_node()
