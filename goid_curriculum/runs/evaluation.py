"""`goid eval`: coverage of a policy that a bag logged on /learner/policy."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from goid_curriculum.bag.reader import open_bag
from goid_curriculum.common.policy import actor_from_bytes, actor_metadata
from goid_curriculum.common.tasks import logged_task_name
from goid_curriculum.runs.run_data import CURRICULUM_STATS_TOPIC, POLICY_TOPIC, bag_paths, diagnostic_values


@dataclass(frozen=True)
class EvalResult:
    """The coverage of one logged policy."""

    env: str
    iteration: int
    version: int
    coverage: float
    grid_size: int
    figure: Path | None


def logged_policies(path: Path) -> tuple[dict[int, bytes], str]:
    """Every policy version in a run's bags (version -> safetensors bytes), and the env they ran."""
    policies: dict[int, bytes] = {}
    env = ""
    for bag_path in bag_paths(path):
        with open_bag(bag_path) as bag:
            topics = [t for t in (POLICY_TOPIC, CURRICULUM_STATS_TOPIC) if t in bag.topics]
            for item in bag.messages(topics):
                if item.topic == POLICY_TOPIC:
                    data = np.asarray(item.message.data, dtype=np.uint8).tobytes()
                    policies[int(actor_metadata(data)["version"])] = data
                elif not env and item.message.status:
                    values = diagnostic_values(item.message)
                    env = logged_task_name(values["hardware_id"], values.get("env_revision"))
    return policies, env


def updates_per_iteration(path: Path) -> int:
    """K of the run (run.json), the paper's 5 for a bare bag."""
    run_file = Path(path) / "run.json"
    if run_file.is_file():
        return int(json.loads(run_file.read_text()).get("updates_per_iteration", 5))
    return 5


def logged_policy_of(path: Path, policies: dict[int, bytes], iteration: int | None) -> tuple[int, int]:
    """(iteration, policy version) of the policy after `iteration` (None: the last); ValueError if not logged."""
    per_iteration = updates_per_iteration(path)
    last_iteration = max(policies) // per_iteration
    if iteration is None:
        iteration = last_iteration
    if not 0 <= iteration <= last_iteration:
        raise ValueError(f"--iteration {iteration} is not logged; {path} has iterations 0..{last_iteration}")
    return iteration, max(v for v in policies if v <= iteration * per_iteration)


def run_policies(path: Path, env: str | None) -> tuple[dict[int, bytes], str]:
    """The run's logged policies and its env (given or logged); ValueError when either is missing."""
    policies, logged_env = logged_policies(path)
    if not policies:
        raise ValueError(f"{path} has no {POLICY_TOPIC} messages; record the learner's topics")
    env = env or logged_env
    if not env:
        raise ValueError(f"{path} does not say which env it ran; pass --env")
    return policies, env


def grid_success(env: str, policy: bytes, rollouts: int, seed: int, num_envs: int = 256,
                 horizon: int | None = None, deterministic: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(coverage grid, success per goal) of one policy on the env's 0.5 m grid, `rollouts` episodes per goal.

    `horizon` overrides the task's episode length; `deterministic` acts with the policy's mean.
    """
    from goid_curriculum.common.tasks import make_task
    from sim_node.batched_env import ShardedEnv
    from sim_node.runner import evaluate

    actor, _ = actor_from_bytes(policy)
    task = make_task(env)
    grid = task.coverage_grid(0.5)
    batched = ShardedEnv(task, num_envs=min(num_envs, len(grid) * rollouts), seed=seed, horizon=horizon)
    try:
        return grid, evaluate(batched, actor, grid, rollouts, seed, deterministic=deterministic)
    finally:
        batched.close()


def success_maps(path: str | Path, iterations: list[int], out: str | Path, rollouts: int = 3, seed: int = 0,
                 env: str | None = None) -> Path:
    """The logged policies' success per goal over the maze at `iterations`, one panel each (a PNG)."""
    from goid_curriculum.runs.plots import arena_for_env, success_map_figure

    path = Path(path)
    policies, env = run_policies(path, env)
    maps = []
    for wanted in iterations:
        iteration, version = logged_policy_of(path, policies, wanted)
        grid, success = grid_success(env, policies[version], rollouts, seed)
        maps.append((iteration, grid, success))
    return success_map_figure(arena_for_env(env), maps, out,
                              title=f"{env}: the logged policies' success per goal ({path.name})")


def evaluate_logged_policy(path: str | Path, iteration: int | None = None, rollouts: int = 3, seed: int = 0,
                           env: str | None = None, figure: str | Path | None = None,
                           num_envs: int = 256) -> EvalResult:
    """Coverage (mean success over the env's 0.5 m grid) of the policy after `iteration`."""
    from goid_curriculum.common.tasks import make_task

    path = Path(path)
    policies, env = run_policies(path, env)
    iteration, version = logged_policy_of(path, policies, iteration)
    task = make_task(env)
    grid, success = grid_success(env, policies[version], rollouts, seed, num_envs)
    drawn = None
    if figure is not None:
        from goid_curriculum.runs.plots import EvolutionPanel, arena_for_env, goal_evolution_figure

        empty = np.zeros((0, task.goal_dim))
        drawn = goal_evolution_figure(arena_for_env(env), [EvolutionPanel(iteration, grid, success, empty,
                                                                          np.zeros(0, dtype=int))],
                                      figure, title=f"{env}: policy of iteration {iteration}")
    return EvalResult(env=env, iteration=iteration, version=version, coverage=float(np.mean(success)),
                      grid_size=len(grid), figure=drawn)

