"""The GOID curriculum: goal requests, episode reports, labeling, buffers, bootstrap, checkpoints.

One outer iteration i of the paper's procedure TRAIN, as curriculum_node drives it:

1. `request_goals(i, ...)` first closes iteration i - 1 (labels its served goals from the episode
   reports, or from `success_of` rollouts in `labeling="rollouts"` mode; GOID goals update the
   generator, easy goals the easy buffer, hard goals are discarded), then serves num_goid generator
   goals + num_easy easy-buffer goals for iteration i.
2. `add_reports(i, goals, success)` collects the episode outcomes of iteration i.

Fallbacks, so a request always gets goals: while the generator cannot sample yet (an empty GOID
buffer, an untrained GAN), its share comes from the `visited` states of the request, else uniformly
from the goal space, with source SOURCE_BOOTSTRAP; while the easy buffer is empty, its share is filled
with more GOID-part goals (their own source code). Served goals are rounded to float32, the precision
they travel in, so reports match them exactly.

State changes only when a call succeeds: bad input raises `CurriculumInputError` and leaves
everything, RNG included, as it was.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load_file, save_file

from goid_curriculum.common.parameter_fields import non_negative, one_of, parameter, positive, probability
from goid_curriculum.curriculum.buffers import EasyBuffer, as_goal_array
from goid_curriculum.curriculum.generator_base import FeasibilityTest
from goid_curriculum.curriculum.generators import GENERATORS, make_generator
from goid_curriculum.curriculum.labels import (
    DEFAULT_MATCH_TOLERANCE,
    LABEL_EASY,
    LABEL_GOID,
    LABEL_HARD,
    LABEL_UNLABELED,
    SOURCE_BOOTSTRAP,
    SOURCE_EASY,
    SOURCE_GOID,
    goal_indices_of,
    label_goals,
    success_per_goal,
)

CHECKPOINT_FORMAT = "goid_curriculum.curriculum.v1"
LABELINGS = ("training", "rollouts")
MAX_GOALS_PER_REQUEST = 100_000
# Episodes one iteration keeps for its labels: far above any run's (5 x 20,000 samples of episodes of
# 1 step or more for the ant: 500,000 at worst), so only a flood is cut; about 40 MB of 2-D goals.
MAX_REPORTS_PER_ITERATION = 1_000_000
SuccessOf = Callable[[np.ndarray], np.ndarray]
OnPolicyStates = Callable[[int], np.ndarray]  # steps -> (M, D) states the current policy visited


class CurriculumInputError(ValueError):
    """Bad input to the curriculum (the message is one line naming the bad value); state unchanged."""


@dataclass(frozen=True)
class GoalSpace:
    """The task's goal space: box bounds and the success radius epsilon (default min_distance)."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    success_radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "low", tuple(float(v) for v in self.low))
        object.__setattr__(self, "high", tuple(float(v) for v in self.high))
        if (
            len(self.low) == 0
            or len(self.low) != len(self.high)
            or any(lo >= hi for lo, hi in zip(self.low, self.high))
        ):
            raise ValueError(f"goal bounds need equal length and low < high, got {self.low}, {self.high}")
        if not self.success_radius > 0:
            raise ValueError(f"success_radius must be > 0, got {self.success_radius}")

    @property
    def goal_dim(self) -> int:
        """Dimension D of a goal."""
        return len(self.low)


