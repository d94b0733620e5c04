"""GoalGAN's N-dimensional point mass (point_nd2 ... point_nd6) and goals of any dimension end to end.

The env against the anchor's own update (rllab-curriculum's ndim_point/point_env.py, re-written here in
numpy): feasibility on and off the feasible box, the success distance in N-D, the coverage grid; then a
4-D run of `goid train` whose goals go through request, sim, reports, labels, buffers, the bag and
`goid export` unchanged; a goal of the wrong dimension refused with both dimensions named.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import threading
import time

import numpy as np
import pytest
from e2e_helpers import TINY_BUDGET, run_goid

from goid_curriculum import ros
from goid_curriculum.common.pointcloud import cloud_to_goals, goals_to_cloud
from goid_curriculum.common.tasks import POINT_ND_DIMS, make_task
from sim_node.batched_env import BatchedEnv

DIMS = list(POINT_ND_DIMS)


@contextlib.contextmanager
def spinning(*nodes):
    """The nodes spun by one executor in a thread; destroyed after."""
    executor = ros.MultiThreadedExecutor()
    for node in nodes:
        executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        yield
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()


def anchor_step(pos, vel, action, upper):
    """rllab-curriculum's PointEnv.step ('linear' control) after rllab's normalize onto its action bound 2."""
    acceleration = np.clip(action, -1, 1) * 2.0
    vel = np.clip(vel + acceleration * 0.02, -5.0, 5.0)
    pos = np.clip(pos + vel * 0.02, -upper, upper)
    return pos, vel


@pytest.mark.parametrize("dim", DIMS)
def test_feasible_goals_are_the_anchors_box_and_nothing_else(dim):
    task = make_task(f"point_nd{dim}")
    assert (task.goal_dim, task.obs_dim, task.act_dim, task.horizon) == (dim, 2 * dim + dim, dim, 200)
    inside = np.array([[0.9, 4.9] + [0.29] * (dim - 2), [0.0] * dim, [-1.0, -5.0] + [-0.3] * (dim - 2)])
    assert task.is_feasible(inside).all()
    off = [[1.1, 0.0] + [0.0] * (dim - 2), [0.0, 5.2] + [0.0] * (dim - 2)]
    if dim > 2:
        off += [[0.0, 0.0] + [0.0] * (dim - 3) + [0.31], [0.0, 0.0, -4.0] + [0.0] * (dim - 3)]
    assert not task.is_feasible(np.array(off)).any()
    if dim > 2:
        assert task.in_bounds(np.array(off[-1:])).all()  # inside the goal box [-5, 5]^N, off the feasible box
    samples = task.sample_feasible(500, np.random.default_rng(0))
    assert samples.shape == (500, dim) and task.is_feasible(samples).all()


@pytest.mark.parametrize("dim", [2, 4, 6])
def test_success_is_within_the_anchors_epsilon_in_n_dimensions(dim):
    task = make_task(f"point_nd{dim}")
    assert task.success_radius == pytest.approx(0.3 * np.sqrt(dim / 2))
    env = BatchedEnv(task, 2, nthread=0)
    try:
        direction = np.ones(dim) / np.sqrt(dim)  # a diagonal: every coordinate counts toward the distance
        goals = np.stack([0.99 * task.success_radius * direction, 1.01 * task.success_radius * direction])
        env.reset(goals)
        _obs, rewards, terminated, _truncated, achieved = env.step(np.zeros((2, dim)))
        assert rewards.tolist() == [1.0, 0.0] and terminated.tolist() == [True, False]
        assert achieved.shape == (2, dim)
    finally:
        env.close()


@pytest.mark.parametrize("dim", [2, 5])
def test_mujoco_moves_the_point_as_the_anchors_update_does(dim):
    task = make_task(f"point_nd{dim}")
    upper = np.array(task.feasible_high)
    env = BatchedEnv(task, 6, nthread=0)
    rng = np.random.default_rng(dim)
    try:
        env.reset(np.full((6, dim), 4.0).clip(-upper, upper))
        pos, vel, worst = np.zeros((6, dim)), np.zeros((6, dim)), 0.0
        for step in range(300):
            action = rng.uniform(-1.5, 1.5, size=(6, dim)) if step < 150 else np.ones((6, dim))  # then to the bounds
            env.step(action)
            pos, vel = anchor_step(pos, vel, action, upper)
            worst = max(worst, float(np.abs(env.qpos - pos).max()), float(np.abs(env.qvel - vel).max()))
        # the bounds are reached and held, with the velocity at its limit
        assert np.allclose(env.qpos, upper) and np.allclose(env.qvel, 5.0)
        # the anchor clips the velocity before moving, MuJoCo's Euler after: at most a·dt² a step apart
        assert worst < 2e-3
    finally:
        env.close()


@pytest.mark.parametrize("dim", DIMS)
def test_the_coverage_grid_covers_the_feasible_box_only(dim):
    task = make_task(f"point_nd{dim}")
    grid = task.coverage_grid(0.5)
    assert grid.shape == (4 * 20 * 2 ** (dim - 2), dim) and task.is_feasible(grid).all()
    assert len(np.unique(grid[:, :2], axis=0)) == 80  # 4 x 20 cells in (x1, x2), 2 values per further axis


def test_a_goal_of_the_wrong_dimension_is_refused_by_the_sim_with_both_dimensions(ros_env):
    from sim_node.node import SimNode

    ros.init([])
    sim = SimNode(parameter_overrides={"env": "point_mass_multipath", "num_envs": 4, "evaluate_envs": 4})
    client_node = ros.Node("nd_client")
    with spinning(sim, client_node):
        evaluate = ros.get_type("goid_interfaces/srv/Evaluate")
        client = client_node.create_client(evaluate, "/sim/evaluate")
        assert client.wait_for_service(timeout_sec=10.0)
        from goid_curriculum.common.policy import GaussianActor, actor_to_bytes

        policy = np.frombuffer(actor_to_bytes(GaussianActor(6, 2)), np.uint8)
        request = evaluate.Request(policy=policy, goals=goals_to_cloud(np.zeros((2, 3))), rollouts_per_goal=1)
        response = client.call(request, timeout_sec=10.0)
        assert not response.ok
        assert "3 dimensions (x, y, z)" in response.error and "goals have 2 (x, y)" in response.error


@pytest.mark.e2e
def test_a_4d_run_keeps_its_goals_4d_from_request_to_export_and_refuses_a_2d_resume(ros_env, tmp_path):
    run_dir = tmp_path / "run"
    result = run_goid(ros_env, "train", *TINY_BUDGET, "--env", "point_nd4", "--updates-per-iteration", "1",
                      "--iterations", "2", "--out", str(run_dir), timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    from goid_curriculum.bag.reader import open_bag

    task = make_task("point_nd4")
    served, labelled, buffers, reports = {}, {}, [], []
    with open_bag(run_dir / "bag") as bag:
        topics = ["/curriculum/goals", "/curriculum/labels", "/curriculum/goid_buffer", "/curriculum/easy_buffer",
                  "/curriculum/reports"]
        for item in bag.messages(topics):
            goals, attributes = cloud_to_goals(item.message)
            names = [f.name for f in item.message.fields][:4]
            assert goals.shape[1] == 4 and names == ["x", "y", "z", "g3"], (item.topic, names)
            if item.topic == "/curriculum/goals":
                served[int(attributes["iteration"][0])] = goals
            elif item.topic == "/curriculum/labels" and len(goals):
                labelled[int(attributes["iteration"][0])] = goals
            elif item.topic == "/curriculum/reports":
                reports.append((goals, attributes))
            else:
                buffers.append(goals)
    # The goals labelled at iteration i are the ones served for it, unchanged (float32 on the wire).
    for iteration, goals in labelled.items():
        if iteration >= 1:
            rows = {tuple(g) for g in served[iteration]}
            assert all(tuple(g) in rows for g in goals), iteration
    # Every reported episode chased a served goal of its iteration, all four coordinates.
    for goals, attributes in reports:
        iteration = int(attributes["iteration"][0])
        if iteration >= 1:
            rows = {tuple(g) for g in served[iteration]}
            assert all(tuple(g) in rows for g in goals)
    assert any(len(b) for b in buffers) and all(task.in_bounds(b).all() for b in buffers if len(b))

    export = run_goid(ros_env, "export", str(run_dir / "bag"), "--topic", "/curriculum/labels")
    assert export.returncode == 0, export.stderr
    rows = list(csv.DictReader(io.StringIO(export.stdout)))
    assert {"x", "y", "z", "g3", "label"} <= set(rows[0])
    last = max(labelled)
    exported = np.array([[float(r[k]) for k in ("x", "y", "z", "g3")] for r in rows if float(r["iteration"]) == last])
    np.testing.assert_array_equal(exported.astype(np.float32), labelled[last])

    plot = run_goid(ros_env, "plot", str(run_dir), "--out", str(tmp_path / "figures"))
    assert plot.returncode == 0, plot.stderr
    assert (tmp_path / "figures" / "goals_run.png").stat().st_size > 10_000

    # The same checkpoint resumed as a 2-D task: refused before any node starts, naming both sizes.
    stored = json.loads((run_dir / "run.json").read_text())
    (run_dir / "run.json").write_text(json.dumps({**stored, "env": "point_mass_multipath"}))
    resumed = run_goid(ros_env, "train", "--resume", str(run_dir), "--iterations", "3")
    assert resumed.returncode == 2
    line = resumed.stderr.strip().splitlines()[-1]
    assert "obs_dim 12, act_dim 4" in line and "needs 6, 2" in line, line


def test_the_uniform_baseline_samples_the_whole_goal_box_or_says_the_feasible_region_is_too_small():
    from dataclasses import replace

    from goid_curriculum.curriculum.curriculum import CurriculumConfig
    from goid_curriculum.curriculum.generators import make_generator

    task = make_task("point_nd6")
    low, high = np.array(task.goal_low), np.array(task.goal_high)
    rng = np.random.default_rng(0)
    whole = make_generator("uniform", replace(CurriculumConfig(), uniform_feasible_only=False), low, high, 0.3, rng,
                           task.is_feasible)
    goals = whole.sample(2000, rng)
    assert task.in_bounds(goals).all() and task.is_feasible(goals).sum() < 5  # GoalGAN's baseline: almost none
    feasible_only = make_generator("uniform", CurriculumConfig(), low, high, 0.3, rng, task.is_feasible)
    with pytest.raises(ValueError, match="uniform_feasible_only false"):
        feasible_only.sample(300, rng)


def test_a_4d_curriculum_refuses_2d_requests_and_reports_naming_both_dimensions(ros_env, tmp_path):
    from goid_curriculum.curriculum_node import CurriculumNode

    ros.init([])
    curriculum = CurriculumNode(parameter_overrides={"env": "point_nd4", "checkpoint_dir": str(tmp_path)})
    client = ros.Node("nd_curriculum_client")
    logs = []
    client.create_subscription(ros.get_type("rcl_interfaces/msg/Log"), "/rosout", lambda m: logs.append(m.msg),
                               ros.qos.ROSOUT)
    with spinning(curriculum, client):
        request_goals = ros.get_type("goid_interfaces/srv/RequestGoals")
        requests = client.create_client(request_goals, "/curriculum/request_goals")
        assert requests.wait_for_service(timeout_sec=10.0)
        response = requests.call(request_goals.Request(iteration=1, num_goid=20, num_easy=10,
                                                       visited=goals_to_cloud(np.zeros((5, 2)))), timeout_sec=20.0)
        assert not response.ok and "have 2 dimensions, point_nd4 has 4" in response.error, response.error
        reports = client.create_publisher(ros.get_type("sensor_msgs/msg/PointCloud2"), "/curriculum/reports",
                                          ros.QoSProfile(depth=1, history=ros.HistoryPolicy.KEEP_ALL))
        assert reports.wait_for_subscribers(1, timeout_sec=10.0)
        reports.publish(goals_to_cloud(np.zeros((3, 2)), attributes={"success": [1, 0, 1], "iteration": [1, 1, 1]}))
        deadline = time.monotonic() + 10.0
        while not any("report goals have 2 dimensions, point_nd4 has 4" in line for line in logs):
            assert time.monotonic() < deadline, logs
            time.sleep(0.05)
        assert curriculum.rejected_reports == 1


def test_goid_train_refuses_feasible_only_uniform_sampling_where_feasible_goals_are_too_rare(tmp_path, capsys):
    from goid_curriculum.cli.main import main as goid_main

    out = tmp_path / "run"
    assert goid_main(["train", "--env", "point_nd4", "--method", "uniform", "--out", str(out)]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "0.085 % of point_nd4's goal box is feasible" in line and "uniform_feasible_only=false" in line, line
    assert not out.exists()  # refused before anything was made
