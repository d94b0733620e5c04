"""The episode runner: acts with the shared actor on a whole `BatchedEnv` and records experience.

`collect` gathers a time-major batch for the learner (interfaces/msg/ExperienceBatch.msg field for
field) and the outcomes of the episodes that finished (EpisodeOutcomes.msg); `evaluate` runs a fixed
number of episodes per goal and returns each goal's success rate. Each episode of a collect draws its
goal from the goal set given (`GOAL_ORDERS`: uniformly, or each goal once before any repeats);
finished copies restart at once with a new goal. On a ShardedEnv
each shard runs the same loop with its own random streams, side by side on the env's threads, and
the pieces are joined (samples depend on the request's seed and the number of shards).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from goid_curriculum.common.experience import ExperienceBatch, Outcomes
from goid_curriculum.common.numpy_actor import NumpyActor
from sim_node.batched_env import BatchedEnv, ShardedEnv

if TYPE_CHECKING:  # torch stays out of the shard processes, which import this module for its jobs
    from goid_curriculum.common.policy import GaussianActor

# How a collect's episodes pick their goals: "uniform" draws each uniformly from the set (with replacement);
# "each_once_first" is the anchor code's UniformListStateGenerator(with_replacement=False): a shard serves
# every goal once in random order, across the collects of one iteration, then draws uniformly.
GOAL_ORDERS = ("uniform", "each_once_first")


class RolloutsAborted(RuntimeError):
    """`should_stop()` said so (the node is shutting down) during a collect or an evaluation."""


def stop_if_asked(should_stop: Callable[[], bool] | None) -> None:
    """RolloutsAborted if `should_stop()` is true: every shard's loop asks before each step."""
    if should_stop is not None and should_stop():
        raise RolloutsAborted("aborted: the node is shutting down")


def check_goals(env: BatchedEnv | ShardedEnv, goals: np.ndarray) -> np.ndarray:
    """Goals as a (G, goal_dim) float64 array; raises ValueError for an empty or misshapen set."""
    goals = np.asarray(goals, dtype=np.float64)
    if goals.ndim != 2 or goals.shape[1] != env.task.goal_dim or len(goals) == 0:
        raise ValueError(f"goals must be a non-empty (G, {env.task.goal_dim}) array, got shape {goals.shape}")
    return goals


def shard_streams(seed: int, shard: int) -> tuple[np.random.Generator, np.random.Generator]:
    """A shard's goal/queue stream and its policy-noise stream for a request's seed."""
    return np.random.default_rng([int(seed), 0, shard]), np.random.default_rng([int(seed), 1, shard])


def collect(env: BatchedEnv | ShardedEnv, actor: GaussianActor, goals: np.ndarray, num_samples: int, seed: int,
            reset: bool = True, on_step: Callable[[BatchedEnv], None] | None = None,
            should_stop: Callable[[], bool] | None = None,
            goal_order: str = "uniform") -> tuple[ExperienceBatch, Outcomes]:
    """Act with `actor` on all copies for ceil(num_samples / num_envs) steps.

    With reset=True (or a never-reset env) every copy starts a new episode first; with reset=False the
    copies' current episodes go on (their goals came from an earlier call). `on_step(shard)` runs after
    every step of the first shard (which holds copy 0), before its finished copies restart (the node
    publishes the watched env's pose there). `should_stop()`, asked before every step, ends the call
    with RolloutsAborted (a node shutting down). `goal_order` is one of GOAL_ORDERS. Returns the
    experience, rows time-major over all copies, and the outcomes of the episodes that finished
    during this call.
    """
    goals = check_goals(env, goals)
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    if goal_order not in GOAL_ORDERS:
        raise ValueError(f"goal_order must be one of {', '.join(GOAL_ORDERS)}, got {goal_order!r}")
    num_steps = math.ceil(num_samples / env.num_envs)
    kwargs = dict(policy=NumpyActor(actor), goals=goals, num_steps=num_steps, seed=seed, reset=reset,
                  goal_order=goal_order)
    parts = env.run(collect_job, kwargs, on_step=on_step, should_stop=should_stop)
    return parts[0] if len(parts) == 1 else merge_shards(parts)