@dataclass(frozen=True)
class CurriculumConfig:
    """Appendix A hyperparameters with the paper's defaults, plus the baselines' settings."""

    # The node serves each request's counts; these two are the defaults of a plain `request_goals` call.
    num_goid: int = parameter(200, "GOID-generator goals per iteration (paper: 200; each request gives its count)",
                              non_negative)
    num_easy: int = parameter(100, "easy-buffer goals per iteration (paper: 100; each request gives its count)",
                              non_negative)
    max_size: int = parameter(300, "GOID buffer capacity (Algorithm 1)", positive)
    max_new: int = parameter(30, "at most this many GOID buffer insertions per iteration (Algorithm 1)", positive)
    min_distance: float = parameter(0.0, "minimum distance between goals of a buffer; 0: the env's success radius "
                                         "(paper)", non_negative)
    noise_variance: float = parameter(0.5, "variance per component of the Gaussian perturbation (Algorithm 2)",
                                      non_negative)
    perturb_feasible_only: bool = parameter(False, "draw a perturbation again where it lands in a wall (ours, "
                                                   "neither the paper's nor the anchor's)")
    uniform_feasible_only: bool = parameter(True, "uniform: only feasible goals (rejection-sampled); false: the "
                                                  "whole goal box, infeasible goals included (GoalGAN's uniform "
                                                  "baseline of its N-dim point mass)")
    oracle_spacing: float = parameter(0.5, "oracle: spacing in m of the feasible grid measured every iteration",
                                      positive)
    success_min: float = parameter(0.1, "success probability below which a goal is hard (discarded)", probability)
    success_max: float = parameter(0.9, "success probability above which a goal is easy", probability)
    eviction: str = parameter("uniform", "GOID buffer eviction: uniform (appendix B) or fifo (section 3.1)",
                              one_of("uniform", "fifo"))
    labeling: str = parameter("training", "success estimates from the training episodes (training, the paper's "
                              "rollouts:False) or from separate /sim/evaluate rollouts (rollouts)", one_of(*LABELINGS))
    rollouts_per_goal: int = parameter(4, "rollouts per goal for rollouts labeling and the bootstrap", positive)
    bootstrap_goals: int = parameter(200, "visited states subsampled and labelled at the bootstrap", positive)
    generator: str = parameter("perturbation", f"goal generator: {', '.join(GENERATORS)}", one_of(*GENERATORS))
    coverage_rollouts: int = parameter(3, "rollouts per coverage grid goal", positive)
    coverage_spacing: float = parameter(0.5, "coverage grid spacing in m", positive)
    easy_max_size: int = parameter(0, "easy buffer cap; 0: unbounded (the paper's list)", non_negative)
    match_tolerance: float = parameter(DEFAULT_MATCH_TOLERANCE, "max-norm distance within which a reported "
                                       "episode goal matches a served goal", non_negative)
    gan_noise_dim: int = parameter(4, "GoalGAN: generator noise dimension", positive)
    gan_learning_rate: float = parameter(1e-3, "GoalGAN: RMSProp learning rate", positive)
    gan_batch_size: int = parameter(64, "GoalGAN: batch size", positive)
    gan_train_iterations: int = parameter(250, "GoalGAN: LSGAN training iterations per curriculum step",
                                          non_negative)
    gan_sample_noise_std: float = parameter(0.5, "GoalGAN: std (m) of the Gaussian noise on samples", non_negative)
    gan_label_buffer_size: int = parameter(300, "GoalGAN: labelled goals kept for its training", positive)
    gan_replay_distance: float = parameter(0.0, "GoalGAN: serve its old goals from a replay of the GOID goals and "
                                                "on-policy states at least this far apart (the anchor's coll_eps "
                                                "0.3); 0: old goals from the easy buffer", non_negative)
    gan_on_policy_steps: int = parameter(0, "GoalGAN with a replay: steps of the current policy toward uniform "
                                            "feasible goals per iteration whose visited states join the replay "
                                            "(the anchor's add_on_policy: 10,000); 0: none", non_negative)
    seed: int = parameter(0, "seed of the curriculum's random numbers", non_negative)

    def __post_init__(self) -> None:
        problems = []
        if self.num_goid < 0 or self.num_easy < 0 or self.num_goid + self.num_easy < 1:
            problems.append(f"num_goid {self.num_goid} / num_easy {self.num_easy}")
        if self.max_size < 1 or self.max_new < 1:
            problems.append(f"max_size {self.max_size} / max_new {self.max_new}")
        if self.min_distance < 0:
            problems.append(f"min_distance {self.min_distance}")
        if self.noise_variance < 0:
            problems.append(f"noise_variance {self.noise_variance}")
        if not 0 <= self.success_min <= self.success_max <= 1:
            problems.append(f"success_min {self.success_min} / success_max {self.success_max}")
        if self.eviction not in ("uniform", "fifo"):
            problems.append(f"eviction {self.eviction!r}")
        if self.labeling not in LABELINGS:
            problems.append(f"labeling {self.labeling!r}")
        if self.generator not in GENERATORS:
            problems.append(f"generator {self.generator!r} (choose from {sorted(GENERATORS)})")
        if min(self.rollouts_per_goal, self.bootstrap_goals, self.coverage_rollouts) < 1:
            problems.append("rollouts_per_goal, bootstrap_goals, coverage_rollouts must be >= 1")
        if self.coverage_spacing <= 0 or self.easy_max_size < 0 or self.match_tolerance < 0:
            problems.append("coverage_spacing > 0, easy_max_size >= 0, match_tolerance >= 0 required")
        if problems:
            raise ValueError("bad curriculum config: " + "; ".join(problems))

    def to_json(self) -> str:
        """The config as JSON text (checkpoint metadata)."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> CurriculumConfig:
        """Inverse of `to_json` (older checkpoints wrote min_distance null for "the success radius")."""
        values = json.loads(text)
        if values.get("min_distance") is None:
            values["min_distance"] = 0.0
        return cls(**values)


def _empty_goals(goal_dim: int) -> np.ndarray:
    return np.zeros((0, goal_dim))


def _float32_rounded(goals: np.ndarray) -> np.ndarray:
    return goals.astype(np.float32).astype(np.float64)


def stored_config_and_space(metadata: dict[str, str]) -> tuple[CurriculumConfig, GoalSpace]:
    """The config and goal space a checkpoint's metadata holds; CurriculumInputError if they do not parse."""
    try:
        config = CurriculumConfig.from_json(metadata["config"])
        space = GoalSpace(**json.loads(metadata["goal_space"]))
    except (KeyError, ValueError, TypeError, AttributeError) as exc:  # the file's JSON is anyone's
        raise CurriculumInputError(f"checkpoint metadata config / goal_space is missing or malformed "
                                   f"({type(exc).__name__}: {exc})") from None
    return config, space


