"""One copy of a task driven to goals a user gives, by a trained policy or a scripted controller.

Pure logic: no ROS. `policy_node.node` serves it as the ReachGoal action and steps it at real time.
A goal is checked first (`goal_problem`: its dimension, finite, inside the goal space, not in a
wall); `start` begins an episode toward it, from the task's start at rest (as the policy was trained)
or from where the agent is; each `step` is one control step, and the episode ends reached (within the
success radius), timed out (the horizon) or, for the ant, fallen over.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from goid_curriculum.common.numpy_actor import NumpyActor
from goid_curriculum.common.tasks import Task, format_goal
from sim_node.batched_env import BatchedEnv

Act = Callable[[np.ndarray], np.ndarray]  # observations (1, obs_dim) -> actions (1, act_dim)
# The scripted controller's gains: an action of 1 per metre off the goal, less 0.5 per m/s of speed.
STRAIGHT_GAIN, STRAIGHT_DAMPING = 1.0, 0.5
POINT_MASS_STATE_DIM = 4  # x, y, vx, vy


@dataclass(frozen=True)
class StepOutcome:
    """The episode after one control step."""

    steps: int
    distance: float  # from the agent to the goal, metres
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # w, x, y, z
    reached: bool
    ended: bool  # reached, timed out or unhealthy


def policy_act(actor: NumpyActor, sample: bool = False, seed: int = 0) -> Act:
    """The actor's mean action, or a sample of its Gaussian with `sample`."""
    rng = np.random.default_rng(seed)
    return lambda obs: actor.act(obs, rng, deterministic=not sample)[0]


def straight_act(task: Task) -> Act:
    """A controller that pushes the point mass straight at the goal, damped: no training, no walls considered.

    For checking a viewer's set-up and the node's plumbing; only point-mass tasks (state x, y, vx, vy).
    """
    if task.state_dim != POINT_MASS_STATE_DIM or task.act_dim != task.goal_dim:
        raise ValueError(f"the straight controller drives point masses; {task.name} is not one (choose a run's "
                         "policy)")

    def act(obs: np.ndarray) -> np.ndarray:
        position, velocity, goal = obs[:, 0:2], obs[:, 2:4], obs[:, POINT_MASS_STATE_DIM:]
        return np.clip(STRAIGHT_GAIN * (goal - position) - STRAIGHT_DAMPING * velocity, -1.0, 1.0)

    return act


class PolicyDriver:
    """One copy of `task` stepped by `act` toward one goal at a time."""

    def __init__(self, task: Task, act: Act, horizon: int = 0, seed: int = 0):
        self.task, self.act = task, act
        self.env = BatchedEnv(task, 1, nthread=0, seed=seed, horizon=horizon or task.horizon)
        self.horizon = self.env.horizon
        self.control_dt = task.frame_skip * float(self.env.model.opt.timestep)
        self.obs = self.env.reset(np.asarray([task.start], dtype=np.float64))
        self.goal: np.ndarray | None = None

    def goal_problem(self, goal: np.ndarray) -> str | None:
        """Why `goal` cannot be driven to (None if it can): its dimension, a NaN, outside the goal space, a wall."""
        goal = np.asarray(goal, dtype=np.float64).reshape(-1)
        task = self.task
        shown = format_goal(goal)
        if goal.size != task.goal_dim:
            return f"goal {shown} has {goal.size} values; {task.name} goals have {task.goal_dim}"
        if not np.all(np.isfinite(goal)):
            return f"goal {shown} is not finite"
        if not task.in_bounds(goal[None])[0]:
            bounds = " x ".join(f"[{low:g}, {high:g}]" for low, high in zip(task.goal_low, task.goal_high))
            return f"goal {shown} is outside {task.name}'s goal space {bounds}"
        if not task.is_feasible(goal[None])[0]:
            return f"goal {shown} is inside a wall of {task.name}; give a goal in a free cell"
        return None

    def start(self, goal: np.ndarray, from_start: bool = True) -> StepOutcome:
        """Begin an episode toward `goal` (checked by the caller with `goal_problem`); the state before any step."""
        self.goal = np.asarray(goal, dtype=np.float64).reshape(1, self.task.goal_dim)
        if from_start:
            self.obs = self.env.reset(self.goal)
        else:  # on from where the agent is, with its velocity
            self.env.goals[:] = self.goal
            self.env.steps[:] = 0
            self.obs = self.env.observations()
        return self.outcome(steps=0, reached=False, ended=False)

    def step(self) -> StepOutcome:
        """One control step toward the goal."""
        actions = np.asarray(self.act(self.obs), dtype=np.float64).reshape(1, self.task.act_dim)
        self.obs, rewards, terminated, truncated, _ = self.env.step(actions)
        reached = bool(rewards[0] > 0)
        return self.outcome(steps=int(self.env.steps[0]), reached=reached,
                            ended=bool(terminated[0] or truncated[0]))

    def outcome(self, steps: int, reached: bool, ended: bool) -> StepOutcome:
        position, orientation = self.env.agent_pose(0)
        achieved = np.asarray(position[:self.task.goal_dim])
        distance = float(np.linalg.norm(achieved - self.goal[0])) if self.goal is not None else float("nan")
        return StepOutcome(steps=steps, distance=distance, position=position, orientation=orientation,
                           reached=reached, ended=ended)

    def close(self) -> None:
        self.env.close()
