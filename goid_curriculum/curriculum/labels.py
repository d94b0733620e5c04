"""Goal labels (easy / GOID / hard) from success estimates, and success estimates from episodes.

The intervals follow Florensa et al. (2018) as DESIGN §4 states them: p < success_min is hard (the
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
    goals_served = np.asarray(goals_served, dtype=np.float64)
    episode_goals = np.asarray(episode_goals, dtype=np.float64)
    if goals_served.ndim != 2 or episode_goals.ndim != 2 or goals_served.shape[1] != episode_goals.shape[1]:
        raise ValueError(
            f"goal arrays must be (N, D) and (E, D), got {goals_served.shape} and {episode_goals.shape}"
        )
    matched = np.ones((len(goals_served), len(episode_goals)), dtype=bool)
    # One component at a time keeps the temporaries (N, E) instead of (N, E, D).
    for d in range(goals_served.shape[1]):
        matched &= np.abs(goals_served[:, d, None] - episode_goals[None, :, d]) <= tolerance
    return matched


def estimate_success(
    goals_served: np.ndarray,
    episode_goals: np.ndarray,
    episode_success: np.ndarray,
    tolerance: float = DEFAULT_MATCH_TOLERANCE,
) -> np.ndarray:
    """Mean success (N,) of the episodes conditioned on each served goal; NaN where there were none."""
    episode_success = np.asarray(episode_success, dtype=np.float64)
    if episode_success.shape != (np.shape(episode_goals)[0],):
        raise ValueError(
            f"episode_success must be ({np.shape(episode_goals)[0]},), got {episode_success.shape}"
        )
    matched = match_episodes(goals_served, episode_goals, tolerance)
    counts = matched.sum(axis=1)
    totals = matched.astype(np.float64) @ episode_success
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, totals / np.maximum(counts, 1), np.nan)
