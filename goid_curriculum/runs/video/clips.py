"""What a clip shows and where it comes from: its goal, the logged policy of an iteration, one episode.

- `policy_of_iteration`: the policy a run's bags logged on `/learner/policy` for an outer iteration
  (version iteration * updates_per_iteration, as `goid eval` counts them);
- `labelled_goals`: goals of that iteration's labeling (`/curriculum/labels`) with the given labels;
- `run_episode`: one episode in one `BatchedEnv` copy, the qpos after reset and after every control step;
- `frame_indices`: which recorded states become frames (every k-th: real time at the video's fps).

Errors a user can fix are `VideoError`, whose message is one line naming the bad value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from goid_curriculum.curriculum.labels import LABEL_EASY, LABEL_GOID, LABEL_HARD

# --goals names -> label codes of /curriculum/labels (goid_curriculum.curriculum.labels).
LABEL_CODES = {"easy": LABEL_EASY, "goid": LABEL_GOID, "hard": LABEL_HARD}
GIVEN = "given"  # the label of a --goal goal


class VideoError(ValueError):
    """A value `goid video` cannot use; the message is one line naming it."""


@dataclass(frozen=True)
class ClipGoal:
    """A goal of one clip: where, which label it had at the iteration, and its training success estimate."""

    goal: tuple[float, float]
    label: str  # easy / goid / hard, or GIVEN for --goal
    success: float = float("nan")
    feasible: bool = True  # False: inside a wall cell or out of the goal bounds (the labeling has such goals)

    def describe(self) -> str:
        """e.g. 'goid goal (1.00, -3.50)', with ' in a wall' for an infeasible one."""
        where = f"goal ({self.goal[0]:.2f}, {self.goal[1]:.2f}){'' if self.feasible else ' in a wall'}"
        return where if self.label == GIVEN else f"{self.label} {where}"


@dataclass(frozen=True)
class LoggedPolicy:
    """The policy of one outer iteration, as logged on /learner/policy."""

    actor: object  # NumpyActor
    version: int
    iteration: int
    env: str


@dataclass
class Episode:
    """One episode: qpos after reset and after every control step, and how it ended."""

    goal: ClipGoal
    qpos: np.ndarray  # (steps + 1, nq)
    reached: bool
    unhealthy: bool  # ended by the ant's torso leaving its healthy height range
    control_dt: float  # seconds of simulated time per control step

    @property
    def steps(self) -> int:
        """Control steps taken."""
        return len(self.qpos) - 1

    @property
    def positions(self) -> np.ndarray:
        """(steps + 1, 2) agent x, y (the point, or the ant torso's centre)."""
        return self.qpos[:, :2]

    def outcome(self) -> str:
        """e.g. 'reached at step 57' or 'not reached in 400 steps (2.31 m away)'."""
        if self.reached:
            return f"reached at step {self.steps}"
        distance = float(np.linalg.norm(self.positions[-1] - np.asarray(self.goal.goal)))
        if self.unhealthy:
            return f"not reached: fell over at step {self.steps} ({distance:.2f} m away)"
        return f"not reached in {self.steps} steps ({distance:.2f} m away)"


# -- reading the run -----------------------------------------------------------------------------

def parse_goal(text: str) -> tuple[float, float]:
    """'x,y' -> (x, y); VideoError naming the text otherwise."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = (float(p) for p in parts)
    except ValueError:
        raise VideoError(f"--goal {text!r} is not two numbers x,y (e.g. --goal 1.5,-2)") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise VideoError(f"--goal {text!r} is not finite")
    return x, y


def parse_labels(text: str) -> list[str]:
    """'easy,goid,hard' -> the names in order, each once; VideoError naming an unknown one."""
    names = []
    for part in text.split(","):
        name = part.strip().lower()
        if name not in LABEL_CODES:
            raise VideoError(f"--goals: unknown label {part.strip()!r}; choose from {', '.join(LABEL_CODES)}")
        if name not in names:
            names.append(name)
    return names


def iteration_ranges(iterations: Sequence[int]) -> str:
    """[0, 1, 2, 5, 7, 8] -> '0..2, 5, 7..8'."""
    values = sorted(set(int(i) for i in iterations))
    runs: list[list[int]] = []
    for value in values:
        if runs and value == runs[-1][1] + 1:
            runs[-1][1] = value
        else:
            runs.append([value, value])
    return ", ".join(str(a) if a == b else f"{a}..{b}" for a, b in runs) or "none"


def policy_of_iteration(path: str | Path, iteration: int, env: str | None = None) -> LoggedPolicy:
    """The policy the learner logged after `iteration` outer iterations (version iteration * K)."""
    from goid_curriculum.common.numpy_actor import NumpyActor
    from goid_curriculum.common.policy import PolicyFormatError, actor_from_bytes
    from goid_curriculum.runs.evaluation import logged_policies, updates_per_iteration
    from goid_curriculum.runs.run_data import POLICY_TOPIC

    path = Path(path)
    policies, logged_env = logged_policies(path)
    if not policies:
        raise VideoError(f"{path} has no {POLICY_TOPIC} messages (no policy was logged); "
                         f"give a run whose bag recorded the learner's topics")
    per_iteration = updates_per_iteration(path)
    iterations = {v // per_iteration: v for v in policies if v % per_iteration == 0}
    if iteration not in iterations:
        raise VideoError(f"--iteration {iteration} has no logged policy; {path} has policies of iterations "
                         f"{iteration_ranges(iterations)}")
    env = env or logged_env
    if not env:
        raise VideoError(f"{path} does not say which env it ran; pass --env")
    version = iterations[iteration]
    try:
        actor, _ = actor_from_bytes(policies[version])
    except PolicyFormatError as error:
        raise VideoError(f"policy version {version} of {path} does not load: {error}") from None
    return LoggedPolicy(actor=NumpyActor(actor), version=version, iteration=iteration, env=env)


def labelled_goals(path: str | Path, iteration: int, labels: Sequence[str], clips: int = 1,
                   seed: int = 0, task=None) -> tuple[list[ClipGoal], list[str]]:
    """Up to `clips` goals per label of the iteration's /curriculum/labels, and the labels it has none of.

    Goals are drawn without replacement with `seed`; with `task`, each says whether it is feasible.
    VideoError when the iteration has no labeling or none of the labels has a goal.
    """
    from goid_curriculum.runs.run_data import LABELS_TOPIC, load_run

    run = load_run(path)
    if iteration not in run.labels:
        raise VideoError(f"iteration {iteration} has no {LABELS_TOPIC} in {path}; labelled iterations: "
                         f"{iteration_ranges(run.labels)}")
    goals, success, codes = run.labels[iteration]
    feasible = task.is_feasible(goals) if task is not None else np.ones(len(goals), dtype=bool)
    rng = np.random.default_rng(seed)
    chosen: list[ClipGoal] = []
    missing: list[str] = []
    for name in labels:
        rows = np.flatnonzero(codes == LABEL_CODES[name])
        if not len(rows):
            missing.append(name)
            continue
        for row in rng.choice(rows, size=min(clips, len(rows)), replace=False):
            chosen.append(ClipGoal(goal=(float(goals[row, 0]), float(goals[row, 1])), label=name,
                                   success=float(success[row]), feasible=bool(feasible[row])))
    if not chosen:
        counts = {n: int(np.sum(codes == c)) for n, c in LABEL_CODES.items()}
        raise VideoError(f"--goals {','.join(labels)}: iteration {iteration} has no goals of "
                         f"{'that label' if len(labels) == 1 else 'those labels'} (it has "
                         + ", ".join(f"{n} {c}" for n, c in counts.items()) + ")")
    return chosen, missing


# -- the episode ---------------------------------------------------------------------------------

def run_episode(task, actor, goal: ClipGoal, seed: int = 0, sample: bool = False) -> Episode:
    """Run `actor` (mean actions, or sampled with `sample`) in one copy of `task` until its episode ends."""
    from sim_node.batched_env import BatchedEnv

    env = BatchedEnv(task, 1, nthread=1, seed=seed)
    try:
        rng = np.random.default_rng(seed)
        obs = env.reset(np.asarray(goal.goal, dtype=np.float64)[None])
        qpos = [env.qpos[0].copy()]
        while True:
            actions, _ = actor.act(obs, rng, deterministic=not sample)
            obs, rewards, terminated, truncated, _ = env.step(actions)
            qpos.append(env.qpos[0].copy())
            if terminated[0] or truncated[0]:
                break
        reached = bool(rewards[0] > 0)
        control_dt = float(env.model.opt.timestep) * task.frame_skip
    finally:
        env.close()
    return Episode(goal=goal, qpos=np.asarray(qpos), reached=reached,
                   unhealthy=bool(terminated[0]) and not reached, control_dt=control_dt)


def frame_stride(control_dt: float, fps: float) -> int:
    """Control steps per frame so the video plays in real time at `fps` (at least 1)."""
    return max(1, round(1.0 / (fps * control_dt)))


def frame_indices(steps: int, stride: int) -> np.ndarray:
    """States 0, k, 2k, ... of an episode of `steps` control steps, its last state always included."""
    indices = np.arange(0, steps + 1, stride)
    if indices[-1] != steps:
        indices = np.append(indices, steps)
    return indices


def caption_lines(env: str, iteration: int, episode: Episode) -> tuple[str, str]:
    """The two caption lines of a clip: what it shows, and how it ended."""
    goal = episode.goal
    first = f"iteration {iteration} · {goal.describe()}"
    if math.isfinite(goal.success):
        first += f" · training success {goal.success:.2f}"
    return first, f"{episode.outcome()} · {env}"
