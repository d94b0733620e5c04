"""The episode runner: goals from the given set, consistent experience, outcomes agree with rewards."""

import threading
import time

import numpy as np
import pytest
import torch

from goid_curriculum.common.numpy_actor import NumpyActor
from goid_curriculum.common.policy import GaussianActor
from goid_curriculum.common.tasks import make_task
from sim_node.batched_env import BatchedEnv, ShardedEnv
from sim_node.runner import collect, collect_shard, evaluate, shard_streams

# Every behaviour test runs on one BatchedEnv and on a ShardedEnv of three shards (what the node runs).
SHARDS = pytest.mark.parametrize("shards", [None, 3], ids=["batched", "3 shards"])


def point_mass_setup(num_envs=6, horizon=12, seed=0, shards=None, nthread=1):
    task = make_task("point_mass_multipath")
    if shards is None:
        env = BatchedEnv(task, num_envs, nthread=nthread, seed=seed, horizon=horizon)
    else:
        env = ShardedEnv(task, num_envs, nthread=nthread, seed=seed, horizon=horizon, shards=shards)
    torch.manual_seed(seed)
    actor = GaussianActor(task.obs_dim, task.act_dim)
    return task, env, actor


def goal_set(task):
    # Goals at the start (reached at once) and far away (never reached in 12 steps).
    return np.array([task.start, (3.25, 3.25), (-3.25, -3.25), (0.1, -0.1)])


@SHARDS
def test_experience_shapes_and_rows(shards):
    task, env, actor = point_mass_setup(shards=shards)
    experience, outcomes = collect(env, actor, goal_set(task), num_samples=100, seed=1)
    rows = 17 * 6  # ceil(100 / 6) steps of 6 copies
    assert (experience.num_steps, experience.num_envs) == (17, 6)
    assert (experience.obs_dim, experience.act_dim, experience.goal_dim) == (6, 2, 2)
    assert experience.observations.shape == (rows, 6) and experience.observations.dtype == np.float32
    assert experience.actions.shape == (rows, 2) and experience.log_probs.shape == (rows,)
    for name in ("rewards", "terminated", "truncated"):
        assert getattr(experience, name).shape == (rows,)
    assert experience.terminated.dtype == np.uint8 and experience.truncated.dtype == np.uint8
    assert experience.achieved_goals.shape == (rows, 2)
    assert experience.bootstrap_rows.dtype == np.uint32
    assert experience.bootstrap_observations.shape == (len(experience.bootstrap_rows), 6)
    assert outcomes.goals.shape == (len(outcomes.success), 2) and outcomes.lengths.dtype == np.uint32
    # Log-probs are those of the actor for the stored actions.
    expected = actor.log_prob(torch.from_numpy(experience.observations), torch.from_numpy(experience.actions))
    np.testing.assert_allclose(experience.log_probs, expected.detach().numpy(), rtol=1e-5, atol=1e-5)


@SHARDS
def test_goals_come_from_the_set_and_successes_agree_with_rewards(shards):
    task, env, actor = point_mass_setup(shards=shards)
    goals = goal_set(task)
    experience, outcomes = collect(env, actor, goals, num_samples=6 * 40, seed=2)
    obs_goals = experience.observations[:, -2:]
    in_set = (np.abs(obs_goals[:, None, :] - goals[None].astype(np.float32)) < 1e-6).all(-1).any(1)
    assert in_set.all()
    outcome_in_set = (np.abs(outcomes.goals[:, None, :] - goals[None]) < 1e-6).all(-1).any(1)
    assert outcome_in_set.all()
    # Reward 1 only on the terminating step of a success; every finished episode is one outcome.
    assert outcomes.success.sum() == experience.rewards.sum() > 0
    assert ((experience.rewards > 0) == (experience.terminated > 0)).all()  # no unhealthy point mass
    assert len(outcomes.success) == int(experience.terminated.sum() + experience.truncated.sum())
    # Failures here are truncations at the horizon: 12 steps.
    assert (outcomes.lengths[outcomes.success == 0] == 12).all()
    assert not (experience.terminated & experience.truncated).any()
    # Goals near the start are reached; the far corners are not.
    near = np.linalg.norm(outcomes.goals - np.asarray(task.start), axis=1) < 0.2
    assert outcomes.success[near].all() and not outcomes.success[~near].any()


