"""Goal generators, chosen by name from a registry (`GENERATORS`, `make_generator`).

Every generator proposes GOID-part goals for the next iteration and learns from the last labeling:

- `perturbation`: the paper — a GOID buffer (Algorithm 1) sampled with Gaussian noise (Algorithm 2).
- `goalgan`: Florensa et al. (2018), an LSGAN trained on the labels (see goalgan.py).
- `trajectory`: goals drawn from the states visited in the last iteration (the paper's Fig. 5 ablation).
- `uniform`: uniform over the goal-space bounds, or over the feasible region if a test is given.
- `oracle`: the anchor's `maze_oracle.py`: goals where the current policy's measured success is
  intermediate, on a dense feasible grid measured again every iteration (an upper bound on what a
  curriculum can give the learner).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from goid_curriculum.curriculum.buffers import GoidBuffer, as_goal_array
from goid_curriculum.curriculum.coverage import feasible_grid, grid_over_bounds
from goid_curriculum.curriculum.generator_base import (
    FeasibilityTest,
    GeneratorSettings,
    GoalGenerator,
    Metadata,
    Tensors,
)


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
        is_feasible: FeasibilityTest | None = None,
    ):
        super().__init__(goal_low, goal_high)
        if noise_variance < 0:
            raise ValueError(f"noise_variance must be >= 0, got {noise_variance}")
        self.noise_variance = float(noise_variance)
        self.is_feasible = is_feasible  # given: perturbations are drawn again where they land in a wall
        self.buffer = GoidBuffer(self.goal_dim, max_size, max_new, min_distance, eviction, rng)

    @property
    def ready(self) -> bool:
        """True once the GOID buffer holds a goal."""
        return len(self.buffer) > 0

    @property
    def goals(self) -> np.ndarray:
        """The GOID buffer's goals."""
        return self.buffer.goals

    MAX_REDRAWS = 20

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Algorithm 2 on the GOID buffer; with a feasibility test, infeasible draws are drawn again.

        A goal still infeasible after MAX_REDRAWS rounds stays as drawn (a buffer goal whose every
        perturbation lands in a wall).
        """
        bounds = (self.goal_low, self.goal_high)
        goals = self.buffer.sample(n, self.noise_variance, bounds, rng=rng)
        if self.is_feasible is None:
            return goals
        for _ in range(self.MAX_REDRAWS):
            bad = np.flatnonzero(~np.asarray(self.is_feasible(goals), dtype=bool))
            if not len(bad):
                break
            goals[bad] = self.buffer.sample(len(bad), self.noise_variance, bounds, rng=rng)
        return goals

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


class OracleGenerator(GoalGenerator):
    """Goals where the current policy's success, measured on a feasible grid each iteration, is in range.

    The anchor's `maze_oracle.py` draws uniform feasible candidates, rolls the policy out on each and
    keeps those with success in (0.1, 0.9); here the candidates are a fixed dense grid, so every
    feasible region is measured every iteration. Served goals are the in-range grid points, drawn
    uniformly with replacement; with none in range the generator is not ready (the curriculum falls back).
    """

    name = "oracle"
    measures_success = True

    def __init__(self, goal_low: tuple[float, ...], goal_high: tuple[float, ...], grid: np.ndarray,
                 success_min: float = 0.1, success_max: float = 0.9):
        super().__init__(goal_low, goal_high)
        self.grid = as_goal_array(grid, self.goal_dim, "oracle grid")
        if not len(self.grid):
            raise ValueError("the oracle's grid holds no feasible goal")
        self.success_min, self.success_max = float(success_min), float(success_max)
        self.success = np.full(len(self.grid), np.nan)
        self._in_range = np.zeros((0, self.goal_dim))

    @property
    def ready(self) -> bool:
        """True once a measurement found grid goals of intermediate success."""
        return len(self._in_range) > 0

    @property
    def goals(self) -> np.ndarray:
        """The grid goals of intermediate success at the last measurement."""
        return self._in_range.copy()

    def measure(self, success_of: Callable[[np.ndarray], np.ndarray]) -> None:
        """Roll the current policy out on the whole grid; keep the goals of success in [min, max]."""
        success = np.asarray(success_of(self.grid), dtype=np.float64).reshape(-1)
        if success.shape != (len(self.grid),):
            raise ValueError(f"the oracle's measurement has {success.size} values for {len(self.grid)} grid goals")
        self.success = success
        self._in_range = self.grid[(success >= self.success_min) & (success <= self.success_max)]

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """N of the in-range grid goals, uniformly with replacement."""
        if not self.ready:
            raise ValueError("the oracle has measured no goal of intermediate success yet")
        return self._in_range[rng.integers(0, len(self._in_range), size=n)].copy()

    def update(
        self,
        goid_goals: np.ndarray,
        labels: np.ndarray,
        all_goals: np.ndarray,
        visited: np.ndarray | None = None,
    ) -> int:
        """Nothing to learn: the next measurement decides."""
        return 0

    def state_dict(self) -> tuple[Tensors, Metadata]:
        """The last measurement."""
        return {"oracle_success": self.success.copy()}, {}

    def load_state_dict(self, tensors: Tensors, metadata: Metadata) -> None:
        """Restore the last measurement (and so the in-range goals)."""
        success = np.asarray(tensors["oracle_success"], dtype=np.float64)
        if success.shape == (len(self.grid),):
            self.success = success
            self._in_range = self.grid[(success >= self.success_min) & (success <= self.success_max)]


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
            raise ValueError(f"found only {count} of {n} feasible goals by rejection sampling; with a feasible "
                             "region this small, set uniform_feasible_only false (the whole goal box)")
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


def build_perturbation(config: GeneratorSettings, low: np.ndarray, high: np.ndarray, min_distance: float,
                       rng: np.random.Generator, is_feasible: FeasibilityTest | None) -> GoalGenerator:
    """The paper's generator from the curriculum's config (Algorithms 1 and 2)."""
    return PerturbationGenerator(low, high, max_size=config.max_size, max_new=config.max_new,
                                 min_distance=min_distance, eviction=config.eviction,
                                 noise_variance=config.noise_variance, rng=rng,
                                 is_feasible=is_feasible if config.perturb_feasible_only else None)


def build_goalgan(config: GeneratorSettings, low: np.ndarray, high: np.ndarray, min_distance: float,
                  rng: np.random.Generator, is_feasible: FeasibilityTest | None) -> GoalGenerator:
    """Florensa et al. (2018)'s LSGAN from the config's `gan_*` fields."""
    from goid_curriculum.curriculum.goalgan import GoalGAN  # torch loads only when a run uses GoalGAN

    return GoalGAN(low, high, noise_dim=config.gan_noise_dim, learning_rate=config.gan_learning_rate,
                   batch_size=config.gan_batch_size, train_iterations=config.gan_train_iterations,
                   sample_noise_std=config.gan_sample_noise_std, label_buffer_size=config.gan_label_buffer_size,
                   replay_distance=config.gan_replay_distance, on_policy_steps=config.gan_on_policy_steps,
                   seed=config.seed)


def build_trajectory(config: GeneratorSettings, low: np.ndarray, high: np.ndarray, min_distance: float,
                     rng: np.random.Generator, is_feasible: FeasibilityTest | None) -> GoalGenerator:
    """Goals from the last iteration's visited states (paper Fig. 5); no settings."""
    return TrajectoryGenerator(low, high)


