"""Coverage: the policy's mean success over a grid of goals covering the feasible goal region.

The paper measures "the proportion of the maze area reachable by the agent": a grid at 0.5 m spacing
over the feasible goals, M rollouts per goal (default 3), averaged. The grid and the feasibility test
belong to the environment; `grid_over_bounds` and `feasible_grid` are helpers for any dimension.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def coverage(success_per_grid_goal: np.ndarray) -> float:
    """Mean success over the grid goals, each in [0, 1]."""
    success = np.asarray(success_per_grid_goal, dtype=np.float64)
    if success.ndim != 1 or success.size == 0:
        raise ValueError(f"need a non-empty (G,) success array, got shape {success.shape}")
    if not np.all(np.isfinite(success)) or np.any((success < 0) | (success > 1)):
        raise ValueError("grid success values must be finite and in [0, 1]")
    return float(success.mean())


def grid_over_bounds(low: np.ndarray, high: np.ndarray, spacing: float = 0.5) -> np.ndarray:
    """Cell centres (G, D) of a regular grid of `spacing` over the box [low, high], row-major."""
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    if spacing <= 0 or low.shape != high.shape or low.ndim != 1 or np.any(low >= high):
        raise ValueError("need spacing > 0 and bounds low < high of equal length")
    axes = [np.arange(lo + spacing / 2, hi, spacing) for lo, hi in zip(low, high)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=1)


def feasible_grid(grid: np.ndarray, is_feasible: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """The grid goals the environment's feasibility test accepts."""
    grid = np.asarray(grid, dtype=np.float64)
    return grid[np.asarray(is_feasible(grid), dtype=bool)]


def evaluate_coverage(
    grid: np.ndarray, success_of: Callable[[np.ndarray], np.ndarray]
) -> tuple[np.ndarray, float]:
    """Success per grid goal (from `success_of`, e.g. M rollouts each) and their mean, the coverage."""
    grid = np.asarray(grid, dtype=np.float64)
    if grid.ndim != 2 or len(grid) == 0:
        raise ValueError(f"need a non-empty (G, D) grid, got shape {grid.shape}")
    success = np.asarray(success_of(grid), dtype=np.float64)
    if success.shape != (len(grid),):
        raise ValueError(f"success_of returned shape {success.shape}, expected ({len(grid)},)")
    return success, coverage(success)
