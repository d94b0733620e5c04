"""Which coverage goals of the anchor's point-mass maze can be reached within the horizon, and how fast?

Hand-written controllers (no learning) drive one copy of `point_mass_multipath` per coverage goal
(272), and the step each goal is first reached is recorded:

- `corner` follows the spiral corridor's centre line cell by cell and stops before each corner so it
  can turn: far from time-optimal, a floor on what is reachable;
- `racing` (the default) drives each axis bang-bang with a braking law (the point's two motors push
  along x and y independently, ±2 N on 0.419 kg): along the corridor it brakes to stop at the far
  (outer) edge of the next corner cell, and across it it waits at the corridor's edge on the side of
  the turn, moving on the new axis as soon as it is inside the corner cell. Its reach times are close
  to the fastest the maze allows.

With the racing line's times t(g), a policy k times slower reaches goal g at k t(g): the table of the
fraction reached within the horizon against k says how fast a policy must be for a given coverage.
`--run RUN` measures k per corridor cell for a run's logged policy (its mean action, the last or
`--iteration` outer iteration): the median over the cell's goals of its reach time over the racing
line's, so a run's cap is measured, not guessed.

    .venv/bin/python bench/reachability.py [--controller racing|corner] [--horizon 400] [--json FILE]
    .venv/bin/python bench/reachability.py --run bags/NAME [--iteration 200] [--horizon 400]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from goid_curriculum.common.tasks import make_task
from sim_node.batched_env import BatchedEnv

# The corridor's cell centres from the start (the origin) to the far corner (4, 4), in order.
CORRIDOR = np.array([(0, 0), (2, 0), (4, 0), (4, -2), (4, -4), (2, -4), (0, -4), (-2, -4), (-4, -4),
                     (-4, -2), (-4, 0), (-4, 2), (-4, 4), (-2, 4), (0, 4), (2, 4), (4, 4)], dtype=float)


def cell_index(points: np.ndarray) -> np.ndarray:
    """(N,) index into CORRIDOR of the cell each point lies in (nearest centre)."""
    return np.argmin(np.linalg.norm(points[:, None, :] - CORRIDOR[None], axis=2), axis=1)


def corner_after(index: np.ndarray, last: np.ndarray) -> np.ndarray:
    """(N,) the first cell after `index` where the corridor turns, or `last` (the goal's cell) if sooner."""
    turns = [i for i in range(1, len(CORRIDOR) - 1)
             if not np.allclose(CORRIDOR[i] - CORRIDOR[i - 1], CORRIDOR[i + 1] - CORRIDOR[i])]
    turns.append(len(CORRIDOR) - 1)
    after = np.array([next(t for t in turns if t > i) if i < len(CORRIDOR) - 1 else i for i in index])
    return np.minimum(after, last)


def control(position: np.ndarray, velocity: np.ndarray, goals: np.ndarray, goal_cells: np.ndarray,
            accel: float, gain: float) -> np.ndarray:
    """(N, 2) actions in [-1, 1]: a velocity command along the corridor, braking before turns."""
    here = np.minimum(cell_index(position), goal_cells)
    at_goal_cell = here >= goal_cells
    following = np.minimum(here + 1, len(CORRIDOR) - 1)
    direction = CORRIDOR[following] - CORRIDOR[here]
    direction /= np.linalg.norm(direction, axis=1, keepdims=True) + 1e-9
    turn = corner_after(here, goal_cells)
    target = np.where(at_goal_cell[:, None], goals, CORRIDOR[turn])
    distance = np.linalg.norm(target - position, axis=1)
    speed = np.sqrt(2 * accel * distance)  # fast enough to brake to rest at the turn
    heading = np.where(at_goal_cell[:, None], (target - position) / (distance[:, None] + 1e-9), direction)
    # Stay on the corridor's centre line (the goal's cell: head straight for the goal).
    across = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
    offset = np.sum((CORRIDOR[here] - position) * across, axis=1)
    wanted = heading * speed[:, None] + np.where(at_goal_cell[:, None], 0.0, 2.0 * offset[:, None] * across)
    return np.clip(gain * (wanted - velocity), -1.0, 1.0)


POINT_ACCEL = 2.0 / 0.419  # m/s^2 per axis at full push: gear-2 motors on the 0.419 kg point
MARGIN = 0.25  # m kept from a wall when stopping or waiting at an edge


def braking(position: np.ndarray, velocity: np.ndarray, target: np.ndarray, accel: float) -> np.ndarray:
    """Bang-bang action of one axis toward `target`: full push until the braking curve v = sqrt(2 a d)."""
    distance = target - position
    wanted = np.sign(distance) * np.sqrt(2.0 * accel * np.abs(distance))
    return np.clip(50.0 * (wanted - velocity), -1.0, 1.0)


def racing_control(position: np.ndarray, velocity: np.ndarray, goals: np.ndarray, goal_cells: np.ndarray,
                   accel: float, pass_through: bool) -> np.ndarray:
    """(N, 2) actions: each axis braking toward its own target along the corridor's racing line.

    Along the corridor the target is the outer edge of the next turn's cell; across it, the
    corridor's edge on the side of the turn. On the goal's straight, `pass_through` keeps the along
    target (the goal is passed at speed, and come back to if passed off its line) with the goal's
    coordinate across; otherwise both axes brake onto the goal.
    """
    if not pass_through:
        return stopping_control(position, velocity, goals, goal_cells, accel)
    last = np.full(len(goals), len(CORRIDOR) - 1)
    here = np.minimum(cell_index(position), goal_cells)
    turn_cell = corner_after(here, last)
    along = np.minimum(here + 1, len(CORRIDOR) - 1)
    step = CORRIDOR[along] - CORRIDOR[here]
    axis = np.where(here >= len(CORRIDOR) - 1, 0, np.argmax(np.abs(step), axis=1))
    rows = np.arange(len(goals))
    sign = np.where(here >= len(CORRIDOR) - 1, 0.0, np.sign(step[rows, axis]))
    other = 1 - axis
    goal_ahead = goal_cells <= turn_cell
    targets = np.empty_like(goals)
    outer = CORRIDOR[turn_cell, axis] + sign * (1.0 - MARGIN)
    passed = sign * (position[rows, axis] - goals[rows, axis]) > 0
    targets[rows, axis] = np.where(goal_ahead & (passed | (sign == 0)), goals[rows, axis], outer)
    turn = np.sign(CORRIDOR[np.minimum(turn_cell + 1, len(CORRIDOR) - 1), other] - CORRIDOR[turn_cell, other])
    edge = CORRIDOR[here, other] + turn * (1.0 - MARGIN)
    targets[rows, other] = np.where(goal_ahead, goals[rows, other], edge)
    return np.stack([braking(position[:, i], velocity[:, i], targets[:, i], accel) for i in range(2)], axis=1)


def stopping_control(position: np.ndarray, velocity: np.ndarray, goals: np.ndarray, goal_cells: np.ndarray,
                     accel: float) -> np.ndarray:
    """The racing line that brakes onto the goal once the goal's cell is the next to stop in."""
    here = np.minimum(cell_index(position), goal_cells)
    corner = corner_after(here, goal_cells)
    along = np.minimum(here + 1, len(CORRIDOR) - 1)
    step = CORRIDOR[along] - CORRIDOR[here]
    axis = np.argmax(np.abs(step), axis=1)
    rows = np.arange(len(goals))
    sign = np.sign(step[rows, axis])
    targets = goals.copy()
    before = corner < goal_cells
    targets[rows, axis] = np.where(before, CORRIDOR[corner, axis] + sign * (1.0 - MARGIN), goals[rows, axis])
    other = 1 - axis
    turn = np.sign(CORRIDOR[np.minimum(corner + 1, len(CORRIDOR) - 1), other] - CORRIDOR[corner, other])
    targets[rows, other] = np.where(before, CORRIDOR[here, other] + turn * (1.0 - MARGIN), goals[rows, other])
    done = here >= goal_cells
    targets[done] = goals[done]
    return np.stack([braking(position[:, i], velocity[:, i], targets[:, i], accel) for i in range(2)], axis=1)


def reach_times(horizon: int, accel: float, gain: float = 1.0, controller: str = "corner",
                goals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Coverage goals (or `goals`) and the step each is first reached (horizon + 1: not reached)."""
    task = make_task("point_mass_multipath")
    goals = task.coverage_grid() if goals is None else np.asarray(goals, dtype=np.float64)
    env = BatchedEnv(task, len(goals), nthread=1, horizon=horizon)
    env.reset(goals)
    goal_cells = cell_index(goals)
    reached = np.full(len(goals), horizon + 1)
    for step in range(1, horizon + 1):
        position, velocity = env.qpos[:, :2], env.qvel[:, :2]
        if controller in ("racing", "racing_pass"):
            actions = racing_control(position, velocity, goals, goal_cells, accel, controller == "racing_pass")
        else:
            actions = control(position, velocity, goals, goal_cells, accel, gain)
        _, reward, _, _, _ = env.step(actions)
        newly = (reward > 0) & (reached > horizon)
        reached[newly] = step
        if np.all(reached <= horizon):
            break
    env.close()
    return goals, reached


def racing_line_times(horizon: int, goals: np.ndarray) -> np.ndarray:
    """Per goal the faster of the racing line's two ways to take its last straight (stop on it, or pass it)."""
    _, stopping = reach_times(horizon, POINT_ACCEL * 0.95, controller="racing", goals=goals)
    _, passing = reach_times(horizon, POINT_ACCEL * 0.95, controller="racing_pass", goals=goals)
    return np.minimum(stopping, passing)


SLOWDOWNS = (1.0, 1.05, 1.1, 1.2, 1.3, 1.5, 2.0)


def slowdown_table(reached: np.ndarray, horizon: int) -> dict[float, float]:
    """Fraction of goals a policy k times slower than `reached` gets within `horizon`, per k."""
    return {k: float(np.mean(k * reached <= horizon)) for k in SLOWDOWNS}


def policy_reach_times(run: Path, iteration: int | None, horizon: int, goals: np.ndarray) -> tuple[np.ndarray, int]:
    """The step a run's logged policy (mean action) first reaches each goal, and the iteration it is of."""
    from goid_curriculum.runs.evaluation import logged_policies, updates_per_iteration
    from goid_curriculum.runs.video import policy_of_iteration

    if iteration is None:
        policies, _env = logged_policies(run)
        iteration = max(policies) // updates_per_iteration(run)
    policy = policy_of_iteration(run, iteration, env="point_mass_multipath")
    task = make_task("point_mass_multipath")
    env = BatchedEnv(task, len(goals), nthread=1, horizon=horizon)
    obs = env.reset(goals)
    rng = np.random.default_rng(0)
    reached = np.full(len(goals), horizon + 1)
    for step in range(1, horizon + 1):
        actions, _ = policy.actor.act(obs, rng, deterministic=True)
        obs, reward, _, _, _ = env.step(actions)
        newly = (reward > 0) & (reached > horizon)
        reached[newly] = step
    env.close()
    return reached, iteration


def speed_ratio_per_cell(policy: np.ndarray, racing: np.ndarray, goals: np.ndarray, horizon: int) -> list[dict]:
    """Per corridor cell: the median of policy / racing-line reach time over the goals the policy reaches."""
    rows = []
    cells = cell_index(goals)
    for cell in range(len(CORRIDOR)):
        mine = cells == cell
        if not mine.any():
            continue
        reached = mine & (policy <= horizon)
        ratio = float(np.median(policy[reached] / racing[reached])) if reached.any() else float("nan")
        rows.append({"cell": cell, "centre": CORRIDOR[cell].tolist(), "goals": int(mine.sum()),
                     "reached": float(np.mean(policy[mine] <= horizon)), "k": ratio,
                     "racing_slowest": int(racing[mine].max())})
    return rows


def main() -> None:
    """Reach times of a controller (or a run's policy against the racing line), per cell and as a k-table."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--horizon", type=int, default=400)
    parser.add_argument("--controller", choices=("racing", "corner"), default="racing")
    parser.add_argument("--run", type=Path, help="a run directory or bag: k per corridor cell of its policy")
    parser.add_argument("--iteration", type=int, help="the run's outer iteration (default: its last policy)")
    parser.add_argument("--goals", type=int, default=0, help="only every n-th coverage goal (a quick check)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    goals = make_task("point_mass_multipath").coverage_grid()
    if args.goals:
        goals = goals[:: max(1, len(goals) // args.goals)]
    # The racing line gets time to reach every goal, so each has a finite time to compare with.
    if args.run is not None or args.controller == "racing":
        racing = racing_line_times(max(args.horizon, 1000), goals)
    if args.run is not None:
        policy, iteration = policy_reach_times(args.run, args.iteration, args.horizon, goals)
        rows = speed_ratio_per_cell(policy, racing, goals, args.horizon)
        print(f"{args.run}, iteration {iteration}: {np.mean(policy <= args.horizon):.3f} of {len(goals)} goals "
              f"reached within {args.horizon} steps (mean action); k = its reach time / the racing line's")
        for row in rows:
            k = f"{row['k']:.2f}" if np.isfinite(row["k"]) else "-"
            print(f"  cell {row['cell']:2d} {tuple(int(c) for c in row['centre'])}: {row['reached']:.2f} reached, "
                  f"k {k}")
        if args.json:
            args.json.write_text(json.dumps({"run": str(args.run), "iteration": iteration, "horizon": args.horizon,
                                             "cells": rows}, indent=1) + "\n")
        return
    if args.controller == "racing":
        reached = racing
        print(f"racing line: {np.mean(reached <= args.horizon):.3f} of the {len(goals)} coverage goals within "
              f"{args.horizon} steps, all within {reached.max()}")
        best = {"controller": "racing", "fraction": float(np.mean(reached <= args.horizon))}
    else:
        best = None
        for accel in (2.0, 3.0, 4.0):
            for gain in (1.0, 2.0, 4.0):
                _, candidate = reach_times(args.horizon, accel, gain, goals=goals)
                fraction = float(np.mean(candidate <= args.horizon))
                print(f"controller accel {accel:.1f} m/s^2, gain {gain:.1f}: {fraction:.3f} of the "
                      f"{len(goals)} coverage goals reached within {args.horizon} steps", flush=True)
                if best is None or fraction > best["fraction"]:
                    best = {"controller": "corner", "fraction": fraction, "accel": accel, "gain": gain,
                            "reached": candidate}
        reached = best.pop("reached")
    ok = reached[reached <= args.horizon]
    print(f"steps to reach: median {np.median(ok):.0f}, 90th percentile {np.percentile(ok, 90):.0f}, "
          f"max {ok.max()}")
    table = slowdown_table(reached, args.horizon)
    print("a policy k times slower reaches at most: " + ", ".join(f"k {k:g}: {v:.3f}" for k, v in table.items()))
    for cell in range(len(CORRIDOR)):
        steps = reached[cell_index(goals) == cell]
        if len(steps):
            slowest = steps.max() if steps.max() <= args.horizon else "not reached"
            print(f"  cell {cell:2d} {tuple(int(c) for c in CORRIDOR[cell])}: {np.mean(steps <= args.horizon):.2f} "
                  f"reached, slowest {slowest}")
    if args.json:
        args.json.write_text(json.dumps({"horizon": args.horizon, **best, "slowdown": table,
                                         "reached_step": reached.tolist(), "goals": goals.tolist()}, indent=1) + "\n")


if __name__ == "__main__":
    main()