def collect_job(index: int, shard: BatchedEnv, policy: NumpyActor, goals: np.ndarray, num_steps: int, seed: int,
                reset: bool, goal_order: str, on_step: Callable[[BatchedEnv], None] | None,
                should_stop: Callable[[], bool] | None) -> tuple[ExperienceBatch, Outcomes]:
    """Shard `index`'s part of `collect`, with its own streams of the request's seed.

    A module-level function, so that a shard in a process of its own runs it too.
    """
    goal_rng, action_rng = shard_streams(seed, index)
    return collect_shard(shard, policy, goals, num_steps, goal_rng, action_rng, reset, on_step, should_stop,
                         goal_order)


def collect_shard(env: BatchedEnv, policy: NumpyActor, goals: np.ndarray, num_steps: int,
                  rng: np.random.Generator, action_rng: np.random.Generator, reset: bool,
                  on_step: Callable[[BatchedEnv], None] | None,
                  should_stop: Callable[[], bool] | None = None,
                  goal_order: str = "uniform") -> tuple[ExperienceBatch, Outcomes]:
    """`collect` on one BatchedEnv for num_steps steps, goals drawn from `rng`, actions from `action_rng`."""
    task, num_envs = env.task, env.num_envs
    rows = num_steps * num_envs
    observations = np.empty((rows, task.obs_dim), dtype=np.float32)
    actions = np.empty((rows, task.act_dim), dtype=np.float32)
    log_probs = np.empty(rows, dtype=np.float32)
    rewards = np.empty(rows, dtype=np.float32)
    terminated = np.empty(rows, dtype=np.uint8)
    truncated = np.empty(rows, dtype=np.uint8)
    achieved_goals = np.empty((rows, task.goal_dim), dtype=np.float32)
    episode_steps = np.empty(rows, dtype=np.uint32)
    bootstrap_rows: list[np.ndarray] = []
    bootstrap_observations: list[np.ndarray] = []
    outcome_goals: list[np.ndarray] = []
    outcome_success: list[np.ndarray] = []
    outcome_lengths: list[np.ndarray] = []
    outcome_indices: list[np.ndarray] = []

    if reset or not env.was_reset:
        # env.goal_index: the row of `goals` each copy's episode chases (kept for continued episodes).
        if goal_order == "each_once_first":
            env.goal_queue = rng.permutation(len(goals))
        env.goal_index = draw_goal_indices(env, rng, len(goals), num_envs, goal_order)
        obs = env.reset(goals[env.goal_index])
    else:
        obs = env.observations()  # the copies' running episodes go on
    for t in range(num_steps):
        rows_t = slice(t * num_envs, (t + 1) * num_envs)
        observations[rows_t] = obs
        episode_steps[rows_t] = env.steps
        actions[rows_t], log_probs[rows_t] = policy.act(obs, action_rng)
        stop_if_asked(should_stop)
        next_obs, reward, term, trunc, achieved = env.step(actions[rows_t])
        rewards[rows_t] = reward
        terminated[rows_t] = term
        truncated[rows_t] = trunc
        achieved_goals[rows_t] = achieved
        if on_step is not None:
            on_step(env)

        # The successor of a truncated step, or of any unfinished one at the batch's end.
        bootstrap = ~term if t == num_steps - 1 else trunc
        if bootstrap.any():
            bootstrap_rows.append(t * num_envs + np.flatnonzero(bootstrap))
            bootstrap_observations.append(next_obs[bootstrap])
        done = term | trunc
        if done.any():
            outcome_goals.append(env.goals[done].astype(np.float32))
            outcome_success.append((reward[done] > 0).astype(np.uint8))
            outcome_lengths.append(env.steps[done].astype(np.uint32))
            outcome_indices.append(env.goal_index[done].astype(np.uint32))
            env.goal_index[done] = draw_goal_indices(env, rng, len(goals), int(done.sum()), goal_order)
            obs = env.reset(goals[env.goal_index[done]], mask=done)
        else:
            obs = next_obs

    experience = ExperienceBatch(
        num_steps=num_steps, num_envs=num_envs, obs_dim=task.obs_dim, act_dim=task.act_dim,
        goal_dim=task.goal_dim, observations=observations, actions=actions, log_probs=log_probs,
        rewards=rewards, terminated=terminated, truncated=truncated, achieved_goals=achieved_goals,
        bootstrap_rows=concat(bootstrap_rows, (0,), np.uint32),
        bootstrap_observations=concat(bootstrap_observations, (0, task.obs_dim), np.float32),
        episode_steps=episode_steps,
    )
    outcomes = Outcomes(
        goal_dim=task.goal_dim,
        goals=concat(outcome_goals, (0, task.goal_dim), np.float32),
        success=concat(outcome_success, (0,), np.uint8),
        lengths=concat(outcome_lengths, (0,), np.uint32),
        goal_indices=concat(outcome_indices, (0,), np.uint32),
    )
    return experience, outcomes


