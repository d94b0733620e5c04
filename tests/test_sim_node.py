"""sim_node over DDS: collect, evaluate and bad requests from another process (loopback, own domain)."""

import contextlib
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import torch
from inbox import Inbox

from goid_curriculum import ros
from goid_curriculum.common.pointcloud import cloud_to_goals, goals_to_cloud
from goid_curriculum.common.policy import GaussianActor, actor_to_bytes
from sim_node.node import SimNode, SimParameters, build_parser

NUM_ENVS, HORIZON = 8, 20


@contextlib.contextmanager
def sim_node_process(env_vars, *extra, env="point_mass_multipath"):
    """The sim node as its own OS process, namespace /sim_0, a small fast batch."""
    command = [sys.executable, "-m", "sim_node.node", "--env", env,
               "--num-envs", str(NUM_ENVS), "--horizon", str(HORIZON), "--nthread", "1", *extra,
               "--ros-args", "-r", "__ns:=/sim_0", "-p", "pose_rate:=20.0"]
    process = subprocess.Popen(command, env=env_vars, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    try:
        yield process
    finally:
        process.terminate()
        try:
            _out, err = process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            _out, err = process.communicate()
        # SIGTERM is a clean shutdown: exit status 0.
        assert process.returncode == 0, err


def point_mass_policy(version=0):
    torch.manual_seed(0)
    return actor_to_bytes(GaussianActor(6, 2), version=version)


def test_collect_evaluate_and_bad_requests_over_dds(ros_env):
    Collect = ros.get_type("goid_interfaces/srv/Collect")
    Evaluate = ros.get_type("goid_interfaces/srv/Evaluate")
    PointCloud2 = ros.get_type("sensor_msgs/msg/PointCloud2")
    PoseStamped = ros.get_type("geometry_msgs/msg/PoseStamped")
    UInt8MultiArray = ros.get_type("std_msgs/msg/UInt8MultiArray")
    DiagnosticArray = ros.get_type("diagnostic_msgs/msg/DiagnosticArray")
    reliable_all = ros.QoSProfile(depth=1, history=ros.HistoryPolicy.KEEP_ALL)

    with sim_node_process(ros_env) as process:
        node = ros.Node("sim_test_client")
        reports, poses, stats = Inbox(), Inbox(), Inbox()
        node.create_subscription(PointCloud2, "/curriculum/reports", reports, reliable_all)
        node.create_subscription(DiagnosticArray, "/sim_0/stats", stats, ros.qos.DEFAULT)
        node.create_subscription(PoseStamped, "/sim_0/agent_pose", poses, ros.qos.DEFAULT)
        policy_pub = node.create_publisher(UInt8MultiArray, "/learner/policy", ros.qos.LATCHED)
        executor = ros.SingleThreadedExecutor()
        executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        collect_client = node.create_client(Collect, "/sim_0/collect")
        evaluate_client = node.create_client(Evaluate, "/sim_0/evaluate")
        assert collect_client.wait_for_service(timeout_sec=20.0), process.poll()
        assert evaluate_client.wait_for_service(timeout_sec=5.0)

        # -- a collect: start goal (reached at once) and a far corner (never, in 20 steps) --
        goals = np.array([[0.0, 0.0], [3.25, 3.25]], dtype=np.float32)
        request = Collect.Request(policy=np.frombuffer(point_mass_policy(), np.uint8), iteration=3,
                                  goals=goals_to_cloud(goals, attributes={"source": [0, 1]}),
                                  num_samples=NUM_ENVS * 30, seed=5)
        response = collect_client.call(request, timeout_sec=30.0)
        assert response.ok, response.error
        batch, outcomes = response.batch, response.outcomes
        rows = 30 * NUM_ENVS
        assert (batch.num_steps, batch.num_envs) == (30, 8)
        assert (batch.obs_dim, batch.act_dim, batch.goal_dim) == (6, 2, 2)
        assert len(batch.observations) == rows * 6 and len(batch.actions) == rows * 2
        for name in ("log_probs", "rewards", "terminated", "truncated"):
            assert len(getattr(batch, name)) == rows
        assert len(batch.achieved_goals) == rows * 2
        assert len(batch.bootstrap_observations) == len(batch.bootstrap_rows) * 6
        episode_goals = np.asarray(outcomes.goals).reshape(-1, 2)
        success = np.asarray(outcomes.success)
        assert outcomes.goal_dim == 2 and len(episode_goals) == len(success) == len(outcomes.lengths) > 0
        assert success.sum() == np.asarray(batch.rewards).sum()
        assert (success == (np.linalg.norm(episode_goals, axis=1) < 1.0)).all()
        # Time-major rows: the goals in the observations come from the set.
        obs_goals = np.asarray(batch.observations).reshape(rows, 6)[:, 4:]
        assert (np.abs(obs_goals[:, None] - goals[None]).max(-1).min(1) < 1e-6).all()

        # -- the same outcomes arrive on /curriculum/reports, with the iteration --
        received = reports.wait(1)
        assert len(received) == 1
        report_goals, attributes = cloud_to_goals(received[0])
        np.testing.assert_array_equal(report_goals, episode_goals)
        np.testing.assert_array_equal(attributes["success"], success)
        assert (attributes["iteration"] == 3).all() and received[0].header.frame_id == "map"
        assert poses.wait(1) and poses.messages[0].header.frame_id == "map"
        # /sim_0/stats: 240 single-copy steps, 30 batch steps in each of the 2 shards of 4 copies.
        collect_stats = {kv.key: kv.value for kv in stats.wait(1)[0].status[0].values}
        assert (collect_stats["request"], collect_stats["iteration"]) == ("collect", "3")
        assert (int(collect_stats["env_steps"]), int(collect_stats["step_calls"])) == (240, 60)
        assert int(collect_stats["total/collect/env_steps"]) == 240
        assert int(collect_stats["total/evaluate/env_steps"]) == 0

        # -- evaluate with the request's policy, then with the latest /learner/policy --
        eval_goals = goals_to_cloud(np.array([[0.05, -0.05], [3.25, 3.25], [-0.1, 0.1]]))
        response = evaluate_client.call(Evaluate.Request(policy=np.frombuffer(point_mass_policy(), np.uint8),
                                                          goals=eval_goals, rollouts_per_goal=3, seed=1),
                                        timeout_sec=30.0)
        assert response.ok, response.error
        assert np.asarray(response.success).tolist() == [1.0, 0.0, 1.0]
        latest = Evaluate.Request(goals=eval_goals, rollouts_per_goal=2, seed=1)
        response = evaluate_client.call(latest, timeout_sec=30.0)
        assert not response.ok and "/learner/policy" in response.error
        policy_pub.publish(UInt8MultiArray(data=np.frombuffer(point_mass_policy(version=7), np.uint8)))
        deadline = time.monotonic() + 10
        while not response.ok and time.monotonic() < deadline:
            time.sleep(0.1)
            response = evaluate_client.call(latest, timeout_sec=30.0)
        assert response.ok, response.error
        assert np.asarray(response.success).tolist() == [1.0, 0.0, 1.0]

        # -- bad requests: ok=false with a reason naming the problem; the node keeps serving --
        good = dict(policy=np.frombuffer(point_mass_policy(), np.uint8), iteration=3,
                    goals=goals_to_cloud(goals), num_samples=16, seed=0)
        ant_policy = np.frombuffer(actor_to_bytes(GaussianActor(43, 8)), np.uint8)
        bad_collects = [
            (dict(goals=goals_to_cloud(np.zeros((2, 3)))), "3 dimensions"),
            (dict(goals=goals_to_cloud(np.array([[0.0, 0.0], [np.nan, 1.0]]))),
             "goal 1 is (nan, 1): not finite"),
            (dict(goals=goals_to_cloud(np.array([[0.0, 0.0], [9.0, 0.0]]))), "goal 1 (9, 0) is outside"),
            (dict(goals=goals_to_cloud(np.zeros((0, 2)))), "no points"),
            (dict(policy=np.frombuffer(b"not a policy at all", np.uint8)), "policy"),
            (dict(policy=ant_policy), "obs_dim 43"),
            (dict(num_samples=0), "num_samples 0"),
            (dict(num_samples=4_000_000_000), "num_samples 4000000000"),
        ]
        for change, reason in bad_collects:
            response = collect_client.call(Collect.Request(**{**good, **change}), timeout_sec=30.0)
            assert not response.ok, change
            assert reason in response.error and response.error.startswith("collect: "), response.error
        bad_evaluate = Evaluate.Request(policy=good["policy"], goals=eval_goals, rollouts_per_goal=0)
        response = evaluate_client.call(bad_evaluate, timeout_sec=30.0)
        assert not response.ok and "rollouts_per_goal 0" in response.error
        response = collect_client.call(Collect.Request(**good), timeout_sec=30.0)
        assert response.ok and response.batch.num_steps == 2
        assert len(reports.messages) >= 1  # refused requests published nothing new before this one

        executor.shutdown()
        node.destroy_node()


def test_default_names_and_parameters(ros_env):
    node = SimNode(parameter_overrides={"num_envs": 2, "nthread": 1})
    try:
        assert node.get_fully_qualified_name() == "/sim/sim_node"
        assert node.resolve_name("collect") == "/sim/collect"
        assert node.resolve_name("agent_pose") == "/sim/agent_pose"
        assert node.params == SimParameters(num_envs=2, nthread=1)
        assert node.env.num_envs == 2 and node.env.horizon == 400
    finally:
        node.destroy_node()
    # num_envs 0 means samples_per_update / horizon: 20,000 / 400 for the point mass.
    node = SimNode(namespace="/sim_1", parameter_overrides={"nthread": 1})
    try:
        assert node.resolve_name("evaluate") == "/sim_1/evaluate"
        assert node.env.num_envs == 50
        assert [shard.num_envs for shard in node.env.shards] == [25, 25]  # shards: 2 by default
    finally:
        node.destroy_node()
    with pytest.raises(ros.ParameterError, match="unknown env"):
        SimNode(parameter_overrides={"env": "cartpole"})
    with pytest.raises(ros.ParameterError, match="shards.*1..256"):
        SimNode(parameter_overrides={"shards": 0})


def test_help_lists_every_parameter(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--help"])
    text = capsys.readouterr().out
    for name in ("--env", "--num-envs", "--nthread", "--shards", "--seed", "--pose-rate", "--horizon"):
        assert name in text
    assert "point_mass_multipath" in text


def test_side_by_side_nodes_do_not_repeat_each_other(ros_env):
    Collect = ros.get_type("goid_interfaces/srv/Collect")
    request = Collect.Request(policy=np.frombuffer(point_mass_policy(), np.uint8), iteration=0,
                              goals=goals_to_cloud(np.array([[1.0, 1.0], [-1.0, 3.0]])), num_samples=40,
                              seed=9)
    overrides = {"num_envs": 4, "nthread": 1, "horizon": 10, "pose_rate": 0.0}
    observations = {}
    for label, namespace in (("first", "/sim_0"), ("again", "/sim_0"), ("other", "/sim_1")):
        node = SimNode(namespace=namespace, parameter_overrides=overrides)
        try:
            response = node.on_collect(request, Collect.Response())
            assert response.ok, response.error
            observations[label] = np.asarray(response.batch.observations)
        finally:
            node.destroy_node()
    np.testing.assert_array_equal(observations["first"], observations["again"])
    assert not np.array_equal(observations["first"], observations["other"])


@pytest.mark.parametrize("evaluate_envs", [1024, 0])
def test_an_evaluation_between_collects_keeps_their_episodes_on_its_own_copies(ros_env, evaluate_envs):
    Collect, Evaluate = ros.get_type("goid_interfaces/srv/Collect"), ros.get_type("goid_interfaces/srv/Evaluate")
    far = goals_to_cloud(np.array([[-5.0, -5.0]]))  # never reached in these few steps
    policy = np.frombuffer(point_mass_policy(), np.uint8)
    node = SimNode(parameter_overrides={"num_envs": 4, "nthread": 1, "horizon": 100, "pose_rate": 0.0,
                                        "evaluate_envs": evaluate_envs})
    try:
        separate = node.evaluate_env is not node.env
        assert separate == (evaluate_envs > 0)
        assert node.evaluate_env.num_envs == (evaluate_envs or 4)
        collect = Collect.Request(policy=policy, iteration=1, goals=far, num_samples=20, seed=1)
        assert node.on_collect(collect, Collect.Response()).ok
        evaluation = node.on_evaluate(Evaluate.Request(policy=policy, goals=far, rollouts_per_goal=6, seed=2),
                                      Evaluate.Response())
        assert evaluation.ok and list(evaluation.success) == [0.0]
        again = node.on_collect(collect, Collect.Response())
        first_row = np.asarray(again.batch.episode_steps)[:4]
        # Its own copies: the collect's episodes go on at step 5; on the collect copies they restart.
        assert first_row.tolist() == ([5] * 4 if separate else [0] * 4)
    finally:
        node.destroy_node()


def constant_push_policy(force_x: float = 1.0) -> np.ndarray:
    """An actor whose mean action is (force_x, 0) whatever it sees: straight along +x from the start."""
    actor = GaussianActor(6, 2, init_log_std=-5.0)
    with torch.no_grad():
        for parameter in actor.mean.parameters():
            parameter.zero_()
        actor.mean[-1].bias.copy_(torch.tensor([force_x, 0.0]))
    return np.frombuffer(actor_to_bytes(actor), np.uint8)


@pytest.mark.parametrize("evaluate_envs", [1024, 0])
def test_collects_time_out_at_the_horizon_and_evaluations_at_theirs(ros_env, evaluate_envs):
    """Full push along +x from the origin reaches (3, 0) (the corridor east of the start) in about 53 steps."""
    Collect, Evaluate = ros.get_type("goid_interfaces/srv/Collect"), ros.get_type("goid_interfaces/srv/Evaluate")
    policy = constant_push_policy()
    reachable = goals_to_cloud(np.array([[3.0, 0.0]]))
    outcomes, evaluation_steps = {}, {}
    for collect_horizon, evaluate_horizon in ((30, 80), (80, 30), (80, 0)):
        node = SimNode(parameter_overrides={"num_envs": 2, "nthread": 1, "horizon": collect_horizon,
                                            "evaluate_horizon": evaluate_horizon, "pose_rate": 0.0,
                                            "evaluate_envs": evaluate_envs, "deterministic_evaluation": True})
        published = []
        node.stats_pub.publish = published.append  # what /sim/stats would carry
        try:
            collect = node.on_collect(Collect.Request(policy=policy, iteration=1, goals=reachable, num_samples=120,
                                                      seed=1), Collect.Response())
            assert collect.ok, collect.error
            steps = np.asarray(collect.batch.episode_steps)
            truncated = np.asarray(collect.batch.truncated, dtype=bool)
            evaluation = node.on_evaluate(Evaluate.Request(policy=policy, goals=reachable, rollouts_per_goal=2,
                                                           seed=2), Evaluate.Response())
            assert evaluation.ok, evaluation.error
            outcomes[collect_horizon, evaluate_horizon] = (int(steps.max()), bool(truncated.any()),
                                                           list(np.asarray(evaluation.success)))
            served = [{kv.key: kv.value for kv in message.status[0].values} for message in published]
            assert [(row["request"], int(row["env_steps"])) for row in served][0] == ("collect", 120)
            evaluation_steps[collect_horizon, evaluate_horizon] = int(served[1]["env_steps"])
            assert int(served[1]["total/collect/env_steps"]) == 120
            # The collect copies keep their own horizon after an evaluation on them (evaluate_envs 0).
            assert all(shard.horizon == collect_horizon for shard in node.env.shards)
        finally:
            node.destroy_node()
    # Horizon 30: every collect episode times out at step 30; 80: the goal is reached (no time-out).
    assert outcomes[30, 80] == (29, True, [1.0])
    _steps, any_timeout, success = outcomes[80, 30]
    assert not any_timeout and success == [0.0]
    assert outcomes[80, 0][2] == [1.0]  # 0: the collect horizon
    # /sim/stats counts the steps evaluations took: two time-outs at 30, two arrivals in the same step count.
    assert evaluation_steps[80, 30] == 60
    arrival = evaluation_steps[30, 80]
    assert evaluation_steps[80, 0] == arrival and arrival % 2 == 0 and 30 < arrival // 2 < 80


def test_shard_processes_serve_the_samples_of_thread_shards(ros_env):
    """shard_processes: the collect copies and the evaluation copies in processes, the same answers as in threads."""
    Collect, Evaluate = ros.get_type("goid_interfaces/srv/Collect"), ros.get_type("goid_interfaces/srv/Evaluate")
    policy = constant_push_policy(0.5)
    goals = goals_to_cloud(np.array([[3.0, 0.0], [0.1, 0.1], [-3.0, 3.0]]))
    answers = []
    for processes in (False, True):
        node = SimNode(parameter_overrides={"num_envs": 6, "nthread": 2, "shards": 2, "horizon": 40,
                                            "evaluate_envs": 8, "evaluate_horizon": 20, "pose_rate": 0.0,
                                            "shard_processes": processes})
        try:
            assert node.env.processes == processes and node.evaluate_env.processes == processes
            collect = node.on_collect(Collect.Request(policy=policy, iteration=1, goals=goals, num_samples=240,
                                                      seed=3), Collect.Response())
            evaluation = node.on_evaluate(Evaluate.Request(policy=policy, goals=goals, rollouts_per_goal=4,
                                                           seed=4), Evaluate.Response())
            assert collect.ok and evaluation.ok, (collect.error, evaluation.error)
            answers.append((np.asarray(collect.batch.observations), np.asarray(collect.batch.rewards),
                            np.asarray(collect.outcomes.lengths), np.asarray(evaluation.success)))
            children = [shard.process for shard in node.env.shards[1:] + node.evaluate_env.shards[1:] if processes]
        finally:
            node.destroy_node()
        assert all(child.exitcode == 0 for child in children)  # destroying the node stops its shard processes
    for threads, processes in zip(*answers):
        np.testing.assert_array_equal(threads, processes)


@pytest.mark.parametrize("processes", [False, True])
def test_physics_timing_reports_the_cpu_seconds_inside_rollout(ros_env, processes):
    """physics_timing: /sim/stats' physics_seconds, each shard's rollout CPU (in processes too), within the request."""
    Collect, Evaluate = ros.get_type("goid_interfaces/srv/Collect"), ros.get_type("goid_interfaces/srv/Evaluate")
    policy = constant_push_policy(0.5)
    goals = goals_to_cloud(np.array([[3.0, 0.0], [-3.0, 3.0]]))
    for timing in (True, False):
        node = SimNode(parameter_overrides={"num_envs": 40, "nthread": 2, "shards": 2, "evaluate_envs": 40,
                                            "pose_rate": 0.0, "shard_processes": processes,
                                            "physics_timing": timing})
        published = []
        node.stats_pub.publish = published.append
        try:
            for _ in range(2):  # the second request's seconds are its own, not the totals
                assert node.on_collect(Collect.Request(policy=policy, iteration=1, goals=goals, num_samples=40 * 200,
                                                       seed=3), Collect.Response()).ok
            assert node.on_evaluate(Evaluate.Request(policy=policy, goals=goals, rollouts_per_goal=4, seed=4),
                                    Evaluate.Response()).ok
            shard_seconds = [shard.physics_seconds for shard in node.env.shards]
            children = [shard.process for shard in node.env.shards[1:] + node.evaluate_env.shards[1:] if processes]
        finally:
            node.destroy_node()
        assert all(child.exitcode == 0 for child in children)  # the timed shards' processes stop cleanly too
        served = [{kv.key: kv.value for kv in message.status[0].values} for message in published]
        if not timing:
            assert all("physics_seconds" not in row for row in served) and shard_seconds == [0.0, 0.0]
            continue
        physics = [float(row["physics_seconds"]) for row in served]
        # Both shards stepped (the process's seconds came back), and on 2 threads the two shards' CPU
        # inside rollout fits in twice the request's wall time but is most of it (no Python in it).
        assert all(seconds > 0 for seconds in shard_seconds)
        assert abs(sum(physics[:2]) - sum(shard_seconds)) < 1e-5
        for row, seconds in list(zip(served, physics))[1:]:  # the first may wait for a process to start
            assert 0.1 * float(row["seconds"]) < seconds < 2 * float(row["seconds"])
