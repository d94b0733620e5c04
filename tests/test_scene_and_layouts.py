"""/sim/scene (the task's walls, start, goal space, success radius) and the RViz / Foxglove layouts in config/.

- the scene's markers from every task, against the walls the figures draw and the MuJoCo model the sim steps;
- a sim node process publishes it latched: a subscriber that joins later still gets it;
- config/goid.rviz and config/goid.foxglove.json parse, name only known display / panel types, and every
  topic, point-cloud field and stats key they name is in the bag of a short `goid train` (e2e).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
from pathlib import Path

import mujoco
import numpy as np
import pytest
import yaml
from e2e_helpers import TINY_BUDGET, diagnostic_values, run_goid
from inbox import Inbox
from test_sim_node import sim_node_process

from goid_curriculum import ros
from goid_curriculum.common import scene
from goid_curriculum.common.pointcloud import KNOWN_ATTRIBUTES
from goid_curriculum.common.tasks import TASKS, make_task
from goid_curriculum.runs.plots import arena_for_env

ROOT = Path(__file__).resolve().parents[1]
RVIZ_FILE = ROOT / "config" / "goid.rviz"
FOXGLOVE_FILE = ROOT / "config" / "goid.foxglove.json"
PLAY_RVIZ_FILE = ROOT / "config" / "goid_play.rviz"  # for the policy node (tests/test_policy_node.py checks its topics)
PLAY_FOXGLOVE_FILE = ROOT / "config" / "goid_play.foxglove.json"

# The display classes rviz_default_plugins registers in ROS 2 Jazzy (its plugins_description.xml, jazzy
# branch of github.com/ros2/rviz), plus rviz_common's Group.
RVIZ_DISPLAY_CLASSES = {
    f"rviz_default_plugins/{name}" for name in (
        "AccelStamped", "Axes", "Camera", "DepthCloud", "CameraInfo", "Effort", "Grid", "GridCells",
        "FluidPressure", "Illuminance", "Image", "InteractiveMarkers", "LaserScan", "Map", "PointCloud",
        "PointCloud2", "Polygon", "Pose", "PoseWithCovariance", "Range", "RelativeHumidity", "RobotModel",
        "Temperature", "TF", "TwistStamped", "Marker", "MarkerArray", "Odometry", "PoseArray", "Path",
        "PointStamped", "Wrench")} | {"rviz_common/Group"}

# Foxglove's built-in panel types, as a layout's "Type!id" keys name them: the panel catalog of Foxglove
# Studio (packages/studio-base/src/panels/index.ts of github.com/foxglove/studio, the `type` of each
# entry; the panels of docs.foxglove.dev/docs/visualization/panels), e.g. "3D", "Plot",
# "DiagnosticSummary" (Diagnostics – Summary), "DiagnosticStatusPanel" (Diagnostics – Detail).
FOXGLOVE_PANEL_TYPES = {
    "3D", "DiagnosticStatusPanel", "DiagnosticSummary", "ImageViewPanel", "Image", "Indicator", "Gauge", "Teleop",
    "map", "Parameters", "Plot", "Publish", "RawMessages", "RosOut", "StateTransitions", "Table", "URDFViewer",
    "TopicGraph", "SourceInfo", "GlobalVariableSliderPanel", "NodePlayground", "Tab", "website"}

# Latched in the graph (docs/design.md §3): a viewer must ask for transient_local to get the last message.
LATCHED_TOPICS = {"/sim/scene", "/curriculum/goals", "/curriculum/labels", "/curriculum/goid_buffer",
                  "/curriculum/easy_buffer", "/curriculum/markers", "/curriculum/coverage_map"}
NAMESPACES = {"walls", "start", "goal_space", "success_radius"}


# -- the scene, pure ---------------------------------------------------------------------------------


def model_walls(task):
    """(centre, full size) of the `wall_<i>` box geoms of the compiled MuJoCo model, in model order."""
    model = mujoco.MjModel.from_xml_string(task.xml)
    walls = []
    for index in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, index) or ""
        if name.startswith("wall_") and model.geom_type[index] == mujoco.mjtGeom.mjGEOM_BOX:
            walls.append((tuple(model.geom_pos[index]), tuple(2 * model.geom_size[index])))
    return walls


@pytest.mark.parametrize("env", sorted(TASKS))
def test_scene_walls_are_the_task_walls(env):
    task = make_task(env)
    markers = scene.scene_markers(task)
    cubes = [m for m in markers if m.type == scene.CUBE]
    assert all(m.ns == "walls" for m in cubes) and [m.id for m in cubes] == list(range(len(cubes)))

    # The walls tasks.py builds the model from (Task.walls), as the figures draw them: same count,
    # centres and sizes, in the same order. The anchor's free ant has none.
    boxes = arena_for_env(env).walls
    wall_free = env in ("free_ant", "free_ant_rk4") or env.startswith("point_nd")
    assert len(cubes) == len(boxes) and (len(boxes) > 0) == (not wall_free)
    for marker, (cx, cy, hx, hy) in zip(cubes, boxes):
        np.testing.assert_allclose(marker.position[:2], (cx, cy), atol=1e-9)
        np.testing.assert_allclose(marker.scale[:2], (2 * hx, 2 * hy), atol=1e-9)
        assert marker.position[2] == pytest.approx(marker.scale[2] / 2) and marker.scale[2] > 0  # on the floor

    # The MuJoCo model the sim steps: the same boxes, heights included.
    walls = model_walls(task)
    assert len(walls) == len(cubes)
    for marker, (centre, size) in zip(cubes, walls):
        np.testing.assert_allclose(marker.position, centre, atol=1e-6)
        np.testing.assert_allclose(marker.scale, size, atol=1e-6)
        assert marker.color[3] == 1.0 and marker.color[0] == marker.color[1] < 0.7  # opaque grey


@pytest.mark.parametrize("env", sorted(TASKS))
def test_scene_start_goal_space_and_success_radius(env):
    task = make_task(env)
    markers = scene.scene_markers(task)
    assert markers[0].action == scene.DELETEALL and markers[0].ns == ""  # clears another task's scene first
    by_ns = {}
    for marker in markers[1:]:
        assert marker.action == scene.ADD
        by_ns.setdefault(marker.ns, []).append(marker)
    assert set(by_ns) == (set(NAMESPACES) if task.walls else set(NAMESPACES) - {"walls"})
    assert len({(m.ns, m.id) for m in markers[1:]}) == len(markers) - 1  # ids are unique per namespace

    (start,), (bounds,), (radius,) = by_ns["start"], by_ns["goal_space"], by_ns["success_radius"]
    assert start.type == scene.SPHERE and start.position[:2] == pytest.approx(task.start[:2])
    assert bounds.type == scene.LINE_STRIP and bounds.points[0] == bounds.points[-1]  # closed
    xs, ys = {p[0] for p in bounds.points}, {p[1] for p in bounds.points}
    assert xs == {task.goal_low[0], task.goal_high[0]} and ys == {task.goal_low[1], task.goal_high[1]}
    assert radius.type == scene.CYLINDER and radius.position[:2] == pytest.approx(task.start[:2])
    assert radius.scale[:2] == pytest.approx((2 * task.success_radius,) * 2)
    assert 0 < radius.color[3] < 1  # see-through, the floor and goals show under it


def test_marker_codes_are_the_message_constants():
    marker = ros.get_type("visualization_msgs/msg/Marker")
    assert (scene.ARROW, scene.CUBE, scene.SPHERE, scene.CYLINDER, scene.LINE_STRIP) == (
        marker.ARROW, marker.CUBE, marker.SPHERE, marker.CYLINDER, marker.LINE_STRIP)
    assert (scene.ADD, scene.DELETEALL) == (marker.ADD, marker.DELETEALL)


def test_scene_module_loads_without_the_dds_runtime():
    # The package's __init__ registers goid_interfaces through the runtime's message definitions (no DDS).
    allowed = ("goid_curriculum.ros", "goid_curriculum.ros.interface_packages")
    code = ("import sys, goid_curriculum.common.scene; "
            "bad = sorted(m for m in sys.modules if m.startswith(('cyclonedds', 'goid_curriculum.ros', 'mujoco')) "
            f"and m not in {allowed!r}); print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout + result.stderr


# -- the scene on the graph ----------------------------------------------------------------------------


def test_sim_node_publishes_the_scene_latched(ros_env):
    """A sim node process; a subscriber made after it is up (transient_local) still gets the scene."""
    with sim_node_process(ros_env, env="point_mass_cross") as process:
        receive_the_scene_late(process)


def receive_the_scene_late(process):
    """A subscriber made once the sim's services are up gets its scene, whose walls are the task's."""
    node = ros.Node("scene_test_client")
    executor = ros.SingleThreadedExecutor()
    try:
        collect = node.create_client(ros.get_type("goid_interfaces/srv/Collect"), "/sim_0/collect")
        # The node publishes its scene in its constructor, before its services exist: ready means sent.
        assert collect.wait_for_service(timeout_sec=30.0), process.poll()
        late = Inbox()
        array_type = ros.get_type("visualization_msgs/msg/MarkerArray")
        node.create_subscription(array_type, "/sim_0/scene", late, ros.qos.LATCHED)
        executor.add_node(node)
        threading.Thread(target=executor.spin, daemon=True).start()
        received = late.wait(1, timeout=10.0)
        assert len(received) == 1, "no /sim_0/scene for a late transient_local subscriber"
        markers = received[0].markers
        assert all(m.header.frame_id == "map" for m in markers)
        cubes = [m for m in markers if m.type == m.CUBE]
        boxes = arena_for_env("point_mass_cross").walls
        assert len(cubes) == len(boxes) == 24
        for marker, (cx, cy, hx, hy) in zip(cubes, boxes):
            assert marker.ns == "walls" and marker.action == marker.ADD
            position, scale = marker.pose.position, marker.scale
            assert (position.x, position.y, scale.x, scale.y) == pytest.approx((cx, cy, 2 * hx, 2 * hy))
            assert (position.z, scale.z) == pytest.approx((0.25, 0.5))  # the cross maze's 0.5 m walls
        assert {m.ns for m in markers if m.action == m.ADD} == NAMESPACES
        assert markers[0].action == markers[0].DELETEALL
    finally:
        executor.shutdown()
        node.destroy_node()


# -- the layouts ---------------------------------------------------------------------------------------


def rviz_displays(path: Path = RVIZ_FILE) -> list[dict]:
    """Every display of an RViz config, config/goid.rviz by default (groups flattened)."""
    document = yaml.safe_load(path.read_text())
    pending, displays = list(document["Visualization Manager"]["Displays"]), []
    while pending:
        display = pending.pop(0)
        displays.append(display)
        pending.extend(display.get("Displays") or [])
    return displays


def foxglove_layout(path: Path = FOXGLOVE_FILE) -> dict:
    return json.loads(path.read_text())


# A Foxglove message path: a topic, then `.field`, `[i]` or `{filter}` parts.
MESSAGE_PATH = re.compile(r'^(?P<topic>/[\w/]+?)(?=[.\[{]|$)(?P<rest>.*)$')
STATS_KEY = re.compile(r'\{key=="(?P<key>[^"]+)"\}')


def foxglove_paths(layout: dict) -> list[str]:
    """Every message path and topic a panel of the layout reads."""
    paths = []
    for panel_id, config in layout["configById"].items():
        kind = panel_id.split("!")[0]
        if kind == "3D":
            paths.extend(config["topics"])
        elif kind == "Plot":
            paths.extend(series["value"] for series in config["paths"])
        elif kind in ("DiagnosticSummary", "DiagnosticStatusPanel"):
            paths.append(config["topicToRender"])
        elif kind == "RawMessages":
            paths.append(config["topicPath"])
    return paths


def layout_topics() -> dict[str, set[str]]:
    """topic -> where it is named ("rviz", "foxglove")."""
    named: dict[str, set[str]] = {}
    for display in rviz_displays():
        if isinstance(display.get("Topic"), dict):
            named.setdefault(display["Topic"]["Value"], set()).add("rviz")
    for path in foxglove_paths(foxglove_layout()):
        match = MESSAGE_PATH.match(path)
        assert match, path
        named.setdefault(match["topic"], set()).add("foxglove")
    return named


def test_rviz_config_parses_and_uses_jazzy_display_classes():
    document = yaml.safe_load(RVIZ_FILE.read_text())
    assert {"Panels", "Visualization Manager", "Window Geometry"} <= set(document)
    manager = document["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "map"
    displays = rviz_displays()
    assert {d["Class"] for d in displays} <= RVIZ_DISPLAY_CLASSES, {d["Class"] for d in displays}
    by_topic = {d["Topic"]["Value"]: d for d in displays if isinstance(d.get("Topic"), dict)}
    assert set(by_topic) == {"/sim/scene", "/curriculum/markers", "/curriculum/labels", "/curriculum/goals",
                             "/curriculum/coverage_map", "/sim/agent_pose", "/sim/goal"}
    for topic, display in by_topic.items():
        qos = display["Topic"]
        assert qos["Reliability Policy"] == "Reliable" and qos["History Policy"] == "Keep Last"
        assert qos["Durability Policy"] == ("Transient Local" if topic in LATCHED_TOPICS else "Volatile"), topic
    assert by_topic["/sim/scene"]["Class"] == by_topic["/curriculum/markers"]["Class"] == \
        "rviz_default_plugins/MarkerArray"
    assert set(by_topic["/sim/scene"]["Namespaces"]) == NAMESPACES
    assert by_topic["/sim/agent_pose"]["Class"] == "rviz_default_plugins/Pose"
    assert by_topic["/sim/goal"]["Class"] == "rviz_default_plugins/PointStamped"
    for topic, channel in (("/curriculum/labels", "label"), ("/curriculum/coverage_map", "success"),
                           ("/curriculum/goals", "source")):
        cloud = by_topic[topic]
        assert cloud["Class"] == "rviz_default_plugins/PointCloud2"
        assert (cloud["Color Transformer"], cloud["Channel Name"]) == ("Intensity", channel)
        assert channel in KNOWN_ATTRIBUTES


def test_play_rviz_config_has_the_goal_tool_and_the_policy_nodes_displays():
    document = yaml.safe_load(PLAY_RVIZ_FILE.read_text())
    manager = document["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "map"
    displays = rviz_displays(PLAY_RVIZ_FILE)
    assert {d["Class"] for d in displays} <= RVIZ_DISPLAY_CLASSES
    by_topic = {d["Topic"]["Value"]: d["Class"].split("/")[1] for d in displays if isinstance(d.get("Topic"), dict)}
    assert by_topic == {"/policy/scene": "MarkerArray", "/policy/goal_marker": "Marker", "/policy/path": "Path",
                        "/policy/agent_pose": "Pose"}
    assert "rviz_default_plugins/TF" in {d["Class"] for d in displays}
    goal_tools = [t for t in manager["Tools"] if t["Class"] == "rviz_default_plugins/SetGoal"]
    assert [t["Topic"]["Value"] for t in goal_tools] == ["/goal_pose"]


def test_play_foxglove_layout_publishes_goals_and_shows_the_feedback():
    layout = foxglove_layout(PLAY_FOXGLOVE_FILE)
    types = {panel_id.split("!")[0] for panel_id in layout["configById"]}
    assert types <= FOXGLOVE_PANEL_TYPES and {"3D", "Publish", "Plot", "RawMessages"} <= types

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])
    publish = layout["configById"]["Publish!goal"]
    assert (publish["topicName"], publish["datatype"]) == ("/goal_pose", "geometry_msgs/msg/PoseStamped")
    template = json.loads(publish["value"])

    def fill(message, values):  # every key of the template is a field of the message, at every depth
        for name, value in values.items():
            assert name in type(message).get_fields_and_field_types(), name
            if isinstance(value, dict):
                fill(getattr(message, name), value)
            else:
                setattr(message, name, value)

    pose = ros.get_type("geometry_msgs/msg/PoseStamped")()
    fill(pose, template)
    assert pose.header.frame_id == "map" and pose.pose.orientation.w == 1.0
    assert layout["configById"]["3D!scene"]["publish"]["poseTopic"] == "/goal_pose"
    assert "/reach_goal/_action/feedback" in {MESSAGE_PATH.match(p)["topic"] for p in foxglove_paths(layout)}


def test_foxglove_layout_parses_and_uses_known_panel_types():
    layout = foxglove_layout()
    assert {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"} <= set(layout)
    types = {panel_id.split("!")[0] for panel_id in layout["configById"]}
    assert types <= FOXGLOVE_PANEL_TYPES, types - FOXGLOVE_PANEL_TYPES
    assert {"3D", "Plot", "DiagnosticSummary"} <= types

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    placed = leaves(layout["layout"])
    assert sorted(placed) == sorted(layout["configById"])  # every panel is placed once, none is missing

    three_d = layout["configById"]["3D!scene"]
    assert three_d["followTf"] == "map"
    assert {"/sim/scene", "/curriculum/markers", "/curriculum/labels", "/curriculum/coverage_map",
            "/sim/agent_pose"} <= set(three_d["topics"])
    for topic, field in (("/curriculum/labels", "label"), ("/curriculum/coverage_map", "success")):
        assert three_d["topics"][topic]["colorField"] == field and field in KNOWN_ATTRIBUTES

    plotted = {(MESSAGE_PATH.match(path)["topic"], STATS_KEY.search(path)["key"])
               for path in foxglove_paths(layout) if STATS_KEY.search(path)}
    assert {("/curriculum/stats", "coverage"), ("/learner/stats", "success_rate"), ("/learner/stats", "return"),
            ("/learner/stats", "kl"), ("/learner/stats", "entropy"),
            ("/learner/stats", "samples_per_second")} <= plotted
    for path in foxglove_paths(layout):
        if STATS_KEY.search(path):
            assert path.startswith(MESSAGE_PATH.match(path)["topic"] + ".status[0].values[:]{key==") \
                and path.endswith("}.value"), path


@pytest.mark.e2e
def test_every_layout_topic_and_field_is_in_a_train_bag(ros_env, tmp_path):
    from goid_curriculum.bag.reader import open_bag

    run_dir = tmp_path / "run"
    result = run_goid(ros_env, "train", *TINY_BUDGET, "--updates-per-iteration", "1", "--iterations", "1",
                      "--out", str(run_dir))
    assert result.returncode == 0, result.stderr[-3000:]
    named = layout_topics()
    with open_bag(run_dir / "bag") as bag:
        missing = {topic: sorted(where) for topic, where in named.items() if topic not in bag.topics}
        assert not missing, f"named in the layouts, not in the bag: {missing}"
        # What the RViz displays ask for is what the graph offers: transient_local for the latched topics.
        for display in rviz_displays():
            if isinstance(display.get("Topic"), dict):
                topic, asked = display["Topic"]["Value"], display["Topic"]["Durability Policy"]
                offered = {qos.durability for qos in bag.topics[topic].qos}
                assert offered == {"transient_local" if asked == "Transient Local" else "volatile"}, topic
        assert bag.topics["/sim/scene"].type == "visualization_msgs/msg/MarkerArray"
        last: dict[str, object] = {}
        stats_keys: dict[str, set[str]] = {}
        for item in bag.messages(sorted(named)):
            last[item.topic] = item.message
            if item.topic.endswith("/stats"):
                stats_keys.setdefault(item.topic, set()).update(diagnostic_values(item.message))

    # The scene in the bag is the run's task (point_mass_multipath): its walls.
    cubes = [m for m in last["/sim/scene"].markers if m.type == m.CUBE]
    boxes = arena_for_env("point_mass_multipath").walls
    np.testing.assert_allclose([(m.pose.position.x, m.pose.position.y, m.scale.x, m.scale.y) for m in cubes],
                               [(cx, cy, 2 * hx, 2 * hy) for cx, cy, hx, hy in boxes], atol=1e-9)
    # Every colour channel the layouts use is a field of its cloud; every plotted key is in its stats.
    channels = {display["Topic"]["Value"]: display["Channel Name"] for display in rviz_displays()
                if display["Class"] == "rviz_default_plugins/PointCloud2"}
    channels.update({topic: settings["colorField"] for topic, settings in
                     foxglove_layout()["configById"]["3D!scene"]["topics"].items() if "colorField" in settings})
    for topic, channel in channels.items():
        assert channel in {field.name for field in last[topic].fields}, (topic, channel)
    for path in foxglove_paths(foxglove_layout()):
        if STATS_KEY.search(path):
            topic, key = MESSAGE_PATH.match(path)["topic"], STATS_KEY.search(path)["key"]
            assert key in stats_keys[topic], (topic, key, sorted(stats_keys[topic]))