def draw_goal_indices(env: BatchedEnv, rng: np.random.Generator, num_goals: int, count: int,
                      goal_order: str) -> np.ndarray:
    """Rows of the goal set for `count` new episodes: uniform, or the rest of the env's queue first."""
    if goal_order == "uniform":
        return rng.integers(num_goals, size=count)
    taken, env.goal_queue = env.goal_queue[:count], env.goal_queue[count:]
    if len(taken) < count:
        taken = np.concatenate([taken, rng.integers(num_goals, size=count - len(taken))])
    return taken


def merge_shards(parts: list[tuple[ExperienceBatch, Outcomes]]) -> tuple[ExperienceBatch, Outcomes]:
    """The shards' experience as one time-major batch (shard 0's copies first in each step), outcomes joined."""
    experiences = [experience for experience, _ in parts]
    first, num_steps = experiences[0], experiences[0].num_steps
    widths = [experience.num_envs for experience in experiences]
    num_envs = sum(widths)

    def interleave(name: str) -> np.ndarray:
        pieces = [getattr(e, name).reshape(num_steps, e.num_envs, -1) for e in experiences]
        return np.concatenate(pieces, axis=1).reshape(num_steps * num_envs, *getattr(first, name).shape[1:])

    # Row t * width + b of a shard becomes row t * num_envs + offset + b of the whole batch.
    offsets = np.cumsum([0] + widths[:-1])
    rows = np.concatenate([(e.bootstrap_rows // e.num_envs) * num_envs + offset + e.bootstrap_rows % e.num_envs
                           for e, offset in zip(experiences, offsets)])
    order = np.argsort(rows, kind="stable")
    experience = first._replace(
        num_envs=num_envs,
        **{name: interleave(name) for name in ("observations", "actions", "log_probs", "rewards", "terminated",
                                                "truncated", "achieved_goals", "episode_steps")},
        bootstrap_rows=rows[order].astype(np.uint32),
        bootstrap_observations=np.concatenate([e.bootstrap_observations for e in experiences])[order],
    )
    outcomes = [outcome for _, outcome in parts]
    joined = outcomes[0]._replace(**{name: np.concatenate([getattr(o, name) for o in outcomes])
                                     for name in ("goals", "success", "lengths", "goal_indices")})
    return experience, joined


def evaluate(env: BatchedEnv | ShardedEnv, actor: GaussianActor, goals: np.ndarray, rollouts_per_goal: int,
             seed: int, deterministic: bool = False, on_step: Callable[[BatchedEnv], None] | None = None,
             should_stop: Callable[[], bool] | None = None) -> np.ndarray:
    """Mean success per goal, (G,) float32, over rollouts_per_goal fresh episodes each.

    The G * rollouts_per_goal episodes are shuffled into one queue, dealt round-robin to the shards;
    within a shard a copy that finishes takes the next queued episode, and copies left without one
    stop stepping (`evaluate_queue`). The policy samples its actions unless
    deterministic=True (then it acts with its mean). `on_step(shard)` and `should_stop()` work as in
    `collect`.
    """
    goals = check_goals(env, goals)
    if rollouts_per_goal < 1:
        raise ValueError(f"rollouts_per_goal must be >= 1, got {rollouts_per_goal}")
    # Episode e is conditioned on goal episode_goal[e]; shuffled so no goal waits for the tail.
    episode_goal = np.random.default_rng(seed).permutation(np.repeat(np.arange(len(goals)), rollouts_per_goal))
    kwargs = dict(policy=NumpyActor(actor), goals=goals, episode_goal=episode_goal, num_shards=len(env.shards),
                  seed=seed, deterministic=deterministic)
    successes = np.sum(env.run(evaluate_job, kwargs, on_step=on_step, should_stop=should_stop), axis=0)
    return (successes / rollouts_per_goal).astype(np.float32)


def evaluate_job(index: int, shard: BatchedEnv, policy: NumpyActor, goals: np.ndarray, episode_goal: np.ndarray,
                 num_shards: int, seed: int, deterministic: bool, on_step: Callable[[BatchedEnv], None] | None,
                 should_stop: Callable[[], bool] | None) -> np.ndarray:
    """Shard `index`'s part of `evaluate`: every num_shards-th queued episode, from the index-th on."""
    _, action_rng = shard_streams(seed, index)
    return evaluate_queue(shard, policy, goals, episode_goal[index::num_shards], action_rng, deterministic,
                          on_step, should_stop)


def evaluate_queue(env: BatchedEnv, policy: NumpyActor, goals: np.ndarray, episode_goal: np.ndarray,
                   action_rng: np.random.Generator, deterministic: bool,
                   on_step: Callable[[BatchedEnv], None] | None,
                   should_stop: Callable[[], bool] | None = None) -> np.ndarray:
    """Successes per goal, (G,) int64, of the queued episodes (episode e chases goals[episode_goal[e]]).

    The running episodes occupy the first `active` copies and only those step: a copy whose episode
    ends takes the next queued one, and once the queue is empty the copies that finish leave the
    batch (`BatchedEnv.keep`), so a wide env runs its last, longest episodes at the cost of their own
    copies alone.
    """
    successes = np.zeros(len(goals), dtype=np.int64)
    active = min(env.num_envs, len(episode_goal))
    if active == 0:
        return successes
    episode_of_env = np.arange(active)  # the episode copy b runs, b < active
    next_episode = active
    starting = np.zeros(env.num_envs, dtype=bool)
    starting[:active] = True
    obs = env.reset(goals[episode_goal[episode_of_env]], mask=starting)[:active]
    while active:
        action, _ = policy.act(obs, action_rng, deterministic=deterministic)
        stop_if_asked(should_stop)
        obs, reward, term, trunc, _ = env.step(action, count=active)
        if on_step is not None:
            on_step(env)
        done = term | trunc
        if not done.any():
            continue
        np.add.at(successes, episode_goal[episode_of_env[done]], (reward[done] > 0).astype(np.int64))
        # The copies that finished take the next queued episodes, in order; the rest leave the batch.
        finished = np.flatnonzero(done)
        refilled = finished[:len(episode_goal) - next_episode]
        if len(refilled):
            episode_of_env[refilled] = np.arange(next_episode, next_episode + len(refilled))
            next_episode += len(refilled)
            starting[:] = False
            starting[refilled] = True
            env.reset(goals[episode_goal[episode_of_env[refilled]]], mask=starting)
        if len(refilled) < len(finished):
            running = np.ones(active, dtype=bool)
            running[finished[len(refilled):]] = False
            kept = np.flatnonzero(running)
            env.keep(kept)
            episode_of_env = episode_of_env[kept]
            active = len(kept)
        obs = env.observations(active)
    return successes


def concat(parts: list[np.ndarray], empty_shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """Concatenate per-step pieces, or an empty array of the right shape when there are none."""
    if not parts:
        return np.zeros(empty_shape, dtype=dtype)
    return np.concatenate(parts).astype(dtype, copy=False)