@SHARDS
def test_rows_chain_within_episodes_and_bootstrap_rows(shards):
    task, env, actor = point_mass_setup(num_envs=5, horizon=9, shards=shards)
    experience, _ = collect(env, actor, goal_set(task), num_samples=5 * 25, seed=3)
    B, T = experience.num_envs, experience.num_steps
    done = (experience.terminated | experience.truncated).astype(bool)
    # Where an episode goes on, the next row of the copy starts where this one ended.
    for r in range(B * (T - 1)):
        if not done[r]:
            np.testing.assert_allclose(experience.observations[r + B, :2], experience.achieved_goals[r],
                                       atol=1e-6)
            np.testing.assert_array_equal(experience.observations[r + B, -2:],
                                          experience.observations[r, -2:])
    last_rows = np.arange(B * (T - 1), B * T)
    unfinished_last = last_rows[~experience.terminated[last_rows].astype(bool)]
    expected = np.union1d(np.flatnonzero(experience.truncated), unfinished_last)
    np.testing.assert_array_equal(experience.bootstrap_rows, expected)
    # The bootstrap observation is the state reached by that row, under that row's goal.
    np.testing.assert_allclose(experience.bootstrap_observations[:, :2],
                               experience.achieved_goals[experience.bootstrap_rows], atol=1e-6)
    np.testing.assert_array_equal(experience.bootstrap_observations[:, -2:],
                                  experience.observations[experience.bootstrap_rows, -2:])


@SHARDS
def test_collect_is_deterministic_and_can_continue_episodes(shards):
    task, env, actor = point_mass_setup(seed=4, shards=shards)
    first, first_out = collect(env, actor, goal_set(task), 60, seed=7)
    task, env2, actor2 = point_mass_setup(seed=4, shards=shards)
    again, again_out = collect(env2, actor2, goal_set(task), 60, seed=7)
    for a, b in zip(first + first_out, again + again_out):
        np.testing.assert_array_equal(a, b)
    # reset=False continues the copies' episodes: the clock keeps counting.
    steps_before = env.steps.copy()
    collect(env, actor, goal_set(task), 6, seed=8, reset=False)
    assert ((env.steps == steps_before + 1) | (env.steps == 0)).all()


@SHARDS
def test_evaluate_success_per_goal(shards):
    task, env, actor = point_mass_setup(num_envs=4, horizon=10, shards=shards)
    goals = np.array([task.start, (3.25, 3.25), (0.05, 0.05)])
    success = evaluate(env, actor, goals, rollouts_per_goal=3, seed=0)
    assert success.shape == (3,) and success.dtype == np.float32
    assert success.tolist() == [1.0, 0.0, 1.0]
    np.testing.assert_array_equal(success, evaluate(env, actor, goals, 3, seed=0, deterministic=True))


def test_each_once_first_serves_every_goal_before_any_twice_across_an_iterations_collects():
    task, env, actor = point_mass_setup(num_envs=4, horizon=2, seed=3)
    goals = np.array([(3.25, 3.25 - 0.5 * k) for k in range(10)])  # none reached in 2 steps
    # 4 copies x 4 steps: 8 episodes end here, 4 more start (the last 2 goals, then uniform draws).
    _, first = collect(env, actor, goals, 16, seed=1, goal_order="each_once_first")
    _, second = collect(env, actor, goals, 8, seed=2, reset=False, goal_order="each_once_first")
    served = np.concatenate([first.goal_indices, second.goal_indices])
    assert len(first.goal_indices) == 8 and len(served) == 12
    assert sorted(served[:10].tolist()) == list(range(10))
    # The default draws each episode's goal uniformly: the same seeds repeat goals among the first ten.
    task, env, actor = point_mass_setup(num_envs=4, horizon=2, seed=3)
    _, first = collect(env, actor, goals, 16, seed=1)
    _, second = collect(env, actor, goals, 8, seed=2, reset=False)
    assert len(set(np.concatenate([first.goal_indices, second.goal_indices])[:10].tolist())) < 10
    with pytest.raises(ValueError, match="goal_order must be one of uniform, each_once_first"):
        collect(env, actor, goals, 8, seed=0, goal_order="sorted")


