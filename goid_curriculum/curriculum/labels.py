"""Goal labels (easy / GOID / hard) from success estimates, and success estimates from episodes.

Episodes name the served goal they chased by its index in the iteration's goal set (the sims report
it); success is a count per index. `goal_indices_of` finds the index of a goal given by coordinates.

The intervals follow Florensa et al. (2018) as docs/design.md §4 states them: p < success_min is hard (the
goals the curriculum discards), p > success_max is easy, and the closed interval in between is a
goal of intermediate difficulty (GOID). A goal without episodes is unlabeled, never guessed.
"""

from __future__ import annotations

import numpy as np

LABEL_UNLABELED = -1
LABEL_EASY = 0
LABEL_GOID = 1
LABEL_HARD = 2
LABEL_NAMES = {LABEL_UNLABELED: "unlabeled", LABEL_EASY: "easy", LABEL_GOID: "goid", LABEL_HARD: "hard"}

SOURCE_EASY = 0
SOURCE_GOID = 1
SOURCE_BOOTSTRAP = 2
SOURCE_NAMES = {SOURCE_EASY: "easy", SOURCE_GOID: "goid", SOURCE_BOOTSTRAP: "bootstrap"}

# Goals travel as float32 (PointCloud2 fields); a reported goal matches a served one within this.
DEFAULT_MATCH_TOLERANCE = 1e-4


def label_goals(success: np.ndarray, success_min: float = 0.1, success_max: float = 0.9) -> np.ndarray:
    """Label codes (N,) int8 for success estimates (N,); NaN (no episodes) gives LABEL_UNLABELED.

    p < success_min -> hard, p > success_max -> easy, success_min <= p <= success_max -> GOID.
    """
    if not 0.0 <= success_min <= success_max <= 1.0:
        raise ValueError(f"need 0 <= success_min <= success_max <= 1, got {success_min}, {success_max}")
    success = np.asarray(success, dtype=np.float64)
    if success.ndim != 1:
        raise ValueError(f"success must be 1-D (N,), got shape {success.shape}")
    known = ~np.isnan(success)
    if np.any((success[known] < 0.0) | (success[known] > 1.0)):
        raise ValueError("success estimates must lie in [0, 1] (or be NaN for unknown)")
    labels = np.full(success.shape, LABEL_UNLABELED, dtype=np.int8)
    labels[known & (success < success_min)] = LABEL_HARD
    labels[known & (success > success_max)] = LABEL_EASY
    labels[known & (success >= success_min) & (success <= success_max)] = LABEL_GOID
    return labels


def match_episodes(
    goals_served: np.ndarray, episode_goals: np.ndarray, tolerance: float = DEFAULT_MATCH_TOLERANCE
) -> np.ndarray:
    """Boolean (N, E) matrix: episode e was conditioned on served goal n (max-norm within tolerance).

    Exact duplicates among the served goals (the easy buffer is sampled with replacement) all match
    the same episodes, so they share one estimate.
    """
    goals_served, episode_goals = _checked_pair(goals_served, episode_goals)
    matched = np.ones((len(goals_served), len(episode_goals)), dtype=bool)
    # One component at a time keeps the temporaries (N, E) instead of (N, E, D).
    for d in range(goals_served.shape[1]):
        matched &= np.abs(goals_served[:, d, None] - episode_goals[None, :, d]) <= tolerance
    return matched


def unmatched_episodes(
    goals_served: np.ndarray, episode_goals: np.ndarray, tolerance: float = DEFAULT_MATCH_TOLERANCE
) -> np.ndarray:
    """Boolean (E,): episodes whose goal matches no served goal (neither in float32 nor within tolerance)."""
    goals_served, episode_goals = _checked_pair(goals_served, episode_goals)
    _, episode_ids, exact = _float32_ids(goals_served, episode_goals)
    unmatched = ~exact
    if np.any(unmatched):
        unmatched[unmatched] = ~match_episodes(goals_served, episode_goals[unmatched], tolerance).any(axis=0)
    return unmatched


