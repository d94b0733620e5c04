"""The GOID perturbation curriculum, pure numpy (torch only for the GoalGAN baseline).

Public API: `Curriculum`, `CurriculumConfig`, `GoalSpace`, `CurriculumInputError`; the buffers
`GoidBuffer`, `EasyBuffer`; labels `label_goals`, `estimate_success` and the label / source codes;
goal generators `make_generator`, `GENERATORS`; coverage helpers.
"""

from goid_curriculum.curriculum.buffers import EasyBuffer, EmptyBufferError, GoidBuffer, select_distant
from goid_curriculum.curriculum.coverage import coverage, evaluate_coverage, feasible_grid, grid_over_bounds
from goid_curriculum.curriculum.curriculum import (
    CHECKPOINT_FORMAT,
    MAX_GOALS_PER_REQUEST,
    MAX_REPORTS_PER_ITERATION,
    Curriculum,
    CurriculumConfig,
    CurriculumInputError,
    GoalSpace,
    read_checkpoint,
)
from goid_curriculum.curriculum.generator_base import GeneratorSettings, GoalGenerator
from goid_curriculum.curriculum.generators import (
    GENERATORS,
    OracleGenerator,
    PerturbationGenerator,
    TrajectoryGenerator,
    UniformGenerator,
    make_generator,
)
from goid_curriculum.curriculum.labels import (
    LABEL_EASY,
    LABEL_GOID,
    LABEL_HARD,
    LABEL_NAMES,
    LABEL_UNLABELED,
    SOURCE_BOOTSTRAP,
    SOURCE_EASY,
    SOURCE_GOID,
    SOURCE_NAMES,
    estimate_success,
    label_goals,
    match_episodes,
    unmatched_episodes,
)

__all__ = [
    "CHECKPOINT_FORMAT",
    "GENERATORS",
    "LABEL_EASY",
    "LABEL_GOID",
    "LABEL_HARD",
    "LABEL_NAMES",
    "LABEL_UNLABELED",
    "MAX_GOALS_PER_REQUEST",
    "MAX_REPORTS_PER_ITERATION",
    "SOURCE_BOOTSTRAP",
    "SOURCE_EASY",
    "SOURCE_GOID",
    "SOURCE_NAMES",
    "Curriculum",
    "CurriculumConfig",
    "CurriculumInputError",
    "EasyBuffer",
    "EmptyBufferError",
    "GeneratorSettings",
    "GoalGenerator",
    "GoalSpace",
    "GoidBuffer",
    "OracleGenerator",
    "PerturbationGenerator",
    "TrajectoryGenerator",
    "UniformGenerator",
    "coverage",
    "estimate_success",
    "evaluate_coverage",
    "feasible_grid",
    "grid_over_bounds",
    "label_goals",
    "make_generator",
    "match_episodes",
    "read_checkpoint",
    "select_distant",
    "unmatched_episodes",
]