class Curriculum:
    """The GOID curriculum for one goal space; see the module docstring for the iteration protocol.

    Args:
        config: hyperparameters (frozen).
        space: goal bounds and success radius.
        is_feasible: optional feasibility test (N, D) -> (N,) bool, used by the `uniform` generator
            and the uniform fallback.

    """

    def __init__(
        self, config: CurriculumConfig, space: GoalSpace, is_feasible: FeasibilityTest | None = None
    ):
        self.config, self.space, self.is_feasible = config, space, is_feasible
        self.goal_dim = space.goal_dim
        self.min_distance = (
            float(config.min_distance) if config.min_distance else space.success_radius
        )
        self.rng = np.random.default_rng(config.seed)
        self.generator = make_generator(config.generator, config, space.low, space.high, self.min_distance,
                                        self.rng, is_feasible)
        self._fallback = make_generator("uniform", config, space.low, space.high, self.min_distance, self.rng,
                                        is_feasible)
        self._uniform_draws = 0  # calls of uniform_goals: its stream's position
        self.easy_buffer = EasyBuffer(
            self.goal_dim, self.min_distance, self.rng, config.easy_max_size or None
        )
        self.iteration = 0  # the last iteration goals were served for; 0: none yet
        self.bootstrapped = False
        self._served_goals = _empty_goals(self.goal_dim)
        self._served_source = np.zeros(0, dtype=np.int8)
        self._report_goals = _empty_goals(self.goal_dim)
        self._report_index = np.zeros(0, dtype=np.int64)  # the served goal of each reported episode
        self._report_success = np.zeros(0)
        self._last_goals = _empty_goals(self.goal_dim)
        self._last_success = np.zeros(0)
        self._last_labels = np.zeros(0, dtype=np.int8)
        self._last_inserted = {"goid": 0, "easy": 0}

    # ----- queries -------------------------------------------------------------------------------

    @property
    def goid_goals(self) -> np.ndarray:
        """The generator's goals (the GOID buffer for `perturbation`), (N, D)."""
        return self.generator.goals

    @property
    def easy_goals(self) -> np.ndarray:
        """The easy buffer's goals (N, D)."""
        return self.easy_buffer.goals

    @property
    def served(self) -> tuple[np.ndarray, np.ndarray]:
        """Goals (N, D) and source codes (N,) served for the open iteration."""
        return self._served_goals.copy(), self._served_source.copy()

    @property
    def last_labeling(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Goals (N, D), success estimates (N,) (NaN: no episodes) and labels (N,) of the last labeling."""
        return self._last_goals.copy(), self._last_success.copy(), self._last_labels.copy()

    def stats(self) -> dict[str, float]:
        """Numbers for /curriculum/stats, under stable names."""
        labels = self._last_labels
        return {
            "iteration": float(self.iteration),
            "goid_buffer/size": float(len(self.generator.goals)),
            "easy_buffer/size": float(len(self.easy_buffer)),
            "goid_buffer/inserted": float(self._last_inserted["goid"]),
            "easy_buffer/inserted": float(self._last_inserted["easy"]),
            "labels/easy": float(np.sum(labels == LABEL_EASY)),
            "labels/goid": float(np.sum(labels == LABEL_GOID)),
            "labels/hard": float(np.sum(labels == LABEL_HARD)),
            "labels/unlabeled": float(np.sum(labels == LABEL_UNLABELED)),
            "served/easy": float(np.sum(self._served_source == SOURCE_EASY)),
            "served/goid": float(np.sum(self._served_source == SOURCE_GOID)),
            "served/bootstrap": float(np.sum(self._served_source == SOURCE_BOOTSTRAP)),
            "reports/episodes": float(len(self._report_success)),
        }

    # ----- the protocol --------------------------------------------------------------------------

    def bootstrap(self, visited: np.ndarray, success_of: SuccessOf) -> np.ndarray:
        """Appendix A bootstrap: subsample `bootstrap_goals` visited states, label them, fill the buffers.

        `success_of(goals) -> (N,)` estimates each goal's success (e.g. rollouts of the initial
        policy). GOID goals fill the generator without the max_new cap; returns the labels.
        """
        if self.iteration != 0:
            raise CurriculumInputError(
                f"bootstrap only before iteration 1; iteration {self.iteration} was served"
            )
        visited = self._checked_goals(visited, "visited")
        if len(visited) == 0:
            raise CurriculumInputError("bootstrap needs at least one visited state")
        rng_state = self.rng.bit_generator.state
        count = min(self.config.bootstrap_goals, len(visited))
        goals = _float32_rounded(
            self._clip(visited[self.rng.choice(len(visited), size=count, replace=False)])
        )
        try:
            success = self._checked_success(success_of(goals), len(goals), "bootstrap success_of")
        except BaseException:
            self.rng.bit_generator.state = rng_state
            raise
        labels = label_goals(success, self.config.success_min, self.config.success_max)
        self._last_inserted = {
            "goid": self.generator.bootstrap(goals[labels == LABEL_GOID], labels, goals, visited),
            "easy": self.easy_buffer.update(goals[labels == LABEL_EASY]),
        }
        self._last_goals, self._last_success, self._last_labels = goals, success, labels
        self.bootstrapped = True
        return labels.copy()

    def request_goals(
        self,
        iteration: int,
        num_goid: int | None = None,
        num_easy: int | None = None,
        visited: np.ndarray | None = None,
        success_of: SuccessOf | None = None,
        on_policy: OnPolicyStates | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Close iteration - 1 (label, update buffers), then serve goals (N, D) and sources (N,).

        `visited`: achieved goals of the last iteration (the `trajectory` generator learns from
        them; the fallback samples them). `success_of`: required in rollouts labeling, to label the
        closing iteration's goals. `on_policy(steps)`: the states the current policy visits in that
        many steps toward uniform feasible goals, for a generator that asks for them (GoalGAN's
        `add_on_policy`). Defaults of the counts come from the config.
        """
        num_goid = self.config.num_goid if num_goid is None else int(num_goid)
        num_easy = self.config.num_easy if num_easy is None else int(num_easy)
        if iteration != self.iteration + 1:
            raise CurriculumInputError(f"iteration {iteration} requested, expected {self.iteration + 1}")
        total = num_goid + num_easy
        if num_goid < 0 or num_easy < 0 or not 1 <= total <= MAX_GOALS_PER_REQUEST:
            raise CurriculumInputError(
                f"bad goal counts num_goid={num_goid} num_easy={num_easy} "
                f"(need a total in 1..{MAX_GOALS_PER_REQUEST})"
            )
        visited = None if visited is None else self._checked_goals(visited, "visited")
        closing = self.iteration >= 1
        if closing and self.config.labeling == "rollouts" and success_of is None:
            raise CurriculumInputError(
                f"labeling 'rollouts' needs success_of to close iteration {self.iteration}"
            )

        if closing:
            if self.config.labeling == "rollouts":
                success = self._checked_success(
                    success_of(self._served_goals), len(self._served_goals), "success_of"
                )
            else:
                success = success_per_goal(self._served_goals, self._report_index, self._report_success)
            self._close(success, visited)
            steps = getattr(self.generator, "on_policy_steps", 0)
            if steps and on_policy is not None:
                self.generator.add_states(self._checked_goals(on_policy(steps), "on-policy states"))

        if self.generator.measures_success:
            if success_of is None:
                raise CurriculumInputError(f"generator {self.config.generator!r} needs success_of to measure "
                                           f"the policy before serving iteration {iteration}")
            self.generator.measure(success_of)
        goid_goals, goid_source = self._sample_goid_part(num_goid, visited)
        if self.generator.serves_old_goals and num_easy:
            easy_goals = self.generator.sample_old(num_easy, self.rng)
            easy_source = np.full(num_easy, SOURCE_EASY, dtype=np.int8)
        elif len(self.easy_buffer):
            easy_goals = self.easy_buffer.sample(num_easy)
            easy_source = np.full(num_easy, SOURCE_EASY, dtype=np.int8)
        else:
            easy_goals, easy_source = self._sample_goid_part(num_easy, visited)
        self._served_goals = _float32_rounded(np.concatenate([goid_goals, easy_goals]))
        self._served_source = np.concatenate([goid_source, easy_source])
        self._report_goals, self._report_success = _empty_goals(self.goal_dim), np.zeros(0)
        self._report_index = np.zeros(0, dtype=np.int64)
        self.iteration = iteration
        return self.served

    def add_reports(self, iteration: int, goals: np.ndarray, success: np.ndarray,
                    goal_indices: np.ndarray | None = None, drop_unserved: bool = False) -> int:
        """Record episode outcomes (goal (E, D), success (E,) in [0, 1]) of the open iteration.

        `goal_indices` (E,): the row of the served goal set each episode chased (the sims report it);
        without them each goal is looked up among the served ones. Every goal must be the served goal
        of its index (within `match_tolerance`); with `drop_unserved` the episodes whose goal was not
        served are left out instead of refusing the whole report. At most `MAX_REPORTS_PER_ITERATION`
        episodes are kept per iteration (the rest are left out). Returns the number recorded.
        """
        if self.iteration == 0 or iteration != self.iteration:
            raise CurriculumInputError(
                f"reports for unknown iteration {iteration} (open iteration: {self.iteration})"
            )
        goals = self._checked_goals(goals, "report goals")
        success = np.asarray(success, dtype=np.float64)
        if success.shape != (len(goals),):
            raise CurriculumInputError(f"report success has shape {success.shape}, expected ({len(goals)},)")
        if not np.all(np.isfinite(success)) or np.any((success < 0) | (success > 1)):
            raise CurriculumInputError("report success must be finite and in [0, 1]")
        if goal_indices is None:
            indices = goal_indices_of(self._served_goals, goals, self.config.match_tolerance)
        else:
            indices = self._checked_indices(goal_indices, goals)
        unmatched = indices < 0
        if np.any(unmatched) and not drop_unserved:
            first = goals[np.flatnonzero(unmatched)[0]]
            raise CurriculumInputError(
                f"{int(unmatched.sum())} report goals (first {first.tolist()}) were not "
                f"served in iteration {iteration}"
            )
        keep = ~unmatched
        room = MAX_REPORTS_PER_ITERATION - len(self._report_index)
        if keep.sum() > room:
            keep &= np.cumsum(keep) <= max(room, 0)
        goals, success, indices = goals[keep], success[keep], indices[keep]
        self._report_goals = np.concatenate([self._report_goals, goals])
        self._report_index = np.concatenate([self._report_index, indices])
        self._report_success = np.concatenate([self._report_success, success])
        return len(goals)

    # ----- internals -----------------------------------------------------------------------------

    def _checked_indices(self, goal_indices: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Reported indices as int64; -1 where an index is out of range or its served goal is not the goal."""
        raw = np.asarray(goal_indices, dtype=np.float64).reshape(-1)
        if raw.shape != (len(goals),):
            raise CurriculumInputError(f"report goal indices have shape {raw.shape}, expected ({len(goals)},)")
        if not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw)):
            raise CurriculumInputError("report goal indices must be whole numbers")
        indices = raw.astype(np.int64)
        valid = (indices >= 0) & (indices < len(self._served_goals))
        served = self._served_goals[np.where(valid, indices, 0)]
        same = np.all(np.abs(served - goals) <= self.config.match_tolerance, axis=1)
        return np.where(valid & same, indices, -1)

    def _close(self, success: np.ndarray, visited: np.ndarray | None) -> None:
        goals = self._served_goals
        labels = label_goals(success, self.config.success_min, self.config.success_max)
        self._last_inserted = {
            "goid": self.generator.update(goals[labels == LABEL_GOID], labels, goals, visited),
            "easy": self.easy_buffer.update(goals[labels == LABEL_EASY]),
        }
        self._last_goals, self._last_success, self._last_labels = goals.copy(), success, labels

    def _sample_goid_part(self, n: int, visited: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if self.generator.ready:
            return self.generator.sample(n, self.rng), np.full(n, SOURCE_GOID, dtype=np.int8)
        if visited is not None and len(visited):
            picked = visited[self.rng.choice(len(visited), size=n, replace=n > len(visited))]
            return self._clip(picked), np.full(n, SOURCE_BOOTSTRAP, dtype=np.int8)
        return self._fallback.sample(n, self.rng), np.full(n, SOURCE_BOOTSTRAP, dtype=np.int8)

    def _clip(self, goals: np.ndarray) -> np.ndarray:
        return np.clip(goals, self.space.low, self.space.high)

    def uniform_goals(self, n: int) -> np.ndarray:
        """Goals (n) uniform over the feasible goal space (the uniform generator's), from a stream of their own.

        For the on-policy states of GoalGAN's replay: a separate stream, so asking for them leaves the
        curriculum's own random numbers (and so its served goals) as they were.
        """
        self._uniform_draws += 1
        rng = np.random.default_rng([self.config.seed, 7, self._uniform_draws])
        return self._fallback.sample(n, rng)

    def _checked_goals(self, goals: np.ndarray, what: str) -> np.ndarray:
        try:
            return as_goal_array(goals, self.goal_dim, what)
        except ValueError as error:
            raise CurriculumInputError(str(error)) from None

    def _checked_success(self, success: np.ndarray, count: int, what: str) -> np.ndarray:
        success = np.asarray(success, dtype=np.float64).reshape(-1)
        if success.shape != (count,):
            raise CurriculumInputError(f"{what} returned {success.shape[0]} values for {count} goals")
        known = success[~np.isnan(success)]
        if np.any((known < 0) | (known > 1)) or np.any(np.isinf(success)):
            raise CurriculumInputError(f"{what} returned values outside [0, 1]")
        return success

    # ----- checkpoints ---------------------------------------------------------------------------

    def state_dict(self) -> tuple[dict[str, np.ndarray], dict[str, str]]:
        """The whole state as numpy arrays and string metadata (JSON inside), no pickle."""
        tensors = {
            "easy_buffer": self.easy_buffer.goals,
            "served/goals": self._served_goals.copy(),
            "served/source": self._served_source.copy(),
            "reports/goals": self._report_goals.copy(),
            "reports/index": self._report_index.copy(),
            "reports/success": self._report_success.copy(),
            "last_labeling/goals": self._last_goals.copy(),
            "last_labeling/success": np.asarray(self._last_success, dtype=np.float64).copy(),
            "last_labeling/labels": self._last_labels.copy(),
        }
        generator_tensors, generator_metadata = self.generator.state_dict()
        tensors.update({f"generator/{key}": value for key, value in generator_tensors.items()})
        metadata = {
            "format": CHECKPOINT_FORMAT,
            "config": self.config.to_json(),
            "goal_space": json.dumps(dataclasses.asdict(self.space)),
            "iteration": str(self.iteration),
            "bootstrapped": json.dumps(self.bootstrapped),
            "last_inserted": json.dumps(self._last_inserted, sort_keys=True),
            "rng": json.dumps(self.rng.bit_generator.state),
            "generator": json.dumps(generator_metadata, sort_keys=True),
        }
        return tensors, metadata

    def load_state_dict(self, tensors: dict[str, np.ndarray], metadata: dict[str, str]) -> None:
        """Restore `state_dict` output; the config and goal space must equal this curriculum's."""
        if metadata.get("format") != CHECKPOINT_FORMAT:
            raise CurriculumInputError(f"not a curriculum checkpoint (format {metadata.get('format')!r})")
        stored_config, stored_space = stored_config_and_space(metadata)
        if stored_config != self.config:
            differ = [
                f.name
                for f in dataclasses.fields(CurriculumConfig)
                if getattr(stored_config, f.name) != getattr(self.config, f.name)
            ]
            raise CurriculumInputError(f"checkpoint config differs in {', '.join(differ)}")
        if stored_space != self.space:
            raise CurriculumInputError("checkpoint goal space differs from this curriculum's")
        # Restore into a fresh curriculum first, so a broken file leaves this one untouched.
        fresh = Curriculum(self.config, self.space, self.is_feasible)
        try:
            fresh.easy_buffer.load_goals(tensors["easy_buffer"])
            fresh._served_goals = as_goal_array(tensors["served/goals"], self.goal_dim).copy()
            fresh._served_source = np.asarray(tensors["served/source"], dtype=np.int8).copy()
            fresh._report_goals = as_goal_array(tensors["reports/goals"], self.goal_dim).copy()
            fresh._report_success = np.asarray(tensors["reports/success"], dtype=np.float64).copy()
            if "reports/index" in tensors:
                fresh._report_index = np.asarray(tensors["reports/index"], dtype=np.int64).copy()
            else:  # an older checkpoint: the reports by their goals only
                fresh._report_index = goal_indices_of(fresh._served_goals, fresh._report_goals,
                                                      self.config.match_tolerance)
            fresh._last_goals = as_goal_array(tensors["last_labeling/goals"], self.goal_dim).copy()
            fresh._last_success = np.asarray(tensors["last_labeling/success"], dtype=np.float64).copy()
            fresh._last_labels = np.asarray(tensors["last_labeling/labels"], dtype=np.int8).copy()
            prefix = "generator/"
            fresh.generator.load_state_dict(
                {key[len(prefix) :]: value for key, value in tensors.items() if key.startswith(prefix)},
                json.loads(metadata["generator"]),
            )
            fresh.iteration = int(metadata["iteration"])
            fresh.bootstrapped = json.loads(metadata["bootstrapped"])
            fresh._last_inserted = json.loads(metadata["last_inserted"])
            fresh.rng.bit_generator.state = json.loads(metadata["rng"])
        except (KeyError, ValueError, RuntimeError) as error:
            raise CurriculumInputError(f"broken curriculum checkpoint: {error}") from None
        self.__dict__.update(fresh.__dict__)

    def save_checkpoint(self, path: str, extra_metadata: dict[str, str] | None = None) -> None:
        """Write the state to a safetensors file (numpy arrays + JSON metadata); extra keys go along."""
        tensors, metadata = self.state_dict()
        if extra_metadata:
            metadata = {**{f"extra/{k}": str(v) for k, v in extra_metadata.items()}, **metadata}
        save_file(
            {key: np.ascontiguousarray(value) for key, value in tensors.items()}, path, metadata=metadata
        )

    def load_checkpoint(self, path: str) -> dict[str, str]:
        """Restore the state from `save_checkpoint`'s file; returns its extra metadata."""
        tensors, metadata = read_checkpoint(path)
        self.load_state_dict(tensors, metadata)
        return {key[len("extra/") :]: value for key, value in metadata.items() if key.startswith("extra/")}

    @classmethod
    def from_checkpoint(cls, path: str, is_feasible: FeasibilityTest | None = None) -> Curriculum:
        """A curriculum built with the config and goal space stored in the checkpoint, then restored."""
        tensors, metadata = read_checkpoint(path)
        if metadata.get("format") != CHECKPOINT_FORMAT:
            raise CurriculumInputError(f"not a curriculum checkpoint: {path}")
        curriculum = cls(*stored_config_and_space(metadata), is_feasible)
        curriculum.load_state_dict(tensors, metadata)
        return curriculum


def read_checkpoint(path: str) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Arrays and metadata of a curriculum checkpoint file."""
    try:
        tensors = load_file(path)
        with safe_open(path, framework="numpy") as handle:
            metadata = handle.metadata() or {}
    except (OSError, ValueError, SafetensorError) as error:
        raise CurriculumInputError(f"cannot read curriculum checkpoint {path}: {error}") from None
    return tensors, metadata
