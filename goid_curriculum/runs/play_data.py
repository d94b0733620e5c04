"""What a bag of a playing policy node says: each goal's path driven, the goal and its outcome.

The node latches `/policy/path` (the poses toward the current goal) and `/policy/goal_marker` (the goal's
disc, coloured by state: `scene_message.GOAL_COLORS`); a goal's path is the last path published before
its marker turned green (reached) or red (not). Messages are taken in the order of their header stamps
(the node's publishing order), not of their log times: two topics' readers may deliver out of order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from goid_curriculum.bag.reader import open_bag
from goid_curriculum.common.scene_message import GOAL_COLORS
from goid_curriculum.runs.plots import DrivenPath

PATH_TOPIC = "/policy/path"
GOAL_MARKER_TOPIC = "/policy/goal_marker"


def marker_state(marker) -> str:
    """The GOAL_COLORS name of a goal marker's colour."""
    colour = (marker.color.r, marker.color.g, marker.color.b)
    return min(GOAL_COLORS, key=lambda name: float(np.sum((np.array(GOAL_COLORS[name][:3]) - colour) ** 2)))


def driven_paths(bag_path: str | Path) -> list[DrivenPath]:
    """Every goal that ended in the bag, in order."""
    paths: list[DrivenPath] = []
    last_path = None
    with open_bag(bag_path) as bag:
        topics = [t for t in (PATH_TOPIC, GOAL_MARKER_TOPIC) if t in bag.topics]
        items = [(stamp_ns(item.message.header), item.topic, item.message) for item in bag.messages(topics)]
    for _stamp, topic, message in sorted(items, key=lambda entry: (entry[0], entry[1] == GOAL_MARKER_TOPIC)):
        if topic == PATH_TOPIC:
            last_path = message
            continue
        state = marker_state(message)
        if state == "active" or last_path is None:
            continue
        points = np.array([(p.pose.position.x, p.pose.position.y) for p in last_path.poses], dtype=float)
        goal = (float(message.pose.position.x), float(message.pose.position.y))
        paths.append(DrivenPath(points=points.reshape(-1, 2), goal=goal, reached=state == "reached"))
        last_path = None
    return paths


def stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
