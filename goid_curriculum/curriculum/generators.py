"""Goal generators, chosen by name from a registry (`GENERATORS`, `make_generator`).

Every generator proposes GOID-part goals for the next iteration and learns from the last labeling:

- `perturbation`: the paper — a GOID buffer (Algorithm 1) sampled with Gaussian noise (Algorithm 2).
- `goalgan`: Florensa et al. (2018), an LSGAN trained on the labels (see goalgan.py).
- `trajectory`: goals drawn from the states visited in the last iteration (the paper's Fig. 5 ablation).
- `uniform`: uniform over the goal-space bounds, or over the feasible region if a test is given.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from goid_curriculum.curriculum.buffers import GoidBuffer, as_goal_array

if TYPE_CHECKING:
    from goid_curriculum.curriculum.curriculum import CurriculumConfig

Tensors = dict[str, np.ndarray]
Metadata = dict[str, str]
FeasibilityTest = Callable[[np.ndarray], np.ndarray]


class GoalGenerator:
    """Common interface of the goal generators.

    Subclasses set `name` and implement `sample` and `update`; `bootstrap` defaults to `update`.
    """

    name = "base"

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


class PerturbationGenerator(GoalGenerator):
    """The paper's generator: GOID buffer goals plus N(0, noise_variance) noise, clipped."""

    name = "perturbation"

    def __init__(
        self,
        goal_low: tuple[float, ...],
        goal_high: tuple[float, ...],
        max_size: int = 300,
        max_new: int = 30,
        min_distance: float = 0.3,
        eviction: str = "uniform",
        noise_variance: float = 0.5,
        rng: np.random.Generator | None = None,
    ):
        super().__init__(goal_low, goal_high)
        if noise_variance < 0:
            raise ValueError(f"noise_variance must be >= 0, got {noise_variance}")
        self.noise_variance = float(noise_variance)
        self.buffer = GoidBuffer(self.goal_dim, max_size, max_new, min_distance, eviction, rng)

    @property
    def ready(self) -> bool:
        """True once the GOID buffer holds a goal."""
        return len(self.buffer) > 0

    @property
    def goals(self) -> np.ndarray:
        """The GOID buffer's goals."""
        return self.buffer.goals

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Algorithm 2 on the GOID buffer."""
        return self.buffer.sample(n, self.noise_variance, (self.goal_low, self.goal_high), rng=rng)

    def update(
        self,
        goid_goals: np.ndarray,
        labels: np.ndarray,
        all_goals: np.ndarray,
        visited: np.ndarray | None = None,
    ) -> int:
        """Algorithm 1 with the GOID-labelled goals."""
        return self.buffer.update(goid_goals)

    def bootstrap(
        self,
        goid_goals: np.ndarray,
        labels: np.ndarray,
        all_goals: np.ndarray,
        visited: np.ndarray | None = None,
    ) -> int:
        """Fill the buffer with every distant GOID goal of the bootstrap (no max_new cap)."""
        return self.buffer.fill(goid_goals)

    def state_dict(self) -> tuple[Tensors, Metadata]:
        """The buffer's goals."""
        return {"goid_buffer": self.buffer.goals}, {}

    def load_state_dict(self, tensors: Tensors, metadata: Metadata) -> None:
        """Restore the buffer's goals."""
        self.buffer.load_goals(tensors["goid_buffer"])


class TrajectoryGenerator(GoalGenerator):
    """Goals drawn uniformly from the states visited in the last iteration (no labels used)."""

    name = "trajectory"

    def __init__(self, goal_low: tuple[float, ...], goal_high: tuple[float, ...]):
        super().__init__(goal_low, goal_high)
        self._visited = np.zeros((0, self.goal_dim))

    @property
    def ready(self) -> bool:
        """True once some visited states are known."""
        return len(self._visited) > 0

    @property
    def goals(self) -> np.ndarray:
        """The visited states goals are drawn from."""
        return self._visited.copy()

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw n visited states uniformly with replacement, clipped."""
        if not self.ready:
            raise ValueError("the trajectory generator has no visited states yet")
        return self._clip(self._visited[rng.integers(0, len(self._visited), size=n)])

    def update(
        self,
        goid_goals: np.ndarray,
        labels: np.ndarray,
        all_goals: np.ndarray,
        visited: np.ndarray | None = None,
    ) -> int:
        """Replace the stored states by this iteration's visited states (kept if none are given)."""
        if visited is None or len(visited) == 0:
            return 0
        self._visited = as_goal_array(visited, self.goal_dim, "visited").copy()
        return len(self._visited)

    def state_dict(self) -> tuple[Tensors, Metadata]:
        """The stored visited states."""
        return {"visited": self._visited.copy()}, {}

    def load_state_dict(self, tensors: Tensors, metadata: Metadata) -> None:
        """Restore the visited states."""
        self._visited = as_goal_array(tensors["visited"], self.goal_dim, "visited").copy()


