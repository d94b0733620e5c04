"""The GOID buffer (Algorithm 1 update, Algorithm 2 sampling) and the easy-goal buffer.

Both keep goals at least `min_distance` apart (appendix B): a goal enters only if it is that far from
every goal already stored, including goals inserted earlier in the same update.
"""

from __future__ import annotations

import numpy as np

EVICTIONS = ("uniform", "fifo")


class EmptyBufferError(ValueError):
    """Sampling from a buffer that holds no goals."""


def as_goal_array(goals: np.ndarray, goal_dim: int, what: str = "goals") -> np.ndarray:
    """`goals` as a finite float64 (N, goal_dim) array, or a ValueError naming the problem."""
    array = np.asarray(goals, dtype=np.float64)
    if array.ndim == 1 and array.size == 0:
        array = array.reshape(0, goal_dim)
    if array.ndim == 2 and array.shape[1] != goal_dim:
        raise ValueError(f"{what} have {array.shape[1]} dimensions, expected {goal_dim}")
    if array.ndim != 2:
        raise ValueError(f"{what} must have shape (N, {goal_dim}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what} contain NaN or infinite values")
    return array


def pairwise_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances (len(a), len(b)) between two goal arrays."""
    # One component at a time: (N, M) temporaries, no slow reduction over a short last axis.
    squared = np.zeros((len(a), len(b)))
    for d in range(a.shape[1]):
        squared += (a[:, d, None] - b[None, :, d]) ** 2
    return np.sqrt(squared)


def select_distant(
    candidates: np.ndarray, stored: np.ndarray, min_distance: float, limit: int | None = None
) -> np.ndarray:
    """Indices of the candidates Algorithm 1 inserts, in order.

    A candidate is taken if it is at least `min_distance` from every stored goal and from every
    candidate taken before it; the loop stops after `limit` insertions (None: no limit).
    """
    if len(candidates) == 0 or limit == 0:
        return np.zeros(0, dtype=np.int64)
    # Vectorised first pass against the stored goals, then the sequential pass among survivors.
    if len(stored):
        far_from_stored = np.all(pairwise_distances(candidates, stored) >= min_distance, axis=1)
        survivors = np.flatnonzero(far_from_stored)
    else:
        survivors = np.arange(len(candidates))
    if len(survivors) == 0:
        return np.zeros(0, dtype=np.int64)
    too_close = pairwise_distances(candidates[survivors], candidates[survivors]) < min_distance
    blocked = np.zeros(len(survivors), dtype=bool)
    chosen: list[int] = []
    for k in range(len(survivors)):
        if blocked[k]:
            continue
        chosen.append(int(survivors[k]))
        if limit is not None and len(chosen) >= limit:
            break
        blocked |= too_close[k]
    return np.asarray(chosen, dtype=np.int64)


def check_bounds(
    bounds: tuple[np.ndarray, np.ndarray] | None, goal_dim: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """`bounds` as two float64 (goal_dim,) arrays with low <= high, or None."""
    if bounds is None:
        return None
    low, high = (np.asarray(b, dtype=np.float64).reshape(-1) for b in bounds)
    if low.shape != (goal_dim,) or high.shape != (goal_dim,) or np.any(low > high):
        raise ValueError(f"bounds must be two ({goal_dim},) arrays with low <= high")
    return low, high


class GoidBuffer:
    """Goals of intermediate difficulty: Algorithm 1 (update) and Algorithm 2 (noisy sampling).

    Args:
        goal_dim: dimension D of a goal.
        max_size: capacity; after an update, goals over it are discarded (paper: 300).
        max_new: at most this many insertions per update (paper: 30).
        min_distance: a goal enters only this far from every stored goal (paper: the success radius).
        eviction: "uniform" discards uniformly chosen goals (appendix B), "fifo" the oldest (section 3.1).
        rng: numpy Generator for eviction and (by default) sampling.

    """

    def __init__(
        self,
        goal_dim: int,
        max_size: int = 300,
        max_new: int = 30,
        min_distance: float = 0.3,
        eviction: str = "uniform",
        rng: np.random.Generator | None = None,
    ):
        if goal_dim < 1 or max_size < 1 or max_new < 1 or min_distance < 0:
            raise ValueError(
                f"need goal_dim, max_size, max_new >= 1 and min_distance >= 0, got {goal_dim}, "
                f"{max_size}, {max_new}, {min_distance}"
            )
        if eviction not in EVICTIONS:
            raise ValueError(f"eviction must be one of {EVICTIONS}, got {eviction!r}")
        self.goal_dim, self.max_size, self.max_new = goal_dim, max_size, max_new
        self.min_distance, self.eviction = float(min_distance), eviction
        self.rng = rng if rng is not None else np.random.default_rng()
        self._goals = np.zeros((0, goal_dim))

    @property
    def goals(self) -> np.ndarray:
        """Stored goals (N, D), oldest first (a copy)."""
        return self._goals.copy()

    def __len__(self) -> int:
        return len(self._goals)

    def update(self, goals: np.ndarray) -> int:
        """Algorithm 1: insert distant goals (at most max_new), then evict down to max_size.

        Returns the number of goals inserted.
        """
        return self._insert(goals, self.max_new)

    def fill(self, goals: np.ndarray) -> int:
        """Algorithm 1 without the max_new cap, for the bootstrap fill (appendix A); returns insertions."""
        return self._insert(goals, None)

    def _insert(self, goals: np.ndarray, limit: int | None) -> int:
        goals = as_goal_array(goals, self.goal_dim)
        chosen = select_distant(goals, self._goals, self.min_distance, limit)
        self._goals = np.concatenate([self._goals, goals[chosen]])
        excess = len(self._goals) - self.max_size
        if excess > 0:
            if self.eviction == "fifo":
                self._goals = self._goals[excess:]
            else:
                discard = self.rng.choice(len(self._goals), size=excess, replace=False)
                self._goals = np.delete(self._goals, discard, axis=0)
        return len(chosen)

    def sample(
        self,
        n: int,
        noise_variance: float = 0.5,
        bounds: tuple[np.ndarray, np.ndarray] | None = None,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Algorithm 2: n goals drawn uniformly with replacement, plus N(0, noise_variance) per component.

        The result is clipped to `bounds` = (low, high) when given.
        """
        if len(self._goals) == 0:
            raise EmptyBufferError("the GOID buffer is empty")
        if n < 0 or noise_variance < 0:
            raise ValueError(f"need n >= 0 and noise_variance >= 0, got {n}, {noise_variance}")
        bounds = check_bounds(bounds, self.goal_dim)
        rng = rng if rng is not None else self.rng
        picked = self._goals[rng.integers(0, len(self._goals), size=n)]
        noisy = picked + rng.normal(0.0, np.sqrt(noise_variance), size=picked.shape)
        return noisy if bounds is None else np.clip(noisy, bounds[0], bounds[1])

    def load_goals(self, goals: np.ndarray) -> None:
        """Replace the stored goals (checkpoint restore); no filtering."""
        goals = as_goal_array(goals, self.goal_dim)
        if len(goals) > self.max_size:
            raise ValueError(f"{len(goals)} goals exceed max_size {self.max_size}")
        self._goals = goals.copy()


