"""The links of one environment as visualization_msgs markers, for RViz or Foxglove (no rclpy).

A line strip through the joints and the tip (``mt_links``) and a sphere at each of them
(``mt_joints``), in the fixed frame ``world``: x horizontal, z up; angle 0 = upright, each
joint angle relative to the link before (q2 is relative to link 1).
"""
from __future__ import annotations

from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from mt_sim.robots import joint_positions

__all__ = ['link_points', 'link_markers']


def link_points(q, link_length) -> list[Point]:
    """The base, every joint after it and the tip [m] for joint angles ``q`` [rad]
    (`mt_sim.robots.joint_positions`; the robot's y up is the frame's z)."""
    return [Point(x=x, y=0.0, z=z) for x, z in zip(*joint_positions(q, link_length))]


def link_markers(q, link_length, stamp) -> MarkerArray:
    """The markers of joint angles ``q`` [rad] at time ``stamp`` (builtin_interfaces/Time)."""
    points = link_points(q, link_length)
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
    return MarkerArray(markers=[links, joints])
