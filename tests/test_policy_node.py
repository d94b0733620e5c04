"""The policy node: a policy driving its task to goals given over ROS 2 (the ReachGoal action, /goal_pose).

Pure driver tests first; then the node in this process on loopback DDS (its own participant and a
client participant), with the straight controller or the demo's policy; then the node as a process.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from e2e_helpers import terminate

from goid_curriculum import ros
from goid_curriculum.bag.writer import BagWriter
from goid_curriculum.cli.main import main as goid_main
from goid_curriculum.common.numpy_actor import NumpyActor
from goid_curriculum.common.policy import GaussianActor, actor_from_bytes, actor_to_bytes
from goid_curriculum.common.tasks import make_task
from goid_curriculum.ros import action
from goid_curriculum.runs.policy_source import load_played_policy
from policy_node.driver import PolicyDriver, policy_act, straight_act
from policy_node.node import PolicyNode

ROOT = Path(__file__).resolve().parents[1]
DEMO_POLICY = ROOT / "tests" / "fixtures" / "demo_policy.safetensors"
ACTION = "goid_interfaces/action/ReachGoal"
ENV = "point_mass_multipath"
NEIGHBOUR_CELL = (2.0, 0.0)  # the centre of the cell east of the start (0, 0) in the spiral's 2 m cells


# -- the driver (no ROS) -----------------------------------------------------------------------------

@pytest.fixture
def straight_driver():
    task = make_task(ENV)
    driver = PolicyDriver(task, straight_act(task))
    yield driver
    driver.close()


def drive(driver, goal, from_start=True):
    outcome = driver.start(np.asarray(goal, dtype=float), from_start=from_start)
    trace = [outcome]
    while not outcome.ended:
        outcome = driver.step()
        trace.append(outcome)
    return trace


def test_goal_problems_name_the_bad_value(straight_driver):
    problem = straight_driver.goal_problem
    assert problem([2.0, 0.0]) is None
    assert "inside a wall" in problem([0.0, 2.0]) and "(0, 2)" in problem([0.0, 2.0])
    assert "outside" in problem([9.0, 0.0]) and "[-7, 7]" in problem([9.0, 0.0])
    assert "has 3 values" in problem([1.0, 0.0, 0.0]) and "have 2" in problem([1.0, 0.0, 0.0])
    assert "not finite" in problem([np.nan, 0.0])


def test_the_straight_controller_reaches_a_goal_in_the_start_corridor_and_distances_shrink(straight_driver):
    trace = drive(straight_driver, (4.0, 0.0))
    last = trace[-1]
    assert last.reached and last.ended and last.distance < 0.3 and 0 < last.steps < straight_driver.horizon
    assert [o.steps for o in trace] == list(range(len(trace)))
    distances = np.array([o.distance for o in trace])
    assert distances[0] == pytest.approx(4.0) and distances[-1] < distances[len(trace) // 2] < distances[0]


def test_a_goal_behind_a_wall_times_out_at_the_horizon_and_from_here_starts_where_the_agent_is():
    task = make_task(ENV)
    driver = PolicyDriver(task, straight_act(task), horizon=100)
    try:
        trace = drive(driver, (-4.0, 4.0))  # the spiral's corridor beyond the start cell's west wall
        assert trace[-1].ended and not trace[-1].reached and trace[-1].steps == 100
        reached = drive(driver, (4.0, 0.0))[-1]
        assert reached.reached
        here = driver.start(np.array([2.0, 0.0]), from_start=False)
        assert here.position[0] == pytest.approx(reached.position[0]) and here.steps == 0
        again = driver.start(np.array([2.0, 0.0]), from_start=True)
        assert again.position[:2] == pytest.approx(task.start)
    finally:
        driver.close()


def test_the_straight_controller_is_for_point_masses_only():
    with pytest.raises(ValueError, match="point masses"):
        straight_act(make_task("maze_ant"))


def test_the_demo_policy_reaches_the_start_neighbour_cell_with_its_mean_action():
    played = load_played_policy(DEMO_POLICY, env=ENV)
    task = make_task(played.env)
    driver = PolicyDriver(task, policy_act(NumpyActor(actor_from_bytes(played.data)[0])))
    try:
        last = drive(driver, NEIGHBOUR_CELL)[-1]
        assert last.reached and last.steps < task.horizon
    finally:
        driver.close()


# -- where the policy comes from ---------------------------------------------------------------------

def write_run(run_dir: Path, versions: list[int]) -> dict[int, bytes]:
    """A run directory whose bag logs actors of the given versions on /learner/policy (K = 5)."""
    run_dir.mkdir()
    (run_dir / "run.json").write_text(json.dumps({"env": ENV, "updates_per_iteration": 5}))
    message_type = ros.get_type("std_msgs/msg/UInt8MultiArray")
    logged = {}
    with BagWriter(run_dir / "bag") as writer:
        writer.add_topic("/learner/policy", "std_msgs/msg/UInt8MultiArray")
        for version in versions:
            torch.manual_seed(version)
            data = actor_to_bytes(GaussianActor(6, 2), version=version)
            logged[version] = data
            message = message_type(data=np.frombuffer(data, np.uint8))
            writer.write("/learner/policy", ros.serialize(message), 1_000 + version)
    return logged


def test_a_runs_policy_is_the_last_version_of_the_iteration_asked_for(tmp_path):
    logged = write_run(tmp_path / "run", [0, 5, 10, 15])
    last = load_played_policy(tmp_path / "run")
    assert (last.iteration, last.version, last.env) == (3, 15, ENV) and last.data == logged[15]
    first = load_played_policy(tmp_path / "run", iteration=1)
    assert (first.iteration, first.version) == (1, 5) and first.data == logged[5]
    with pytest.raises(ValueError, match="iteration 7 is not logged"):
        load_played_policy(tmp_path / "run", iteration=7)


def test_bad_policy_sources_are_named(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_played_policy(tmp_path / "nothing")
    with pytest.raises(ValueError, match="give env"):
        load_played_policy(DEMO_POLICY)
    with pytest.raises(ValueError, match="maze_ant has 43 and 8"):
        load_played_policy(DEMO_POLICY, env="maze_ant")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a policy")
    with pytest.raises(ValueError, match="not an actor file"):
        load_played_policy(junk, env=ENV)


# -- the node on loopback DDS ------------------------------------------------------------------------

class Graph:
    """A policy node and a client node in one process, spun by one executor."""

    def __init__(self, **parameters):
        ros.init([])
        self.server = PolicyNode(parameter_overrides=parameters)
        self.client_node = ros.Node("policy_test_client")
        self.client = action.ActionClient(self.client_node, ACTION, "/reach_goal")
        self.logs: list[str] = []
        self.client_node.create_subscription(ros.get_type("rcl_interfaces/msg/Log"), "/rosout",
                                             lambda m: self.logs.append(m.msg), ros.qos.ROSOUT)
        self.statuses: list = []
        self.client_node.create_subscription(ros.get_type("action_msgs/msg/GoalStatusArray"),
                                             "/reach_goal/_action/status", self.statuses.append, action.STATUS_QOS)
        self.executor = ros.MultiThreadedExecutor()
        for node in (self.server, self.client_node):
            self.executor.add_node(node)
        threading.Thread(target=self.executor.spin, daemon=True).start()
        assert self.client.wait_for_server(timeout_sec=10.0)

    def goal(self, *values, feedback=None):
        goal = ros.get_type(f"{ACTION}_Goal")(goal=list(values))
        return self.client.send_goal(goal, feedback_callback=feedback, timeout_sec=10.0)

    def wait_log(self, text: str, timeout: float = 10.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = [line for line in self.logs if text in line]
            if found:
                return found[0]
            time.sleep(0.02)
        raise AssertionError(f"no log line with {text!r}: {self.logs}")

    def close(self):
        self.executor.shutdown()
        self.server.destroy_node()
        self.client_node.destroy_node()


@pytest.fixture
def fast_graph(ros_env):
    graph = Graph(policy="straight", env=ENV, rate=0.0)
    yield graph
    graph.close()


def test_a_reachable_goal_ends_reached_with_feedback_of_every_step(fast_graph):
    feedback = []
    handle = fast_graph.goal(4.0, 0.0, feedback=feedback.append)
    assert handle.accepted
    answer = handle.get_result_async().result(timeout=20.0)
    assert answer.status == action.STATUS_SUCCEEDED
    result = answer.result
    assert result.reached and 0 < result.steps < 400 and result.final_distance < 0.3
    assert result.seconds == pytest.approx(result.steps * 0.02)
    deadline = time.monotonic() + 5.0
    while (not feedback or feedback[-1].steps < result.steps) and time.monotonic() < deadline:
        time.sleep(0.02)
    # As fast as it steps, a reader of rcl_action's feedback QoS (keep last 10) may miss some; never the last.
    steps = [f.steps for f in feedback]
    assert steps == sorted(set(steps)) and steps[0] >= 1 and steps[-1] == result.steps
    assert feedback[-1].pose.position.x == pytest.approx(4.0 - result.final_distance, abs=1e-6)
    assert feedback[0].distance > feedback[-1].distance


def test_infeasible_goals_are_refused_with_the_reason_in_the_log(fast_graph):
    assert not fast_graph.goal(0.0, 2.0).accepted
    assert "inside a wall" in fast_graph.wait_log("(0, 2)")
    assert not fast_graph.goal(30.0, 0.0).accepted
    assert "outside" in fast_graph.wait_log("(30, 0)")
    assert not fast_graph.goal(1.0).accepted
    assert "has 1 values" in fast_graph.wait_log("(1)")


def test_the_nil_goal_id_is_refused(fast_graph):
    send_goal = ros.get_type(f"{ACTION}_SendGoal")
    client = fast_graph.client_node.create_client(send_goal, "/reach_goal/_action/send_goal")
    request = send_goal.Request(goal_id=ros.get_type("unique_identifier_msgs/msg/UUID")(uuid=np.zeros(16, np.uint8)))
    request.goal.goal = np.array([2.0, 0.0])
    assert not client.call(request, timeout_sec=10.0).accepted
    assert "nil goal id" in fast_graph.wait_log("nil")


def test_goal_pose_in_the_map_frame_drives_and_another_frame_is_refused(fast_graph):
    node = fast_graph.client_node
    poses = []
    node.create_subscription(ros.get_type("geometry_msgs/msg/PoseStamped"), "/policy/agent_pose", poses.append, 10)
    publisher = node.create_publisher(ros.get_type("geometry_msgs/msg/PoseStamped"), "/goal_pose", 10)
    assert publisher.wait_for_subscribers(1, timeout_sec=10.0)
    pose = ros.get_type("geometry_msgs/msg/PoseStamped")()
    pose.header.frame_id = "odom"
    pose.pose.position.x = 4.0
    publisher.publish(pose)
    line = fast_graph.wait_log("frame 'odom'")
    assert "refused" in line and "'map'" in line
    pose.header.frame_id = "map"
    publisher.publish(pose)
    assert "reached" in fast_graph.wait_log("goal (4, 0)")
    deadline = time.monotonic() + 5.0
    while not any(p.pose.position.x > 3.6 for p in poses) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert any(p.pose.position.x > 3.6 and p.header.frame_id == "map" for p in poses)

    def ended():
        return [s.status for array in fast_graph.statuses for s in array.status_list]

    deadline = time.monotonic() + 5.0  # the status array may arrive after the log line
    while action.STATUS_SUCCEEDED not in ended() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert action.STATUS_SUCCEEDED in ended()  # the topic's goal is a goal of the action like any other


def test_tf_scene_path_and_goal_marker_show_the_agent_and_where_it_goes(fast_graph):
    node = fast_graph.client_node
    seen = {name: [] for name in ("tf", "scene", "path", "marker")}
    node.create_subscription(ros.get_type("tf2_msgs/msg/TFMessage"), "/tf", seen["tf"].append, 100)
    node.create_subscription(ros.get_type("visualization_msgs/msg/MarkerArray"), "/policy/scene",
                             seen["scene"].append, ros.qos.LATCHED)
    node.create_subscription(ros.get_type("nav_msgs/msg/Path"), "/policy/path", seen["path"].append, ros.qos.LATCHED)
    node.create_subscription(ros.get_type("visualization_msgs/msg/Marker"), "/policy/goal_marker",
                             seen["marker"].append, ros.qos.LATCHED)
    time.sleep(1.0)  # the subscriptions match
    handle = fast_graph.goal(4.0, 0.0)
    assert handle.get_result_async().result(timeout=20.0).result.reached
    deadline = time.monotonic() + 5.0
    while not (seen["marker"] and seen["marker"][-1].color.g > 0.7) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert seen["scene"] and any(m.ns == "walls" for m in seen["scene"][0].markers)
    transforms = [t for message in seen["tf"] for t in message.transforms]
    assert transforms and all(t.header.frame_id == "map" and t.child_frame_id == "agent" for t in transforms)
    assert max(t.transform.translation.x for t in transforms) > 3.6
    path = seen["path"][-1]
    assert path.header.frame_id == "map" and path.poses[0].pose.position.x == pytest.approx(0.0)
    assert path.poses[-1].pose.position.x > 3.6
    marker = seen["marker"][-1]
    assert marker.ns == "goal" and marker.pose.position.x == 4.0 and marker.scale.x == pytest.approx(0.6)
    assert marker.color.g > 0.7  # green: reached


@pytest.fixture
def real_time_graph(ros_env):
    graph = Graph(policy="straight", env=ENV, rate=1.0)
    yield graph
    graph.close()


def test_a_new_goal_preempts_the_running_one_and_cancel_cancels(real_time_graph):
    graph = real_time_graph
    first = graph.goal(-4.0, 4.0)  # behind a wall: drives until the horizon (8 s at real time)
    first_result = first.get_result_async()
    time.sleep(0.3)
    assert not first_result.done()
    second = graph.goal(4.0, 0.0)
    assert first_result.result(timeout=5.0).status == action.STATUS_ABORTED
    assert "preempted" in graph.wait_log("goal (-4, 4)")
    second_result = second.get_result_async()
    time.sleep(0.2)
    answer = second.cancel_goal_async().result(timeout=5.0)
    assert answer.return_code == action.ERROR_NONE
    ended = second_result.result(timeout=5.0)
    assert ended.status == action.STATUS_CANCELED and not ended.result.reached and ended.result.steps > 0


def test_at_rate_one_the_agent_steps_at_the_envs_control_rate(real_time_graph):
    feedback_times = []
    handle = real_time_graph.goal(4.0, 0.0, feedback=lambda f: feedback_times.append(time.monotonic()))
    answer = handle.get_result_async().result(timeout=20.0)
    assert answer.result.reached
    deadline = time.monotonic() + 5.0
    while len(feedback_times) < answer.result.steps and time.monotonic() < deadline:
        time.sleep(0.02)
    assert len(feedback_times) == answer.result.steps  # at real time every step's feedback arrives
    elapsed = feedback_times[-1] - feedback_times[0]
    # 0.02 s per control step; a loaded machine may stretch it, never shrink it
    assert elapsed == pytest.approx((len(feedback_times) - 1) * 0.02, rel=0.5)
    assert elapsed >= 0.9 * (len(feedback_times) - 1) * 0.02


def test_the_node_refuses_a_bad_set_up_with_one_line(ros_env, capsys):
    from policy_node.node import main

    assert main(["--policy", "run"]) == 2
    assert "run is empty" in capsys.readouterr().err
    assert main(["--run", "/nonexistent/run"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["--rate", "-1", "--policy", "straight", "--env", ENV]) == 2
    assert "rate" in capsys.readouterr().err


def test_goid_play_needs_a_run_or_straight(capsys):
    assert goid_main(["play"]) == 2
    assert "give a RUN" in capsys.readouterr().err


def test_goid_play_exports_the_policy_it_would_play(tmp_path):
    logged = write_run(tmp_path / "run", [0, 5, 10])
    out = tmp_path / "actor.safetensors"
    assert goid_main(["play", str(tmp_path / "run"), "--iteration", "1", "--export-policy", str(out)]) == 0
    assert out.read_bytes() == logged[5]
    assert load_played_policy(out, env=ENV).version == 5


# -- the node as a process, with the demo's policy -------------------------------------------------

@pytest.mark.e2e
def test_the_policy_node_process_drives_the_demo_policy_to_the_neighbour_cell(ros_env, tmp_path):
    log = tmp_path / "policy_node.log"
    with log.open("w") as output:
        process = subprocess.Popen([sys.executable, "-m", "policy_node.node", "--run", str(DEMO_POLICY), "--env", ENV,
                                    "--rate", "0"], env=ros_env, stdout=output, stderr=subprocess.STDOUT)
    try:
        ros.init([])
        node = ros.Node("demo_client")
        executor = ros.MultiThreadedExecutor()
        executor.add_node(node)
        threading.Thread(target=executor.spin, daemon=True).start()
        client = action.ActionClient(node, ACTION, "/reach_goal")
        assert client.wait_for_server(timeout_sec=30.0), log.read_text()
        handle = client.send_goal(ros.get_type(f"{ACTION}_Goal")(goal=list(NEIGHBOUR_CELL)), timeout_sec=10.0)
        assert handle.accepted
        answer = handle.get_result_async().result(timeout=30.0)
        assert answer.status == action.STATUS_SUCCEEDED and answer.result.reached
        executor.shutdown()
        node.destroy_node()
    finally:
        status = terminate(process)
    assert status == 0, log.read_text()
    assert "reached after" in log.read_text()


def test_every_topic_the_play_layouts_name_is_offered_by_the_policy_node_as_they_ask(fast_graph):
    from test_scene_and_layouts import (
        PLAY_FOXGLOVE_FILE,
        PLAY_RVIZ_FILE,
        foxglove_layout,
        foxglove_paths,
        rviz_displays,
    )

    expected_types = {"MarkerArray": "visualization_msgs/msg/MarkerArray", "Marker": "visualization_msgs/msg/Marker",
                      "Path": "nav_msgs/msg/Path", "Pose": "geometry_msgs/msg/PoseStamped"}
    asked = {d["Topic"]["Value"]: d for d in rviz_displays(PLAY_RVIZ_FILE) if isinstance(d.get("Topic"), dict)}
    foxglove = {path.split(".")[0] for path in foxglove_paths(foxglove_layout(PLAY_FOXGLOVE_FILE))}
    node = fast_graph.client_node
    wanted = set(asked) | foxglove | {"/tf"}
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        offered = dict(node.get_topic_names_and_types())
        if wanted <= set(offered):
            break
        time.sleep(0.1)
    assert wanted <= set(offered), wanted - set(offered)
    for topic, display in asked.items():
        assert offered[topic] == [expected_types[display["Class"].split("/")[1]]], topic
        durability = {info.qos_profile.durability.name for info in node.get_publishers_info_by_topic(topic)}
        assert durability == {"TRANSIENT_LOCAL" if display["Topic"]["Durability Policy"] == "Transient Local"
                              else "VOLATILE"}, topic
    subscribed = {info.node_name for info in node.get_subscriptions_info_by_topic("/goal_pose")}
    assert "policy_node" in subscribed


def test_a_recorded_play_session_reads_back_with_rosbags_and_draws_the_paths(fast_graph, tmp_path):
    """The action's topics are recorded with a schema rosbags parses to the same type hash; paths come back."""
    from rosbags.highlevel import AnyReader

    from goid_curriculum.bag.recorder import Recorder
    from goid_curriculum.runs.play_data import driven_paths

    recorder = Recorder(fast_graph.client_node, tmp_path / "bag", include=["^/policy/", "^/reach_goal/"])
    recorder.start()
    try:
        deadline = time.monotonic() + 10.0
        while "/reach_goal/_action/feedback" not in recorder.topics and time.monotonic() < deadline:
            time.sleep(0.05)
        for goal in ((4.0, 0.0), (-4.0, 4.0)):
            fast_graph.goal(*goal).get_result_async().result(timeout=20.0)
        time.sleep(0.5)
    finally:
        recorder.stop()  # a failure above must not leave its threads on the graph for the next tests
    with AnyReader([tmp_path / "bag"]) as reader:  # checks each schema's RIHS01 hash against the recorded one
        connections = [c for c in reader.connections if c.topic == "/reach_goal/_action/feedback"]
        decoded = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(connections=connections)]
    assert connections[0].msgtype == "goid_interfaces/action/ReachGoal_FeedbackMessage"
    assert decoded and decoded[-1].feedback.steps > 0
    paths = driven_paths(tmp_path / "bag")
    assert [(p.goal, p.reached) for p in paths] == [((4.0, 0.0), True), ((-4.0, 4.0), False)]
    assert paths[0].points[0] == pytest.approx([0.0, 0.0]) and paths[0].points[-1][0] > 3.6


def test_schemas_of_message_types_are_rosbags_own_and_action_types_keep_their_names():
    from goid_curriculum.ros import definitions

    store = definitions.shared_typestore()
    for msgtype in ("visualization_msgs/msg/MarkerArray", "sensor_msgs/msg/PointCloud2", "nav_msgs/msg/Path",
                    "action_msgs/msg/GoalStatusArray"):
        ours = definitions.definition_text(store, msgtype) + "".join(
            f"{'=' * 80}\nMSG: {definitions.schema_name(name)}\n{definitions.definition_text(store, name)}"
            for name in definitions.dependencies(store, msgtype))
        assert ours == definitions.msgdef(msgtype) == store.generate_msgdef(msgtype, ros_version=2)[0]
    text = definitions.msgdef(f"{ACTION}_FeedbackMessage")
    assert "goid_interfaces/action/ReachGoal_Feedback feedback" in text
    assert "MSG: goid_interfaces/action/ReachGoal_Feedback\n" in text and "MSG: geometry_msgs/Pose\n" in text
