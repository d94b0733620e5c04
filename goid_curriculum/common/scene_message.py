"""The scene and the agent as ROS messages: what the sim and the policy node publish for RViz (docs/design.md §3).

`scene_message` fills a visualization_msgs/MarkerArray from `scene.scene_markers(task)`; `fill_pose`
writes a position and a w-x-y-z orientation into a geometry_msgs/Pose; `goal_marker` is the flat disc
of the task's success radius that shows where the policy node is driving the agent.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from goid_curriculum.common.scene import ADD, CYLINDER, SUCCESS_HEIGHT, scene_markers
from goid_curriculum.common.tasks import Task
from goid_curriculum.ros.typesys import get_type

FRAME_ID = "map"
GOAL_COLORS = {  # the goal disc's colour per state of the goal it shows
    "active": (0.2, 0.5, 1.0, 0.6),
    "reached": (0.1, 0.8, 0.2, 0.6),
    "failed": (0.9, 0.2, 0.2, 0.6),
}


def fill_stamp(header: Any, stamp_ns: int, frame_id: str = FRAME_ID) -> None:
    """std_msgs/Header: frame and time in nanoseconds."""
    header.frame_id = frame_id
    header.stamp.sec, header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)


def fill_pose(pose: Any, position: Sequence[float], orientation: Sequence[float]) -> None:
    """geometry_msgs/Pose from (x, y, z) and a unit quaternion (w, x, y, z), MuJoCo's order."""
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
    w, x, y, z = (float(v) for v in orientation)
    pose.orientation.w, pose.orientation.x, pose.orientation.y, pose.orientation.z = w, x, y, z


def scene_message(task: Task, stamp_ns: int) -> Any:
    """The task's scene (`goid_curriculum.common.scene.scene_markers`) as a MarkerArray, frame map."""
    marker_type = get_type("visualization_msgs/msg/Marker")
    point_type = get_type("geometry_msgs/msg/Point")
    color_type = get_type("std_msgs/msg/ColorRGBA")
    markers = []
    for item in scene_markers(task):
        marker = marker_type(ns=item.ns, id=item.id, type=item.type, action=item.action)
        fill_stamp(marker.header, stamp_ns)
        marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = item.position
        marker.pose.orientation.w = 1.0
        marker.scale.x, marker.scale.y, marker.scale.z = item.scale
        red, green, blue, alpha = item.color
        marker.color = color_type(r=red, g=green, b=blue, a=alpha)
        marker.points = [point_type(x=x, y=y, z=z) for x, y, z in item.points]
        markers.append(marker)
    return get_type("visualization_msgs/msg/MarkerArray")(markers=markers)


def goal_marker(goal: Sequence[float], radius: float, state: str, stamp_ns: int) -> Any:
    """A flat disc of `radius` at the goal's (x, y), namespace `goal`, id 0, coloured by `state` (GOAL_COLORS)."""
    marker = get_type("visualization_msgs/msg/Marker")(ns="goal", id=0, type=CYLINDER, action=ADD)
    fill_stamp(marker.header, stamp_ns)
    marker.pose.position.x, marker.pose.position.y = float(goal[0]), float(goal[1])
    marker.pose.position.z = SUCCESS_HEIGHT
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = 2.0 * radius
    marker.scale.z = SUCCESS_HEIGHT
    red, green, blue, alpha = GOAL_COLORS[state]
    marker.color = get_type("std_msgs/msg/ColorRGBA")(r=red, g=green, b=blue, a=alpha)
    return marker