def test_bad_arguments_raise():
    task, env, actor = point_mass_setup()
    with pytest.raises(ValueError, match="goals must be"):
        collect(env, actor, np.zeros((3, 3)), 10, seed=0)
    with pytest.raises(ValueError, match="num_samples"):
        collect(env, actor, goal_set(task), 0, seed=0)
    with pytest.raises(ValueError, match="rollouts_per_goal"):
        evaluate(env, actor, goal_set(task), 0, seed=0)


def test_sharded_collect_is_the_shards_own_collects_side_by_side():
    task, env, actor = point_mass_setup(num_envs=7, horizon=9, seed=5, shards=3)
    experience, outcomes = collect(env, actor, goal_set(task), num_samples=7 * 20, seed=11)
    widths = [shard.num_envs for shard in env.shards]
    assert widths == [2, 2, 3] and experience.num_envs == 7
    policy, offset = NumpyActor(actor), 0
    expected_bootstrap, expected_episodes = [], 0
    for index, width in enumerate(widths):
        alone = BatchedEnv(task, width, nthread=1, seed=[5, index], horizon=9)
        part, part_outcomes = collect_shard(alone, policy, goal_set(task), 20, *shard_streams(11, index),
                                            reset=True, on_step=None)
        columns = (np.arange(20)[:, None] * 7 + offset + np.arange(width)).reshape(-1)
        for name in ("observations", "actions", "log_probs", "rewards", "terminated", "truncated",
                     "achieved_goals"):
            np.testing.assert_array_equal(getattr(experience, name)[columns], getattr(part, name))
        expected_bootstrap.append(columns[part.bootstrap_rows])
        expected_episodes += len(part_outcomes.success)
        offset += width
    np.testing.assert_array_equal(experience.bootstrap_rows, np.sort(np.concatenate(expected_bootstrap)))
    assert len(outcomes.success) == expected_episodes


@pytest.mark.parametrize("shards", [2, 3])
def test_sharded_samples_do_not_depend_on_the_threads(shards):
    # nthread 1: the shards one after another; 2: two threads; 6: a pool of 2 or 3 threads per shard.
    results = []
    for nthread in (1, 2, 6):
        task, env, actor = point_mass_setup(num_envs=8, horizon=15, seed=6, shards=shards, nthread=nthread)
        assert env.workers == min(shards, nthread)
        experience, outcomes = collect(env, actor, goal_set(task), num_samples=8 * 30, seed=3)
        success = evaluate(env, actor, goal_set(task), rollouts_per_goal=5, seed=4)
        results.append((experience, outcomes, success))
        env.close()
    (a, a_out, a_success), *others = results
    for b, b_out, b_success in others:
        for x, y in zip(a + a_out, b + b_out):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(a_success, b_success)


class SlowPool:
    """A shard's rollout pool that also sleeps 2 ms per call and counts the calls running at once."""

    def __init__(self, pool, counts, count_lock):
        self.pool, self.counts, self.count_lock = pool, counts, count_lock

    def rollout(self, *args, **kwargs):
        with self.count_lock:
            self.counts["rollouts"] += 1
            self.counts["most rollouts"] = max(self.counts["most rollouts"], self.counts["rollouts"])
        time.sleep(0.002)
        self.pool.rollout(*args, **kwargs)
        with self.count_lock:
            self.counts["rollouts"] -= 1


def most_at_once(env, steps=15):
    """The most shard loops at the same moment in their Python (outside rollout), and in rollout, during one map."""
    counts = {"python": 0, "most python": 0, "rollouts": 0, "most rollouts": 0}
    count_lock = threading.Lock()
    pools = [shard.pool for shard in env.shards]
    for shard in env.shards:
        shard.pool = SlowPool(shard.pool, counts, count_lock)

    def work(index, shard):
        shard.reset(np.zeros((shard.num_envs, shard.task.goal_dim)))
        for _ in range(steps):
            with count_lock:
                counts["python"] += 1
                counts["most python"] = max(counts["most python"], counts["python"])
            time.sleep(0.001)  # releases the GIL, as numpy's matmul, tanh and random draws do
            with count_lock:
                counts["python"] -= 1
            shard.step(np.zeros((shard.num_envs, shard.task.act_dim)))

    env.map(work)
    for shard, pool in zip(env.shards, pools):
        shard.pool = pool
    return counts["most python"], counts["most rollouts"]


