"""The policy a user plays (`goid play`, the policy node): a run's, from its bags, or an actor file.

A run directory (or one of its bags) logs every policy version on /learner/policy; the policy after
iteration i is the last version of i's updates, as `goid eval` reads it. An actor `.safetensors` file
(the bytes of /learner/policy, `goid_curriculum.common.policy.actor_to_bytes`) carries no task, so its
env must be given.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from goid_curriculum.bag.reader import BagError
from goid_curriculum.common.policy import PolicyFormatError, actor_architecture
from goid_curriculum.common.tasks import TASKS, make_task
from goid_curriculum.runs.evaluation import logged_policy_of, run_policies
from goid_curriculum.runs.run_dir import RUN_FILE

ACTOR_SUFFIX = ".safetensors"


@dataclass(frozen=True)
class PlayedPolicy:
    """Actor bytes with the task they drive and where they came from."""

    data: bytes
    env: str
    iteration: int | None  # None for an actor file
    version: int
    source: Path

    def describe(self) -> str:
        where = f"iteration {self.iteration} (policy version {self.version})" if self.iteration is not None else (
            f"policy version {self.version}")
        return f"{self.source}: {where} on {self.env}"


def load_played_policy(path: str | Path, iteration: int | None = None, env: str = "") -> PlayedPolicy:
    """The policy of a run directory, a bag or an actor file; ValueError naming the problem and what to do."""
    path = Path(path)
    if env and env not in TASKS:
        raise ValueError(f"env {env!r} is not a task; known: {', '.join(sorted(TASKS))}")
    if not path.exists():
        raise ValueError(f"run {str(path)!r} does not exist; give a run directory (bags/NAME), one of its bags "
                         f"or an actor {ACTOR_SUFFIX} file")
    if path.is_file() and path.suffix == ACTOR_SUFFIX:
        if iteration is not None:
            raise ValueError(f"{path} is one policy; an iteration applies to a run directory or a bag")
        if not env:
            raise ValueError(f"{path} does not say which task it drives; give env (one of {', '.join(sorted(TASKS))})")
        data = path.read_bytes()
        played = PlayedPolicy(data=data, env=env, iteration=None, version=policy_version(data, path), source=path)
    else:
        env = env or run_file_env(path)
        try:
            policies, env = run_policies(path, env or None)
        except BagError as error:
            raise ValueError(f"{path} is not a run directory or a bag: {error}") from None
        chosen, version = logged_policy_of(path, policies, iteration)
        played = PlayedPolicy(data=policies[version], env=env, iteration=chosen, version=version, source=path)
    check_fits_task(played)
    return played


def run_file_env(path: Path) -> str:
    """The env a run directory's run.json names ('' without one)."""
    run_file = path / RUN_FILE
    if not run_file.is_file():
        return ""
    try:
        return str(json.loads(run_file.read_text()).get("env", ""))
    except (OSError, ValueError):
        return ""


def policy_version(data: bytes, path: Path) -> int:
    try:
        return actor_architecture(data)[3]
    except PolicyFormatError as error:
        raise ValueError(f"{path} is not an actor file: {error}") from None


def check_fits_task(played: PlayedPolicy) -> None:
    """ValueError unless the actor's observation and action sizes are its task's."""
    try:
        obs_dim, act_dim, _, _ = actor_architecture(played.data)
    except PolicyFormatError as error:
        raise ValueError(f"{played.source}: {error}") from None
    task = make_task(played.env)
    if (obs_dim, act_dim) != (task.obs_dim, task.act_dim):
        raise ValueError(f"{played.source}'s policy takes {obs_dim} observations and gives {act_dim} actions; "
                         f"{task.name} has {task.obs_dim} and {task.act_dim}: give the env it was trained on")
