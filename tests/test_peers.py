"""bench/peers.py's Gymnasium env steps the task's model exactly as the sim's BatchedEnv does."""

from __future__ import annotations

import numpy as np
import pytest
from e2e_helpers import load_script

from sim_node.batched_env import BatchedEnv

pytest.importorskip("gymnasium")


@pytest.mark.parametrize("env_name", ["point_mass_multipath", "point_nd3"])
def test_the_peers_env_follows_the_batched_env_step_for_step(env_name):
    peers = load_script("bench/peers.py", "peers")
    goal_env = peers.make_goal_env_class()(env_name)
    obs, _ = goal_env.reset(seed=0)
    batched = BatchedEnv(goal_env.task, 1, nthread=1, seed=0)
    expected = batched.reset(goal_env.goal[None])
    np.testing.assert_array_equal(obs, expected[0])
    if env_name == "point_mass_multipath":
        # Fast enough to tunnel into a wall cell within a step, so that the wall undo runs too.
        goal_env.data.qvel[:2] = batched.state[0, batched.qvel_slice][:2] = (30.0, 30.0)
    rng = np.random.default_rng(1)
    undone = 0
    for step in range(goal_env.task.horizon):
        # Large random actions, so the point mass hits walls (the undo) and the N-dim one its box (the clip).
        action = rng.uniform(-2.0, 2.0, goal_env.task.act_dim).astype(np.float32) if step % 100 < 50 else \
            np.full(goal_env.task.act_dim, 1.0 if step % 200 < 100 else -1.0, dtype=np.float32)
        before = goal_env.data.qpos[:2].copy()
        obs, gained, terminated, truncated, _ = goal_env.step(action)
        b_obs, b_reward, b_terminated, b_truncated, _ = batched.step(action[None])
        undone += bool(np.array_equal(goal_env.data.qpos[:2], before))
        np.testing.assert_allclose(obs, b_obs[0], atol=1e-6, err_msg=f"step {step}")
        assert (gained, terminated, truncated) == (b_reward[0], b_terminated[0], b_truncated[0])
        if terminated or truncated:
            break
    batched.close()
    assert truncated or terminated
    if env_name == "point_mass_multipath":
        assert undone > 0  # the wall undo was exercised
