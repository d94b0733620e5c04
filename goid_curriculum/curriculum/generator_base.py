"""What every goal generator shares: the `GoalGenerator` interface and the settings the builders read.

Both the generators (generators.py, goalgan.py) and the curriculum build on this module; it imports
neither, so the curriculum can name the generators and the generators its settings without a circle.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

Tensors = dict[str, np.ndarray]
Metadata = dict[str, str]
FeasibilityTest = Callable[[np.ndarray], np.ndarray]


class GoalGenerator:
    """Common interface of the goal generators.

    Subclasses set `name` and implement `sample` and `update`; `bootstrap` defaults to `update`.
    """

    name = "base"
    measures_success = False  # True: `measure(success_of)` runs before every `sample` (the oracle)

    @property
    def serves_old_goals(self) -> bool:
        """True when the generator serves the iteration's old goals itself (`sample_old`), not the easy buffer."""
        return False

    def sample_old(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """The iteration's old goals (n, D) from the generator's own replay; only when `serves_old_goals`."""
        raise NotImplementedError

    def __init__(self, goal_low: tuple[float, ...], goal_high: tuple[float, ...]):
        self.goal_low = np.asarray(goal_low, dtype=np.float64)
        self.goal_high = np.asarray(goal_high, dtype=np.float64)
        if (
            self.goal_low.ndim != 1
            or self.goal_low.shape != self.goal_high.shape
            or np.any(self.goal_low >= self.goal_high)
        ):
            raise ValueError(
                f"goal bounds must be two equal-length vectors with low < high, got {goal_low}, {goal_high}"
            )
        self.goal_dim = len(self.goal_low)

    @property
    def ready(self) -> bool:
        """Whether `sample` can produce goals now."""
        return True

    @property
    def goals(self) -> np.ndarray:
        """The goals this generator's state holds (N, D), for publishing as the GOID buffer."""
        return np.zeros((0, self.goal_dim))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Propose n goals (n, D) inside the goal-space bounds."""
        raise NotImplementedError

    def measure(self, success_of: Callable[[np.ndarray], np.ndarray]) -> None:
        """Measure the current policy (`success_of(goals) -> (N,)`) before sampling; only if measures_success."""

    def update(
        self,
        goid_goals: np.ndarray,
        labels: np.ndarray,
        all_goals: np.ndarray,
        visited: np.ndarray | None = None,
    ) -> int:
        """Learn from one iteration's labeling; returns how many goals entered the generator's store.

        goid_goals: the goals labelled GOID (K, D); labels: codes (N,) of all_goals (N, D), -1 unlabeled;
        visited: achieved goals (M, D) of the iteration, if known.
        """
        raise NotImplementedError

    def bootstrap(
        self,
        goid_goals: np.ndarray,
        labels: np.ndarray,
        all_goals: np.ndarray,
        visited: np.ndarray | None = None,
    ) -> int:
        """First fill from the initial policy's labelled goals; the same as `update` unless overridden."""
        return self.update(goid_goals, labels, all_goals, visited)

    def state_dict(self) -> tuple[Tensors, Metadata]:
        """Arrays and string metadata that restore this generator (no RNG: the caller owns it)."""
        return {}, {}

    def load_state_dict(self, tensors: Tensors, metadata: Metadata) -> None:
        """Restore from `state_dict` output."""

    def _clip(self, goals: np.ndarray) -> np.ndarray:
        return np.clip(goals, self.goal_low, self.goal_high)


class GeneratorSettings(Protocol):
    """The curriculum config's fields a generator's builder reads (`CurriculumConfig` has them all)."""

    max_size: int
    max_new: int
    eviction: str
    noise_variance: float
    perturb_feasible_only: bool
    uniform_feasible_only: bool
    success_min: float
    success_max: float
    oracle_spacing: float
    gan_noise_dim: int
    gan_learning_rate: float
    gan_batch_size: int
    gan_train_iterations: int
    gan_sample_noise_std: float
    gan_label_buffer_size: int
    gan_replay_distance: float
    gan_on_policy_steps: int
    seed: int
