"""Shards in processes of their own: the same samples as thread shards, errors and stops crossing back."""

import os
import signal

import numpy as np
import pytest
import torch

from goid_curriculum.common.policy import GaussianActor
from goid_curriculum.common.tasks import make_task
from sim_node.batched_env import ShardedEnv
from sim_node.runner import RolloutsAborted, collect, evaluate


def goal_set(task):
    # Goals at the start (reached at once) and far away (never reached in a few steps).
    return np.array([task.start, (3.25, 3.25), (-3.25, -3.25), (0.1, -0.1)])


def envs_and_actor(num_envs, shards, horizon=12, seed=3):
    task = make_task("point_mass_multipath")
    threads = ShardedEnv(task, num_envs, nthread=2, seed=seed, horizon=horizon, shards=shards)
    processes = ShardedEnv(task, num_envs, nthread=2, seed=seed, horizon=horizon, shards=shards, processes=True)
    torch.manual_seed(seed)
    return task, threads, processes, GaussianActor(task.obs_dim, task.act_dim)


def failing_job(index, shard, on_step, should_stop, fail_in):
    """A job whose shard `fail_in` raises."""
    if index == fail_in:
        raise ValueError(f"shard {index} fails")
    return index


@pytest.mark.parametrize("shards", [2, 3])
def test_process_shards_give_the_thread_shards_samples(shards):
    task, threads, processes, actor = envs_and_actor(num_envs=7, shards=shards)
    assert processes.processes and len(processes.shards) == shards
    for reset, seed in ((True, 5), (False, 6)):  # reset=False: the copies' episodes go on in each process
        a, a_out = collect(threads, actor, goal_set(task), 7 * 20, seed=seed, reset=reset)
        b, b_out = collect(processes, actor, goal_set(task), 7 * 20, seed=seed, reset=reset)
        for x, y in zip(a + a_out, b + b_out):
            np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(evaluate(threads, actor, goal_set(task), 5, seed=4),
                                  evaluate(processes, actor, goal_set(task), 5, seed=4))
    assert (processes.env_steps, processes.step_calls) == (threads.env_steps, threads.step_calls)
    threads.close()
    processes.close()


def test_a_process_shard_takes_the_horizon_it_is_given():
    task, threads, processes, actor = envs_and_actor(num_envs=6, shards=2, horizon=12)
    threads.close()
    for shard in processes.shards:
        shard.horizon = 4
    _, outcomes = collect(processes, actor, np.array([(3.25, 3.25)]), 6 * 10, seed=1)
    assert len(outcomes.lengths) == 6 * 2 and outcomes.lengths.max() == 4  # every copy, both shards
    processes.close()


def test_a_process_shards_error_is_raised_and_the_env_serves_on():
    task, threads, processes, actor = envs_and_actor(num_envs=6, shards=3)
    threads.close()
    with pytest.raises(ValueError, match="shard 2 fails"):
        processes.run(failing_job, {"fail_in": 2})
    with pytest.raises(ValueError, match="shard 0 fails"):
        processes.run(failing_job, {"fail_in": 0})
    assert processes.run(failing_job, {"fail_in": -1}) == [0, 1, 2]
    with pytest.raises(TypeError, match="ShardedEnv.run"):
        processes.map(lambda index, shard: index)
    experience, _ = collect(processes, actor, goal_set(task), 60, seed=2)
    assert experience.num_envs == 6
    processes.close()


def test_should_stop_ends_every_process_shard_and_the_next_request_runs():
    task, threads, processes, actor = envs_and_actor(num_envs=4, shards=2, horizon=400)
    threads.close()
    asked = []

    def stop_soon():
        asked.append(True)
        return len(asked) > 5

    with pytest.raises(RolloutsAborted):
        collect(processes, actor, goal_set(task), 4 * 100_000, seed=0, should_stop=stop_soon)
    experience, _ = collect(processes, actor, goal_set(task), 4 * 3, seed=0)
    assert experience.num_steps == 3
    processes.close()


def test_process_shards_ignore_ctrl_c_and_stop_when_closed():
    task, threads, processes, actor = envs_and_actor(num_envs=4, shards=2)
    threads.close()
    child = processes.shards[1].process
    os.kill(child.pid, signal.SIGINT)  # the node's process handles Ctrl-C and closes its shards
    experience, _ = collect(processes, actor, goal_set(task), 4 * 3, seed=0)
    assert experience.num_envs == 4 and child.is_alive()
    processes.close()
    assert not child.is_alive() and child.exitcode == 0


def test_process_shards_closed_before_their_first_job_exit_cleanly():
    task = make_task("point_mass_multipath")
    env = ShardedEnv(task, 6, nthread=2, shards=3, processes=True)  # the processes are still starting
    children = [shard.process for shard in env.shards[1:]]
    env.close()
    assert all(child.exitcode == 0 for child in children)


def test_a_shard_process_runs_without_torch():
    # torch's import is most of a child's start-up (1.5 s of 2); the sims only need numpy and MuJoCo.
    from shard_jobs import loaded_modules

    env = ShardedEnv(make_task("point_mass_multipath"), 4, nthread=2, seed=0, horizon=5, shards=2, processes=True)
    try:
        _, in_child = env.run(loaded_modules, {})
    finally:
        env.close()
    assert "mujoco" in in_child and "torch" not in in_child
