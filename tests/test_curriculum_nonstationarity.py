"""The paper's Fig. 1 claim on a synthetic agent whose reachable radius grows every iteration.

Success p(g) falls linearly from 1 at |g| = r_t - 0.5 to 0 at |g| = r_t + 0.5, so the GOID band
(0.1 <= p <= 0.9) is the annulus r_t - 0.4 <= |g| <= r_t + 0.4 around the frontier r_t. Labels come
from `success_of` (rollouts mode with exact probabilities, so the test is deterministic).
"""

import numpy as np

from goid_curriculum.curriculum import Curriculum, CurriculumConfig, GoalSpace

SPACE = GoalSpace(low=(-5.0, -5.0), high=(5.0, 5.0), success_radius=0.3)
START_RADIUS, GROWTH, ITERATIONS = 1.0, 0.03, 100


def run(generator: str) -> np.ndarray:
    """Per iteration: frontier r_t, median radius of the GOID buffer, its max, median of served GOID goals."""
    curriculum = Curriculum(CurriculumConfig(labeling="rollouts", generator=generator, seed=1), SPACE)
    radius = START_RADIUS

    def success_of(goals):
        return np.clip((radius + 0.5 - np.linalg.norm(goals, axis=1)) / 1.0, 0.0, 1.0)

    visited = np.random.default_rng(0).normal(0.0, 1.0, size=(2000, 2))  # a random policy near the start
    curriculum.bootstrap(visited, success_of)
    rows = []
    for iteration in range(1, ITERATIONS + 1):
        goals, _ = curriculum.request_goals(iteration, success_of=success_of)  # labels with the current r_t
        # The uniform generator keeps no GOID buffer: its rows carry NaN there.
        buffer = curriculum.goid_goals
        buffer_radii = np.linalg.norm(buffer, axis=1) if len(buffer) else np.array([np.nan])
        served_radii = np.linalg.norm(goals[:200], axis=1)
        rows.append((radius, np.median(buffer_radii), np.max(buffer_radii), np.median(served_radii)))
        radius += GROWTH
    return np.array(rows)


def test_perturbation_goid_buffer_moves_outward_with_the_frontier():
    rows = run("perturbation")
    frontier, buffer_median, buffer_max, served_median = rows.T
    # Moves outward: the buffer's median radius grows by more than half of the frontier's 3 m.
    assert buffer_median[-1] - buffer_median[0] > 1.5
    assert np.corrcoef(frontier, buffer_median)[0, 1] > 0.98
    assert np.corrcoef(frontier, served_median)[0, 1] > 0.95
    # Stays in a band: nothing beyond the frontier's outer GOID edge, the median within 1.25 m behind
    # it (old goals stay until evicted, so the buffer lags the frontier: ~1 m at the end here).
    assert np.all(buffer_max <= frontier + 0.4 + 1e-9)
    assert np.all(np.abs(buffer_median - frontier) < 1.25)
    assert np.all(np.abs(served_median - frontier) < 1.3)


def test_uniform_goals_do_not_track_the_frontier():
    rows = run("uniform")
    frontier, _, _, served_median = rows.T
    # Uniform over [-5, 5]^2: the median radius stays near 3.8 m whatever the frontier does.
    assert abs(served_median[:20].mean() - served_median[-20:].mean()) < 0.3
    assert abs(np.corrcoef(frontier, served_median)[0, 1]) < 0.5
    assert np.abs(served_median - frontier)[0] > 2.0