def test_shard_loops_take_turns_at_python_and_hand_the_turn_over_in_rollout():
    task = make_task("point_mass_multipath")
    env = ShardedEnv(task, 4, nthread=2, shards=2)
    assert env.python_turn is not None
    # Turns: never two loops' Python at once, while their rollouts overlap (and nothing deadlocks).
    assert most_at_once(env) == (1, 2)
    env.python_turn = None
    assert most_at_once(env)[0] == 2  # without them the other loop cuts in at every release of the GIL
    env.close()


def test_a_failing_shard_loop_gives_the_turn_back():
    task = make_task("point_mass_multipath")
    env = ShardedEnv(task, 4, nthread=2, shards=2)

    def fail_in_shard_one(index, shard):
        shard.reset(np.zeros((shard.num_envs, 2)))
        shard.step(np.zeros((shard.num_envs, 2)))
        if index == 1:
            raise ValueError("shard one fails")
        return index

    with pytest.raises(ValueError, match="shard one fails"):
        env.map(fail_in_shard_one)
    assert not env.python_turn.locked() and all(shard.python_turn is None for shard in env.shards)
    assert env.map(lambda index, shard: index) == [0, 1]
    env.shards[0].step(np.zeros((2, 2)))  # a shard stepped outside map takes no turn
    env.close()


def pushing_right_actor(task):
    """An actor whose mean is full force in +x whatever it sees (zero weights, last bias (1, 0))."""
    actor = GaussianActor(task.obs_dim, task.act_dim)
    with torch.no_grad():
        for parameter in actor.mean.parameters():
            parameter.zero_()
        actor.mean[-1].bias[0] = 1.0
    return actor


def test_a_wide_evaluation_steps_only_the_running_episodes():
    # Deterministic actions and no reset noise: every episode is a function of its goal, so a copy
    # that runs each episode alone gives the exact answer. Goals on the +x corridor are reached after
    # different numbers of steps, the others never, so episodes end at many times and copies leave.
    task = make_task("point_mass_multipath")
    actor = pushing_right_actor(task)
    goals = np.array([(0.5, 0.0), (1.5, 0.0), (2.5, 0.0), (4.5, 0.0), (-3.0, -3.0), (0.0, 3.0)])
    stepped = []

    def counting(env):
        step = env.step

        def counted(actions, count=None):
            stepped.append(env.num_envs if count is None else count)
            return step(actions, count)
        env.step = counted
        return env

    answers = []
    for num_envs in (1, 5, 40):
        stepped.clear()
        env = counting(BatchedEnv(task, num_envs, nthread=1, horizon=60))
        answers.append((evaluate(env, actor, goals, rollouts_per_goal=3, seed=1, deterministic=True),
                        sum(stepped)))
    (alone, alone_steps), *wide = answers
    np.testing.assert_array_equal(alone, [1.0, 1.0, 1.0, 0.0, 0.0, 0.0])  # 4.2 m takes 66 steps
    assert alone_steps < len(goals) * 3 * 60  # the reached goals end their episodes early
    for success, copy_steps in wide:
        np.testing.assert_array_equal(success, alone)
        assert copy_steps == alone_steps  # every copy-step belongs to a running episode


def test_sharded_evaluate_runs_every_queued_episode_once():
    # A goal at the start is reached at once, the far corner never: the rates are exact for any split.
    task, env, actor = point_mass_setup(num_envs=5, horizon=6, seed=7, shards=4)
    goals = np.array([task.start, (3.25, 3.25)] * 3)
    success = evaluate(env, actor, goals, rollouts_per_goal=7, seed=2)
    np.testing.assert_array_equal(success, [1.0, 0.0] * 3)
    with pytest.raises(ValueError, match="shards must be"):
        ShardedEnv(task, 4, shards=0)


@SHARDS
def test_outcomes_name_the_goal_row_each_episode_chased(shards):
    task, env, actor = point_mass_setup(shards=shards)
    goals = goal_set(task)
    seen = []
    for reset in (True, False, False):  # continued episodes keep their goal's row across calls
        _, outcomes = collect(env, actor, goals, num_samples=60, seed=3, reset=reset)
        assert outcomes.goal_indices.dtype == np.uint32 and outcomes.goal_indices.shape == outcomes.success.shape
        np.testing.assert_array_equal(goals[outcomes.goal_indices].astype(np.float32), outcomes.goals)
        seen.append(outcomes.goal_indices)
    assert set(np.concatenate(seen)) == {0, 1, 2, 3}  # every row drawn, each reported by its own index