def build_uniform(config: GeneratorSettings, low: np.ndarray, high: np.ndarray, min_distance: float,
                  rng: np.random.Generator, is_feasible: FeasibilityTest | None) -> GoalGenerator:
    """No curriculum: uniform over the feasible region, or over the whole goal box (`uniform_feasible_only` false)."""
    return UniformGenerator(low, high, is_feasible=is_feasible if config.uniform_feasible_only else None)


def build_oracle(config: GeneratorSettings, low: np.ndarray, high: np.ndarray, min_distance: float,
                 rng: np.random.Generator, is_feasible: FeasibilityTest | None) -> GoalGenerator:
    """The anchor's oracle on a feasible grid of `oracle_spacing`, the labels' success range."""
    grid = grid_over_bounds(low, high, config.oracle_spacing)
    if is_feasible is not None:
        grid = feasible_grid(grid, is_feasible)
    return OracleGenerator(low, high, grid, config.success_min, config.success_max)


# name -> builder(config, low, high, min_distance, rng, is_feasible): each reads the fields it uses.
GENERATORS: dict[str, Callable[..., GoalGenerator]] = {
    "perturbation": build_perturbation,
    "goalgan": build_goalgan,
    "trajectory": build_trajectory,
    "uniform": build_uniform,
    "oracle": build_oracle,
}


def make_generator(name: str, config: GeneratorSettings, low: np.ndarray, high: np.ndarray, min_distance: float,
                   rng: np.random.Generator, is_feasible: FeasibilityTest | None = None) -> GoalGenerator:
    """Build the generator registered as `name` from the curriculum's config."""
    if name not in GENERATORS:
        raise ValueError(f"unknown goal generator {name!r}; choose one of {sorted(GENERATORS)}")
    return GENERATORS[name](config, low, high, min_distance, rng, is_feasible)