class EasyBuffer:
    """Easy goals: a list with the GOID buffer's distance filter, sampled uniformly without noise.

    Args:
        goal_dim: dimension D of a goal.
        min_distance: a goal enters only this far from every stored goal.
        rng: numpy Generator for sampling and eviction.
        max_size: optional cap (None: unbounded, the paper's list); over it, uniform eviction.

    """

    def __init__(
        self,
        goal_dim: int,
        min_distance: float = 0.3,
        rng: np.random.Generator | None = None,
        max_size: int | None = None,
    ):
        if goal_dim < 1 or min_distance < 0 or (max_size is not None and max_size < 1):
            raise ValueError(
                f"need goal_dim >= 1, min_distance >= 0, max_size >= 1 or None, got {goal_dim}, "
                f"{min_distance}, {max_size}"
            )
        self.goal_dim, self.min_distance, self.max_size = goal_dim, float(min_distance), max_size
        self.rng = rng if rng is not None else np.random.default_rng()
        self._goals = np.zeros((0, goal_dim))

    @property
    def goals(self) -> np.ndarray:
        """Stored goals (N, D), oldest first (a copy)."""
        return self._goals.copy()

    def __len__(self) -> int:
        return len(self._goals)

    def update(self, goals: np.ndarray) -> int:
        """Insert the goals far enough from every stored goal; returns how many were inserted."""
        goals = as_goal_array(goals, self.goal_dim)
        chosen = select_distant(goals, self._goals, self.min_distance, None)
        self._goals = np.concatenate([self._goals, goals[chosen]])
        if self.max_size is not None and len(self._goals) > self.max_size:
            discard = self.rng.choice(len(self._goals), size=len(self._goals) - self.max_size, replace=False)
            self._goals = np.delete(self._goals, discard, axis=0)
        return len(chosen)

    def sample(self, n: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """Draw n goals (n, D) uniformly with replacement."""
        if len(self._goals) == 0:
            raise EmptyBufferError("the easy buffer is empty")
        if n < 0:
            raise ValueError(f"need n >= 0, got {n}")
        rng = rng if rng is not None else self.rng
        return self._goals[rng.integers(0, len(self._goals), size=n)].copy()

    def load_goals(self, goals: np.ndarray) -> None:
        """Replace the stored goals (checkpoint restore); no filtering."""
        self._goals = as_goal_array(goals, self.goal_dim).copy()
