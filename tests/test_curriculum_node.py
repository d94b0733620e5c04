"""curriculum_node over DDS with a stand-in sim in another process (loopback, own domain id).

The stand-in serves /sim/evaluate (success falls off with distance from the start) and, for every
goal set on /curriculum/goals, publishes real episode reports on /curriculum/reports.
"""

import contextlib
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from inbox import Inbox

from goid_curriculum import ros
from goid_curriculum.common.pointcloud import cloud_to_goals, goals_to_cloud
from goid_curriculum.curriculum_node import CurriculumNode, CurriculumParameters, build_parser

STAND_IN_SIM = r"""
import numpy as np
from goid_curriculum import ros
from goid_curriculum.common.pointcloud import cloud_to_goals, goals_to_cloud

ros.init([])
node = ros.Node("stand_in_sim", namespace="/sim")
cloud_type = ros.get_type("sensor_msgs/msg/PointCloud2")
reports = node.create_publisher(cloud_type, "/curriculum/reports",
                                ros.QoSProfile(depth=1, history=ros.HistoryPolicy.KEEP_ALL))

def success_of(goals):
    return np.clip(1.5 - np.linalg.norm(goals, axis=1), 0.0, 1.0)

def on_evaluate(request, response):
    goals, _ = cloud_to_goals(request.goals)
    response.success = success_of(goals.astype(float)).astype(np.float32)
    response.ok = True
    return response

def on_goals(msg):
    goals, attributes = cloud_to_goals(msg)
    iteration = attributes["iteration"][0]
    episodes = np.repeat(goals, 2, axis=0)  # the float32 values the sim was given
    success = (np.random.default_rng(int(iteration)).random(len(episodes))
               < success_of(episodes.astype(float))).astype(np.float32)
    reports.publish(goals_to_cloud(episodes, {"success": success,
                                              "iteration": np.full(len(episodes), iteration)}))

node.create_service(ros.get_type("goid_interfaces/srv/Evaluate"), "evaluate", on_evaluate)
node.create_subscription(cloud_type, "/curriculum/goals", on_goals, ros.qos.LATCHED)
print("ready", flush=True)
ros.spin(node)
node.destroy_node()
ros.shutdown()
"""


@contextlib.contextmanager
def stand_in_sim(env_vars):
    process = subprocess.Popen(
        [sys.executable, "-c", STAND_IN_SIM],
        env=env_vars,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stdout.readline().strip() == "ready", process.stderr.read()
        yield process
    finally:
        process.terminate()
        try:
            process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.communicate()


def wait_until(condition, timeout=10.0, describe=lambda: ""):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.02)
    raise AssertionError(f"condition not met in time {describe()}")


def state_of(node):
    tensors, metadata = node.curriculum.state_dict()
    return {k: v.copy() for k, v in tensors.items()}, metadata


def stats_of(node):
    return lambda: f"(stats {node.curriculum.stats()}, rejected reports {node.rejected_reports})"


def state_difference(a, b):
    """Names of the tensors and metadata entries that differ between two `state_of` results."""
    missing = object()
    tensors = {k for k in a[0].keys() | b[0].keys() if not np.array_equal(a[0].get(k, missing), b[0].get(k, missing))}
    return sorted(tensors | {k for k in a[1].keys() | b[1].keys() if a[1].get(k) != b[1].get(k)})


def test_parameters_have_paper_defaults_and_help():
    defaults = CurriculumParameters()
    assert (defaults.num_goid, defaults.num_easy, defaults.max_size, defaults.max_new) == (200, 100, 300, 30)
    assert (defaults.noise_variance, defaults.success_min, defaults.success_max) == (0.5, 0.1, 0.9)
    assert (defaults.rollouts_per_goal, defaults.bootstrap_goals, defaults.coverage_rollouts) == (4, 200, 3)
    assert defaults.eviction == "uniform" and defaults.labeling == "training"
    text = build_parser().format_help()
    assert "--max-new" in text and "(default: 30)" in text and "--sim-namespace" in text