class UniformGenerator(GoalGenerator):
    """No curriculum: uniform over the bounds, rejection-sampled by `is_feasible` when given."""

    name = "uniform"
    MAX_REJECTION_ROUNDS = 100

    def __init__(
        self,
        goal_low: tuple[float, ...],
        goal_high: tuple[float, ...],
        is_feasible: FeasibilityTest | None = None,
    ):
        super().__init__(goal_low, goal_high)
        self.is_feasible = is_feasible

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw n uniform goals; with a feasibility test only feasible ones (error if too few are found)."""
        if self.is_feasible is None:
            return rng.uniform(self.goal_low, self.goal_high, size=(n, self.goal_dim))
        found: list[np.ndarray] = []
        count = 0
        for _ in range(self.MAX_REJECTION_ROUNDS):
            if count >= n:
                break
            draw = rng.uniform(self.goal_low, self.goal_high, size=(max(2 * (n - count), 16), self.goal_dim))
            keep = draw[np.asarray(self.is_feasible(draw), dtype=bool)]
            found.append(keep)
            count += len(keep)
        if count < n:
            raise ValueError(f"found only {count} of {n} feasible goals by rejection sampling")
        return np.concatenate([np.zeros((0, self.goal_dim)), *found])[:n]

    def update(
        self,
        goid_goals: np.ndarray,
        labels: np.ndarray,
        all_goals: np.ndarray,
        visited: np.ndarray | None = None,
    ) -> int:
        """Nothing to learn."""
        return 0


def build_perturbation(config: CurriculumConfig, low: np.ndarray, high: np.ndarray, min_distance: float,
                       rng: np.random.Generator, is_feasible: FeasibilityTest | None) -> GoalGenerator:
    """The paper's generator from the curriculum's config (Algorithms 1 and 2)."""
    return PerturbationGenerator(low, high, max_size=config.max_size, max_new=config.max_new,
                                 min_distance=min_distance, eviction=config.eviction,
                                 noise_variance=config.noise_variance, rng=rng)


def build_goalgan(config: CurriculumConfig, low: np.ndarray, high: np.ndarray, min_distance: float,
                  rng: np.random.Generator, is_feasible: FeasibilityTest | None) -> GoalGenerator:
    """Florensa et al. (2018)'s LSGAN from the config's `gan_*` fields (torch is loaded only here)."""
    from goid_curriculum.curriculum.goalgan import GoalGAN

    return GoalGAN(low, high, noise_dim=config.gan_noise_dim, learning_rate=config.gan_learning_rate,
                   batch_size=config.gan_batch_size, train_iterations=config.gan_train_iterations,
                   sample_noise_std=config.gan_sample_noise_std, label_buffer_size=config.gan_label_buffer_size,
                   seed=config.seed)


def build_trajectory(config: CurriculumConfig, low: np.ndarray, high: np.ndarray, min_distance: float,
                     rng: np.random.Generator, is_feasible: FeasibilityTest | None) -> GoalGenerator:
    """Goals from the last iteration's visited states (paper Fig. 5); no settings."""
    return TrajectoryGenerator(low, high)


def build_uniform(config: CurriculumConfig, low: np.ndarray, high: np.ndarray, min_distance: float,
                  rng: np.random.Generator, is_feasible: FeasibilityTest | None) -> GoalGenerator:
    """No curriculum: uniform over the feasible region."""
    return UniformGenerator(low, high, is_feasible=is_feasible)


# name -> builder(config, low, high, min_distance, rng, is_feasible): each reads the fields it uses.
GENERATORS: dict[str, Callable[..., GoalGenerator]] = {
    "perturbation": build_perturbation,
    "goalgan": build_goalgan,
    "trajectory": build_trajectory,
    "uniform": build_uniform,
}


def make_generator(name: str, config: CurriculumConfig, low: np.ndarray, high: np.ndarray, min_distance: float,
                   rng: np.random.Generator, is_feasible: FeasibilityTest | None = None) -> GoalGenerator:
    """Build the generator registered as `name` from the curriculum's config."""
    if name not in GENERATORS:
        raise ValueError(f"unknown goal generator {name!r}; choose one of {sorted(GENERATORS)}")
    return GENERATORS[name](config, low, high, min_distance, rng, is_feasible)