def goal_indices_of(
    goals_served: np.ndarray, episode_goals: np.ndarray, tolerance: float = DEFAULT_MATCH_TOLERANCE
) -> np.ndarray:
    """Index (E,) int64 of the served goal each episode's goal is, -1 for none (for reports without indices).

    Equal in float32 (the precision goals travel in) first, else the first served goal within
    `tolerance` (max-norm).
    """
    goals_served, episode_goals = _checked_pair(goals_served, episode_goals)
    served_ids, episode_ids, exact = _float32_ids(goals_served, episode_goals)
    first_of_id = np.full(len(goals_served) + len(episode_goals), -1, dtype=np.int64)
    first_of_id[served_ids[::-1]] = np.arange(len(goals_served))[::-1]  # the lowest index wins
    indices = np.where(exact, first_of_id[episode_ids], -1)
    if not np.all(exact):
        near = match_episodes(goals_served, episode_goals[~exact], tolerance)
        indices[~exact] = np.where(near.any(axis=0), near.argmax(axis=0), -1)
    return indices


def success_per_goal(goals_served: np.ndarray, goal_indices: np.ndarray, episode_success: np.ndarray) -> np.ndarray:
    """Mean success (N,) of the episodes of each served goal (a count per index); NaN where there were none.

    Served goals equal in float32 (the easy buffer is sampled with replacement) pool their episodes,
    so duplicates share one estimate.
    """
    goals_served = np.asarray(goals_served, dtype=np.float64)
    goal_indices = np.asarray(goal_indices, dtype=np.int64)
    episode_success = np.asarray(episode_success, dtype=np.float64)
    if episode_success.shape != goal_indices.shape or goal_indices.ndim != 1:
        raise ValueError(f"goal_indices {goal_indices.shape} and episode_success {episode_success.shape} must be "
                         "two (E,) arrays")
    if goal_indices.size and (goal_indices.min() < 0 or goal_indices.max() >= len(goals_served)):
        raise ValueError(f"goal indices must lie in [0, {len(goals_served)})")
    served_ids, _, _ = _float32_ids(goals_served, goals_served[:0])
    groups = served_ids[goal_indices]
    counts = np.bincount(groups, minlength=len(goals_served)).astype(np.float64)[served_ids]
    totals = np.bincount(groups, weights=episode_success, minlength=len(goals_served)).astype(np.float64)[served_ids]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, totals / np.maximum(counts, 1), np.nan)


def estimate_success(
    goals_served: np.ndarray,
    episode_goals: np.ndarray,
    episode_success: np.ndarray,
    tolerance: float = DEFAULT_MATCH_TOLERANCE,
) -> np.ndarray:
    """Mean success (N,) per served goal from episodes given by their goals (`goal_indices_of`, then a count)."""
    indices = goal_indices_of(goals_served, episode_goals, tolerance)
    episode_success = np.asarray(episode_success, dtype=np.float64)
    if episode_success.shape != indices.shape:
        raise ValueError(f"episode_success must be ({len(indices)},), got {episode_success.shape}")
    known = indices >= 0
    return success_per_goal(goals_served, indices[known], episode_success[known])


def _checked_pair(goals_served: np.ndarray, episode_goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    goals_served = np.asarray(goals_served, dtype=np.float64)
    episode_goals = np.asarray(episode_goals, dtype=np.float64)
    if goals_served.ndim != 2 or episode_goals.ndim != 2 or goals_served.shape[1] != episode_goals.shape[1]:
        raise ValueError(
            f"goal arrays must be (N, D) and (E, D), got {goals_served.shape} and {episode_goals.shape}"
        )
    return goals_served, episode_goals


def _float32_ids(
    goals_served: np.ndarray, episode_goals: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ids (N,), (E,) of the goals' float32 values in one id space; mask (E,) of exact matches."""
    # + 0.0 turns -0.0 into 0.0, so equal floats have equal bits.
    bits = (np.concatenate([goals_served, episode_goals]).astype(np.float32) + np.float32(0.0)).view(np.int32)
    order = np.lexsort(bits.T[::-1])
    ordered = bits[order]
    starts = np.ones(len(ordered), dtype=bool)
    starts[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    ids = np.empty(len(ordered), dtype=np.int64)
    ids[order] = np.cumsum(starts) - 1
    served_ids, episode_ids = ids[: len(goals_served)], ids[len(goals_served) :]
    is_served = np.zeros(len(ids), dtype=bool)
    is_served[served_ids] = True
    return served_ids, episode_ids, is_served[episode_ids]