def test_request_report_request_cycle_over_dds(ros_env, tmp_path):
    cloud_type = ros.get_type("sensor_msgs/msg/PointCloud2")
    RequestGoals = ros.get_type("goid_interfaces/srv/RequestGoals")
    Checkpoint = ros.get_type("goid_interfaces/srv/Checkpoint")
    with stand_in_sim(ros_env):
        curriculum = CurriculumNode(parameter_overrides={"coverage_every": 1, "coverage_rollouts": 1,
                                                         "checkpoint_dir": str(tmp_path)})
        client = ros.Node("curriculum_test_client")
        inboxes = {
            name: Inbox() for name in ("goals", "labels", "goid_buffer", "easy_buffer", "coverage_map")
        }
        for name, inbox in inboxes.items():
            client.create_subscription(cloud_type, f"/curriculum/{name}", inbox, ros.qos.LATCHED)
        markers, stats, reports = Inbox(), Inbox(), Inbox()
        client.create_subscription(
            ros.get_type("visualization_msgs/msg/MarkerArray"),
            "/curriculum/markers",
            markers,
            ros.qos.LATCHED,
        )
        client.create_subscription(
            ros.get_type("diagnostic_msgs/msg/DiagnosticArray"), "/curriculum/stats", stats, ros.qos.DEFAULT
        )
        client.create_subscription(
            cloud_type,
            "/curriculum/reports",
            reports,
            ros.QoSProfile(depth=1, history=ros.HistoryPolicy.KEEP_ALL),
        )
        report_pub = client.create_publisher(
            cloud_type, "/curriculum/reports", ros.QoSProfile(depth=1, history=ros.HistoryPolicy.KEEP_ALL)
        )
        requests = client.create_client(RequestGoals, "/curriculum/request_goals")
        checkpoints = client.create_client(Checkpoint, "/curriculum/checkpoint")
        executor = ros.MultiThreadedExecutor(num_threads=3)
        executor.add_node(curriculum)
        executor.add_node(client)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        try:
            assert requests.wait_for_service(timeout_sec=10.0)

            def request(iteration, num_goid=20, num_easy=10, visited=None):
                visited_cloud = goals_to_cloud(np.zeros((0, 2)) if visited is None else visited)
                return requests.call(
                    RequestGoals.Request(
                        iteration=iteration, num_goid=num_goid, num_easy=num_easy, visited=visited_cloud
                    ),
                    timeout_sec=30.0,
                )

            # Iteration 1 bootstraps from the visited states, labelled by the stand-in's evaluate.
            visited = np.random.default_rng(0).normal(0.0, 0.8, size=(500, 2))
            response = request(1, visited=visited)
            assert response.ok, response.error
            goals, attributes = cloud_to_goals(response.goals)
            assert goals.shape == (30, 2) and set(np.unique(attributes["source"])) <= {0.0, 1.0}
            assert curriculum.curriculum.bootstrapped and len(curriculum.curriculum.last_labeling[0]) == 200
            goid_before = curriculum.curriculum.goid_goals
            assert len(goid_before) > 0

            # The stand-in reports 2 episodes per served goal; the node must have them all.
            reports.wait_for(lambda m: m.width == 60)
            wait_until(lambda: curriculum.curriculum.stats()["reports/episodes"] == 60, describe=stats_of(curriculum))

            response = request(2)
            assert response.ok, response.error
            labelled, success, labels = curriculum.curriculum.last_labeling
            np.testing.assert_array_equal(labelled.astype(np.float32), goals)
            assert np.all(labels >= 0)  # every served goal had episodes
            np.testing.assert_array_equal(np.isnan(success), False)
            assert (
                not np.array_equal(curriculum.curriculum.goid_goals, goid_before)
                or curriculum.curriculum.stats()["goid_buffer/inserted"] == 0
            )

            # Every topic carries the closed iteration's state.
            served = inboxes["goals"].wait_for(lambda m: cloud_to_goals(m)[1]["iteration"][0] == 2)
            assert served.width == 30 and served.header.frame_id == "map"
            label_msg = inboxes["labels"].wait_for(lambda m: m.width == 30)
            np.testing.assert_array_equal(cloud_to_goals(label_msg)[1]["label"], labels)
            # The newest buffer clouds may still be iteration 1's for a moment: wait for this state's.
            for name, buffer in (("goid_buffer", curriculum.curriculum.goid_goals),
                                 ("easy_buffer", curriculum.curriculum.easy_goals)):
                inboxes[name].wait_for(lambda m, b=buffer: m.width == len(b)
                                       and np.allclose(cloud_to_goals(m)[0], b, atol=1e-6))
            coverage_msg = inboxes["coverage_map"].wait_for(lambda m: True)
            assert coverage_msg.width == len(curriculum.coverage_grid)
            marker_msg = markers.wait_for(lambda m: sum(len(k.points) for k in m.markers) == 30)
            colours = {k.ns: (k.color.r, k.color.g, k.color.b) for k in marker_msg.markers}
            assert colours["easy"][1] > 0.5 and colours["goid"][2] > 0.5 and colours["hard"][0] > 0.5
            assert all(k.header.frame_id == "map" for k in marker_msg.markers)
            stat = stats.wait_for(
                lambda m: any(kv.key == "iteration" and kv.value == "2" for kv in m.status[0].values)
            )
            keys = {kv.key for kv in stat.status[0].values}
            assert {"goid_buffer/size", "easy_buffer/size", "labels/goid", "coverage"} <= keys
            assert 0.0 <= curriculum.last_coverage <= 1.0

            # Bad requests: ok=false with a reason, state untouched. The stand-in's reports on
            # iteration 2's goals must be in first, or their arrival would change the state.
            reports.wait_for(lambda m: m.width == 60 and cloud_to_goals(m)[1]["iteration"][0] == 2)
            wait_until(lambda: curriculum.curriculum.stats()["reports/episodes"] == 60, describe=stats_of(curriculum))
            before = state_of(curriculum)
            # The request just served, sent again (a retry after a lost reply): the same goals, nothing closed.
            again = request(2)
            assert again.ok, again.error
            np.testing.assert_array_equal(cloud_to_goals(again.goals)[0], cloud_to_goals(served)[0])
            assert not state_difference(before, state_of(curriculum)), state_difference(before, state_of(curriculum))
            bad = {
                "backwards": lambda: request(1),
                "served iteration, other counts": lambda: request(2, 10, 10),
                "skip": lambda: request(4),
                "zero": lambda: request(3, 0, 0),
                "huge": lambda: request(3, 10**6, 10**6),
                "nan visited": lambda: request(3, visited=np.array([[np.nan, 0.0]])),
                "wrong dim": lambda: request(3, visited=np.zeros((4, 3))),
            }
            for name, call in bad.items():
                response = call()
                assert not response.ok and response.error and "\n" not in response.error, name
            assert not state_difference(before, state_of(curriculum)), state_difference(before, state_of(curriculum))

            # Bad reports: a warning, nothing recorded.
            rejected = curriculum.rejected_reports
            served_goal = goals[:1]
            for cloud in (
                goals_to_cloud(served_goal, {"success": [np.nan], "iteration": [2]}),
                goals_to_cloud(served_goal, {"success": [1.0], "iteration": [7]}),
                goals_to_cloud(np.zeros((1, 3)), {"success": [1.0], "iteration": [2]}),
            ):
                report_pub.publish(cloud)
            wait_until(lambda: curriculum.rejected_reports >= rejected + 3)
            assert not state_difference(before, state_of(curriculum)), state_difference(before, state_of(curriculum))

            # Checkpoint: save, change, restore.
            path = str(tmp_path / "curriculum.safetensors")
            saved = checkpoints.call(
                Checkpoint.Request(path=path, restore=False, iteration=2), timeout_sec=10
            )
            assert saved.ok, saved.error
            assert request(3).ok
            restored = checkpoints.call(Checkpoint.Request(path=path, restore=True), timeout_sec=10)
            assert restored.ok and restored.iteration == 2 and curriculum.curriculum.iteration == 2
            missing = checkpoints.call(
                Checkpoint.Request(path=str(tmp_path / "none"), restore=True), timeout_sec=10
            )
            assert not missing.ok and missing.error
            # Only inside checkpoint_dir, only .safetensors or a directory, never through a link out.
            outside = tmp_path.parent / f"{tmp_path.name}_outside"
            outside.mkdir()
            victim = tmp_path / "notes.txt"
            victim.write_text("keep me")
            (tmp_path / "link").symlink_to(outside)
            for bad, says in ((str(outside), "outside checkpoint_dir"), ("../x.safetensors", "outside"),
                              (str(victim), "neither a directory"), ("link", "outside checkpoint_dir"),
                              ("link/c.safetensors", "outside checkpoint_dir"),
                              # Found by bench/fuzz_services.py: these were bare exceptions before.
                              ("nul\x00byte.safetensors", "NUL byte"), ("a" * 5000 + ".safetensors", "255 bytes")):
                refused = checkpoints.call(Checkpoint.Request(path=bad, restore=False, iteration=2), timeout_sec=10)
                assert not refused.ok and says in refused.error, (bad, refused.error)
            assert victim.read_text() == "keep me" and not any(outside.iterdir())
            assert checkpoints.call(Checkpoint.Request(path="curriculum.safetensors", restore=True),
                                    timeout_sec=10).ok  # relative to the root, and the node still serves
        finally:
            executor.shutdown()
            curriculum.destroy_node()
            client.destroy_node()


def test_bad_parameter_is_refused(ros_env):
    with pytest.raises((ros.ParameterError, ValueError)):
        CurriculumNode(parameter_overrides={"generator": "vae"})
