"""The scene of a task as plain marker data: what the sim node publishes on `/sim/scene` (docs/design.md §3).

`scene_markers(task)` lists, in frame `map`:

- namespace `walls`: one CUBE per wall box of the task's MuJoCo model (centre, full size, height and
  colour of its `wall_<i>` box geoms), ids 0, 1, … in the model's order;
- namespace `start`: a SPHERE at the start position (id 0);
- namespace `goal_space`: a closed LINE_STRIP around the goal-space bounds, just above the floor (id 0);
- namespace `success_radius`: a flat CYLINDER of radius ε (the task's success radius) centred on the
  start (id 0): the size of the disc a goal must be reached within, drawn where every episode
  begins (a goal within ε of the start is reached at once);

preceded by one DELETEALL marker (empty namespace, type 0), so a viewer that saw another task's scene on the
same topic (a second bag played into the same RViz) drops its walls first.

Plain data and the standard library only: no ROS runtime, no MuJoCo; `sim_node.node` fills
visualization_msgs/Marker messages from these.
"""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass

from goid_curriculum.common.tasks import Task

# visualization_msgs/Marker type and action codes (the message's constants).
ARROW, CUBE, SPHERE, CYLINDER, LINE_STRIP = 0, 1, 2, 3, 4
ADD, DELETEALL = 0, 3

NAMESPACES = ("walls", "start", "goal_space", "success_radius")
WALL_NAME_PREFIX = "wall_"  # tasks.walls_xml names the wall geoms wall_0, wall_1, …
WALL_COLOR = (0.5, 0.5, 0.6, 1.0)  # used when a wall geom has no rgba (tasks.walls_xml gives this one)
START_COLOR = (1.0, 0.85, 0.1, 1.0)
START_DIAMETER = 0.25  # m
GOAL_SPACE_COLOR = (0.9, 0.9, 0.9, 1.0)
GOAL_SPACE_LINE_WIDTH = 0.05  # m
GOAL_SPACE_Z = 0.01  # m above the floor, so the line is not hidden in it
SUCCESS_COLOR = (1.0, 0.85, 0.1, 0.35)
SUCCESS_HEIGHT = 0.02  # m: a disc


@dataclass(frozen=True)
class WallBox:
    """One wall of a task's model: centre (x, y, z) and full size (x, y, z) in metres, colour RGBA."""

    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    color: tuple[float, float, float, float] = WALL_COLOR


@dataclass(frozen=True)
class SceneMarker:
    """One visualization_msgs/Marker as plain data: pose is a position (identity orientation), frame map."""

    ns: str
    id: int
    type: int
    action: int = ADD
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: tuple[float, float, float] = (0.0, 0.0, 0.0)
    color: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    points: tuple[tuple[float, float, float], ...] = ()


def _floats(text: str | None, count: int, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
    """`count` floats from an MJCF attribute ("x y z"), or `default` when the attribute is absent."""
    if text is None:
        if default is None:
            raise ValueError(f"missing attribute: {count} numbers expected")
        return default
    values = tuple(float(v) for v in text.split())
    if len(values) != count:
        raise ValueError(f"{text!r}: {count} numbers expected")
    return values


def task_walls(task: Task) -> list[WallBox]:
    """The wall boxes of the task's MuJoCo model (its `wall_<i>` box geoms in the worldbody), in model order.

    Read from the MJCF the sim steps, so the scene is the simulated geometry: MJCF box sizes are half
    extents, the boxes are axis-aligned and stand on the floor.
    """
    root = ElementTree.fromstring(task.xml)
    walls = []
    for geom in root.iterfind("./worldbody/geom"):
        if not geom.get("name", "").startswith(WALL_NAME_PREFIX) or geom.get("type") != "box":
            continue
        centre = _floats(geom.get("pos"), 3, (0.0, 0.0, 0.0))
        half = _floats(geom.get("size"), 3)
        color = _floats(geom.get("rgba"), 4, WALL_COLOR)
        walls.append(WallBox(centre=centre, size=tuple(2 * h for h in half), color=color))
    return walls


def scene_markers(task: Task) -> list[SceneMarker]:
    """The markers of `/sim/scene` for `task`: a DELETEALL, then walls, start, goal space, success radius."""
    markers = [SceneMarker(ns="", id=0, type=ARROW, action=DELETEALL)]  # the type is ignored
    for index, wall in enumerate(task_walls(task)):
        markers.append(SceneMarker(ns="walls", id=index, type=CUBE, position=wall.centre, scale=wall.size,
                                   color=wall.color))
    sx, sy = (float(v) for v in task.start[:2])  # the first two goal dimensions of an N-dim task
    markers.append(SceneMarker(ns="start", id=0, type=SPHERE, position=(sx, sy, START_DIAMETER / 2),
                               scale=(START_DIAMETER,) * 3, color=START_COLOR))
    (x0, y0), (x1, y1) = task.goal_low[:2], task.goal_high[:2]
    corners = ((x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0))
    markers.append(SceneMarker(ns="goal_space", id=0, type=LINE_STRIP,
                               scale=(GOAL_SPACE_LINE_WIDTH, 0.0, 0.0), color=GOAL_SPACE_COLOR,
                               points=tuple((float(x), float(y), GOAL_SPACE_Z) for x, y in corners)))
    diameter = 2 * float(task.success_radius)
    markers.append(SceneMarker(ns="success_radius", id=0, type=CYLINDER, position=(sx, sy, SUCCESS_HEIGHT / 2),
                               scale=(diameter, diameter, SUCCESS_HEIGHT), color=SUCCESS_COLOR))
    return markers
