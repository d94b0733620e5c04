"""The Curriculum object: the request -> report -> request protocol, bootstrap, bad input, checkpoints."""

import numpy as np
import pytest
import torch
from safetensors.numpy import save_file
from scipy.spatial.distance import pdist

from goid_curriculum.curriculum import (
    GENERATORS,
    LABEL_EASY,
    LABEL_GOID,
    LABEL_HARD,
    LABEL_UNLABELED,
    SOURCE_BOOTSTRAP,
    SOURCE_EASY,
    SOURCE_GOID,
    Curriculum,
    CurriculumConfig,
    CurriculumInputError,
    GoalSpace,
    coverage,
    evaluate_coverage,
    feasible_grid,
    grid_over_bounds,
    make_generator,
)
from goid_curriculum.curriculum.curriculum import read_checkpoint

SPACE = GoalSpace(low=(-5.0, -5.0), high=(5.0, 5.0), success_radius=0.3)
FAST_GAN = {"gan_train_iterations": 30}


def radial_success(radius):
    """Synthetic agent: success 1 within radius - 0.5 of the start, 0 beyond radius + 0.5, linear between."""
    def success_of(goals):
        return np.clip((radius + 0.5 - np.linalg.norm(goals, axis=1)) / 1.0, 0.0, 1.0)
    return success_of


def report_all(curriculum, iteration, success_of, episodes_per_goal=2, seed=0):
    """Reports as the sim would send them: float32 goals, 0/1 outcomes drawn from success_of."""
    goals, _ = curriculum.served
    rng = np.random.default_rng(seed)
    episode_goals = np.repeat(goals, episodes_per_goal, axis=0).astype(np.float32)
    outcomes = (rng.random(len(episode_goals)) < success_of(episode_goals.astype(np.float64))).astype(float)
    return curriculum.add_reports(iteration, episode_goals, outcomes)


def snapshot(curriculum):
    tensors, metadata = curriculum.state_dict()
    return {key: value.copy() for key, value in tensors.items()}, dict(metadata)


def assert_same_state(a, b):
    assert a[1] == b[1]
    assert a[0].keys() == b[0].keys()
    for key in a[0]:
        np.testing.assert_array_equal(a[0][key], b[0][key], err_msg=key)


def test_config_defaults_are_the_paper_values():
    config = CurriculumConfig()
    assert (config.num_goid, config.num_easy, config.max_size, config.max_new) == (200, 100, 300, 30)
    assert (config.noise_variance, config.success_min, config.success_max) == (0.5, 0.1, 0.9)
    assert (config.eviction, config.labeling, config.rollouts_per_goal, config.bootstrap_goals) == \
        ("uniform", "training", 4, 200)
    assert (config.generator, config.coverage_rollouts, config.coverage_spacing) == ("perturbation", 3, 0.5)
    assert Curriculum(config, SPACE).min_distance == SPACE.success_radius
    assert set(GENERATORS) == {"perturbation", "goalgan", "trajectory", "uniform", "oracle"}
    with pytest.raises(ValueError, match="generator"):
        CurriculumConfig(generator="vae")
    with pytest.raises(ValueError, match="unknown goal generator"):
        make_generator("vae", CurriculumConfig(), np.zeros(1), np.ones(1), 0.3, np.random.default_rng(0))


def test_curriculum_config_has_every_setting_the_generators_read():
    """The builders read their settings through GeneratorSettings; the config must carry each, with its type."""
    import dataclasses
    import typing

    from goid_curriculum.curriculum import GeneratorSettings

    wanted = typing.get_type_hints(GeneratorSettings)
    fields = {f.name: f.type for f in dataclasses.fields(CurriculumConfig)}
    assert wanted and all(fields.get(name) in (kind.__name__, kind) for name, kind in wanted.items()), wanted


def test_first_request_without_buffers_serves_visited_or_uniform_as_bootstrap():
    curriculum = Curriculum(CurriculumConfig(), SPACE)
    visited = np.array([[1.0, 1.0], [2.0, -1.0], [9.0, 0.0]])  # the last is out of bounds: clipped
    goals, source = curriculum.request_goals(1, 4, 2, visited=visited)
    assert goals.shape == (6, 2) and np.all(source == SOURCE_BOOTSTRAP)
    assert {tuple(g) for g in goals} <= {(1.0, 1.0), (2.0, -1.0), (5.0, 0.0)}
    other = Curriculum(CurriculumConfig(), SPACE)
    goals, source = other.request_goals(1, 50, 0)
    assert np.all(source == SOURCE_BOOTSTRAP) and np.all(np.abs(goals) <= 5.0)


def test_bootstrap_labels_subsample_and_fills_buffers():
    curriculum = Curriculum(CurriculumConfig(labeling="rollouts", max_new=5), SPACE)
    visited = np.random.default_rng(0).uniform(-3, 3, size=(1000, 2))
    seen = []

    def success_of(goals):
        seen.append(goals)
        return radial_success(1.5)(goals)

    labels = curriculum.bootstrap(visited, success_of)
    assert len(seen) == 1 and seen[0].shape == (200, 2)
    goals, success, stored_labels = curriculum.last_labeling
    np.testing.assert_array_equal(labels, stored_labels)
    np.testing.assert_allclose(success, radial_success(1.5)(goals))
    goid = goals[labels == LABEL_GOID]
    assert len(curriculum.goid_goals) > 5  # the bootstrap fill is not capped at max_new
    assert pdist(curriculum.goid_goals).min() >= 0.3 and pdist(curriculum.easy_goals).min() >= 0.3
    assert {tuple(g) for g in curriculum.goid_goals} <= {tuple(g) for g in goid}
    assert {tuple(g) for g in curriculum.easy_goals} <= {tuple(g) for g in goals[labels == LABEL_EASY]}
    goals, source = curriculum.request_goals(1, success_of=success_of)
    assert np.sum(source == SOURCE_GOID) == 200 and np.sum(source == SOURCE_EASY) == 100


def test_request_report_request_cycle_in_training_mode():
    curriculum = Curriculum(CurriculumConfig(), SPACE)
    curriculum.bootstrap(np.random.default_rng(1).uniform(-3, 3, (500, 2)), radial_success(1.0))
    goals, source = curriculum.request_goals(1)
    assert goals.shape == (300, 2)
    np.testing.assert_array_equal(goals, goals.astype(np.float32))  # served at the precision they travel
    # Known outcomes per served goal: one goal all successes (easy), one 1/2 (GOID), one 0/3 (hard).
    easy, goid, hard = goals[0], goals[1], goals[2]
    curriculum.add_reports(1, np.array([easy, easy, goid, goid, hard, hard, hard]).astype(np.float32),
                           np.array([1, 1, 1, 0, 0, 0, 0.0]))
    goid_before = curriculum.goid_goals
    curriculum.request_goals(2)
    labelled, success, labels = curriculum.last_labeling
    np.testing.assert_array_equal(labelled, goals)
    matches = lambda g: np.all(goals == g, axis=1)  # noqa: E731
    assert np.all(labels[matches(easy)] == LABEL_EASY) and np.all(success[matches(easy)] == 1.0)
    assert np.all(labels[matches(goid)] == LABEL_GOID) and np.all(success[matches(goid)] == 0.5)
    assert np.all(labels[matches(hard)] == LABEL_HARD)
    unreported = ~(matches(easy) | matches(goid) | matches(hard))
    assert np.all(labels[unreported] == LABEL_UNLABELED) and np.all(np.isnan(success[unreported]))
    stats = curriculum.stats()
    assert stats["iteration"] == 2 and stats["labels/unlabeled"] == unreported.sum()
    # The GOID goal enters the buffer if it is far enough from the stored goals.
    far = np.min(np.linalg.norm(goid_before - goid, axis=1)) >= 0.3
    assert stats["goid_buffer/inserted"] == int(far)


def test_rollouts_mode_labels_with_success_of():
    curriculum = Curriculum(CurriculumConfig(labeling="rollouts"), SPACE)
    curriculum.bootstrap(np.random.default_rng(2).uniform(-3, 3, (500, 2)), radial_success(1.0))
    goals, _ = curriculum.request_goals(1)
    with pytest.raises(CurriculumInputError, match="success_of"):
        curriculum.request_goals(2)
    curriculum.request_goals(2, success_of=radial_success(1.0))
    labelled, success, _ = curriculum.last_labeling
    np.testing.assert_array_equal(labelled, goals)
    np.testing.assert_allclose(success, radial_success(1.0)(goals))


def test_easy_share_is_filled_with_goid_samples_while_the_easy_buffer_is_empty():
    curriculum = Curriculum(CurriculumConfig(labeling="rollouts"), SPACE)
    curriculum.bootstrap(np.random.default_rng(3).uniform(-3, 3, (500, 2)), lambda g: np.full(len(g), 0.5))
    assert len(curriculum.easy_goals) == 0
    _, source = curriculum.request_goals(1, 20, 10)
    assert np.all(source == SOURCE_GOID)


def test_bad_inputs_raise_and_leave_state_intact():
    curriculum = Curriculum(CurriculumConfig(), SPACE)
    curriculum.bootstrap(np.random.default_rng(4).uniform(-3, 3, (500, 2)), radial_success(1.0))
    goals, _ = curriculum.request_goals(1)
    report_all(curriculum, 1, radial_success(1.0))
    before = snapshot(curriculum)
    good_goal = goals[:1].astype(np.float32)
    bad_calls = {
        "skip": lambda: curriculum.request_goals(3),
        "backwards": lambda: curriculum.request_goals(1),
        "zero counts": lambda: curriculum.request_goals(2, 0, 0),
        "huge counts": lambda: curriculum.request_goals(2, 10**9, 0),
        "negative count": lambda: curriculum.request_goals(2, -1, 5),
        "visited NaN": lambda: curriculum.request_goals(2, visited=np.array([[np.nan, 0.0]])),
        "visited dim": lambda: curriculum.request_goals(2, visited=np.zeros((3, 3))),
        "report NaN goal": lambda: curriculum.add_reports(1, np.array([[np.nan, 0.0]]), np.array([1.0])),
        "report NaN success": lambda: curriculum.add_reports(1, good_goal, np.array([np.nan])),
        "report success 2": lambda: curriculum.add_reports(1, good_goal, np.array([2.0])),
        "report length": lambda: curriculum.add_reports(1, good_goal, np.array([1.0, 0.0])),
        "report dim": lambda: curriculum.add_reports(1, np.zeros((1, 3)), np.array([1.0])),
        "report unknown iteration": lambda: curriculum.add_reports(7, good_goal, np.array([1.0])),
        "report old iteration": lambda: curriculum.add_reports(0, good_goal, np.array([1.0])),
        "report unserved goal": lambda: curriculum.add_reports(1, np.array([[4.9, 4.9]]), np.array([1.0])),
        "second bootstrap": lambda: curriculum.bootstrap(np.zeros((3, 2)), radial_success(1.0)),
    }
    for name, call in bad_calls.items():
        with pytest.raises(CurriculumInputError) as error:
            call()
        assert "\n" not in str(error.value), name
        assert_same_state(before, snapshot(curriculum))


def test_failing_success_of_leaves_state_intact():
    curriculum = Curriculum(CurriculumConfig(labeling="rollouts"), SPACE)

    def broken(goals):
        raise TimeoutError("sim did not answer")

    before = snapshot(curriculum)
    with pytest.raises(TimeoutError):
        curriculum.bootstrap(np.random.default_rng(5).uniform(-3, 3, (50, 2)), broken)
    assert_same_state(before, snapshot(curriculum))
    curriculum.request_goals(1)
    before = snapshot(curriculum)
    for bad in (broken, lambda g: np.zeros(len(g) + 1), lambda g: np.full(len(g), 3.0)):
        with pytest.raises((TimeoutError, CurriculumInputError)):
            curriculum.request_goals(2, success_of=bad)
        assert_same_state(before, snapshot(curriculum))


@pytest.mark.parametrize("generator", sorted(GENERATORS))
def test_checkpoint_restore_reproduces_the_next_samples(generator, tmp_path):
    torch.set_num_threads(1)
    config = CurriculumConfig(generator=generator, seed=3, **FAST_GAN)
    curriculum = Curriculum(config, SPACE)
    curriculum.bootstrap(np.random.default_rng(6).uniform(-3, 3, (400, 2)), radial_success(1.0))
    visited = np.random.default_rng(7).uniform(-2, 2, (100, 2))
    measure = radial_success(1.5)  # only the oracle measures the policy before it serves
    for iteration in (1, 2, 3):
        curriculum.request_goals(iteration, visited=visited, success_of=measure)
        report_all(curriculum, iteration, radial_success(0.5 + 0.5 * iteration), seed=iteration)
    path = str(tmp_path / "curriculum.safetensors")
    curriculum.save_checkpoint(path, extra_metadata={"learner_iteration": "3"})
    restored = Curriculum.from_checkpoint(path)
    in_place = Curriculum(config, SPACE)
    assert in_place.load_checkpoint(path) == {"learner_iteration": "3"}
    for iteration in (4, 5):
        expected = curriculum.request_goals(iteration, visited=visited, success_of=measure)
        for other in (restored, in_place):
            goals, source = other.request_goals(iteration, visited=visited, success_of=measure)
            np.testing.assert_array_equal(goals, expected[0])
            np.testing.assert_array_equal(source, expected[1])
        for c in (curriculum, restored, in_place):
            report_all(c, iteration, radial_success(2.0), seed=10 + iteration)
    assert_same_state(snapshot(curriculum), snapshot(restored))


def test_checkpoint_mismatch_and_corrupt_file_raise_and_leave_state_intact(tmp_path):
    path = tmp_path / "c.safetensors"
    Curriculum(CurriculumConfig(max_new=10), SPACE).save_checkpoint(str(path))
    curriculum = Curriculum(CurriculumConfig(), SPACE)
    curriculum.request_goals(1, 5, 5)
    before = snapshot(curriculum)
    with pytest.raises(CurriculumInputError, match="max_new"):
        curriculum.load_checkpoint(str(path))
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"not a checkpoint")
    with pytest.raises(CurriculumInputError):
        curriculum.load_checkpoint(str(broken))
    # A real checkpoint re-saved with broken config / goal-space metadata (bench/fuzz_services.py's cases).
    tensors, metadata = read_checkpoint(str(path))
    for key, value in (("config", None), ("config", "{"), ("config", "[]"), ("config", '{"zzz": 1}'),
                       ("goal_space", '{"low": 1}')):
        changed = {k: v for k, v in metadata.items() if k != key}
        if value is not None:
            changed[key] = value
        save_file(tensors, str(broken), metadata=changed)
        with pytest.raises(CurriculumInputError, match="metadata config / goal_space"):
            curriculum.load_checkpoint(str(broken))
    assert_same_state(before, snapshot(curriculum))


@pytest.mark.parametrize("generator", sorted(GENERATORS))
def test_any_goal_dimension(generator):
    torch.set_num_threads(1)
    space = GoalSpace(low=(-1.0, -2.0, 0.0), high=(1.0, 2.0, 3.0), success_radius=0.2)
    config = CurriculumConfig(generator=generator, num_goid=40, num_easy=20, **FAST_GAN)
    curriculum = Curriculum(config, space)
    visited = np.random.default_rng(8).uniform(space.low, space.high, (300, 3))
    curriculum.bootstrap(visited, lambda g: np.clip(1.5 - np.linalg.norm(g, axis=1), 0, 1))
    for iteration in (1, 2, 3):
        goals, source = curriculum.request_goals(
            iteration, visited=visited, success_of=lambda g: np.clip(1.5 - np.linalg.norm(g, axis=1), 0, 1))
        assert goals.shape == (60, 3) and source.shape == (60,)
        assert np.all(goals >= space.low) and np.all(goals <= space.high)
        report_all(curriculum, iteration, lambda g: np.clip(1.5 - np.linalg.norm(g, axis=1), 0, 1))


def test_oracle_serves_only_goals_whose_measured_success_is_in_range():
    """A stub policy's success map: 1 left of x = -1, 0 right of x = 1, a ramp between (the GOID band)."""
    def success_map(goals):
        return np.clip((1.0 - goals[:, 0]) / 2.0, 0.0, 1.0)

    measured = []

    def success_of(goals):
        measured.append(len(goals))
        return success_map(goals)

    feasible = lambda g: g[:, 1] < 4  # noqa: E731 - the top strip is a wall
    config = CurriculumConfig(generator="oracle", num_goid=50, num_easy=0, oracle_spacing=0.5)
    curriculum = Curriculum(config, SPACE, is_feasible=feasible)
    with pytest.raises(CurriculumInputError, match="oracle.*success_of"):
        curriculum.request_goals(1, 50, 0)
    grid_size = len(feasible_grid(grid_over_bounds(SPACE.low, SPACE.high, 0.5), feasible))
    for iteration in (1, 2):
        goals, source = curriculum.request_goals(iteration, 50, 0, success_of=success_of)
        assert measured[-1] == grid_size  # the whole feasible grid, every iteration
        success = success_map(goals)
        assert np.all((success >= 0.1) & (success <= 0.9)) and np.all(goals[:, 1] < 4)
        assert np.all(source == SOURCE_GOID)
        report_all(curriculum, iteration, success_map)
    assert len(measured) == 2
    # Nothing in range: the oracle is not ready and the curriculum falls back to its bootstrap sampler.
    goals, source = curriculum.request_goals(3, 50, 0, success_of=lambda g: np.ones(len(g)))
    assert np.all(source == SOURCE_BOOTSTRAP)


def test_perturbation_feasible_only_draws_wall_goals_again():
    feasible = lambda g: np.abs(g[:, 0]) > 0.5  # noqa: E731 - a wall along x = 0
    buffer_goals = np.array([[0.6, 0.0], [-0.6, 1.0], [0.7, -2.0]])
    counts = {}
    for only in (False, True):
        config = CurriculumConfig(generator="perturbation", perturb_feasible_only=only, noise_variance=0.5)
        curriculum = Curriculum(config, SPACE, is_feasible=feasible)
        curriculum.bootstrap(buffer_goals, lambda g: np.full(len(g), 0.5))
        goals, source = curriculum.request_goals(1, 300, 0)
        assert np.all(source == SOURCE_GOID)
        counts[only] = int(np.sum(~feasible(goals)))
    assert counts[False] > 30 and counts[True] == 0


def test_uniform_generator_respects_feasibility():
    feasible = lambda g: g[:, 0] > 0  # noqa: E731
    curriculum = Curriculum(CurriculumConfig(generator="uniform"), SPACE, is_feasible=feasible)
    goals, _ = curriculum.request_goals(1, 100, 0)
    assert np.all(goals[:, 0] > 0)


def test_coverage_grid_and_mean():
    grid = grid_over_bounds(np.array([-5.0, -5.0]), np.array([5.0, 5.0]), 0.5)
    assert grid.shape == (400, 2)
    np.testing.assert_allclose(np.unique(grid[:, 0]), np.arange(-4.75, 5.0, 0.5))
    assert grid_over_bounds(np.zeros(3), np.ones(3), 0.5).shape == (8, 3)
    half = feasible_grid(grid, lambda g: g[:, 0] < 0)
    assert half.shape == (200, 2)
    success, value = evaluate_coverage(half, lambda g: (g[:, 1] > 0).astype(float))
    assert value == 0.5 and success.shape == (200,)
    assert coverage(np.array([1.0, 0.0, 2 / 3, 1 / 3])) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        coverage(np.array([np.nan]))


def test_stats_names_are_stable():
    curriculum = Curriculum(CurriculumConfig(), SPACE)
    assert set(curriculum.stats()) == {
        "iteration", "goid_buffer/size", "easy_buffer/size", "goid_buffer/inserted", "easy_buffer/inserted",
        "labels/easy", "labels/goid", "labels/hard", "labels/unlabeled", "served/easy", "served/goid",
        "served/bootstrap", "reports/episodes"}


def test_reports_by_goal_index_count_per_index_and_pool_duplicates():
    curriculum = Curriculum(CurriculumConfig(eviction="fifo"), SPACE)
    served_goals, _ = curriculum.request_goals(1, 3, 2)
    # Reported by index: two episodes of row 0, one of row 1.
    indices = np.array([0, 0, 1])
    curriculum.add_reports(1, served_goals[indices], np.array([1.0, 0.0, 1.0]), indices)
    with pytest.raises(CurriculumInputError, match="not served"):
        curriculum.add_reports(1, served_goals[[1]], np.array([1.0]), np.array([0]))  # row 0 is another goal
    with pytest.raises(CurriculumInputError, match="not served"):
        curriculum.add_reports(1, served_goals[[1]], np.array([1.0]), np.array([len(served_goals)]))
    with pytest.raises(CurriculumInputError, match="whole numbers"):
        curriculum.add_reports(1, served_goals[[1]], np.array([1.0]), np.array([0.5]))
    # Without indices the goals are looked up: the same counts.
    other = Curriculum(CurriculumConfig(eviction="fifo"), SPACE)
    other.request_goals(1, 3, 2)
    other.add_reports(1, served_goals[indices].astype(np.float32), np.array([1.0, 0.0, 1.0]))
    np.testing.assert_array_equal(curriculum._report_index, other._report_index)
    # An older checkpoint (no reports/index) restores the same indices.
    tensors, metadata = curriculum.state_dict()
    del tensors["reports/index"]
    restored = Curriculum(CurriculumConfig(eviction="fifo"), SPACE)
    restored.load_state_dict(tensors, metadata)
    np.testing.assert_array_equal(restored._report_index, indices)


def test_reports_of_unserved_goals_are_dropped_one_by_one_and_an_iteration_keeps_a_bounded_number(monkeypatch):
    from goid_curriculum.curriculum import curriculum as core

    curriculum = Curriculum(CurriculumConfig(), SPACE)
    goals, _ = curriculum.request_goals(1, 4, 2)
    served = goals.astype(np.float32)
    mixed = np.concatenate([served[:3], [[3.9, -3.9]]]).astype(np.float32)  # the last was not served
    with pytest.raises(CurriculumInputError, match="were not served"):
        curriculum.add_reports(1, mixed, np.ones(4))
    assert curriculum.add_reports(1, mixed, np.ones(4), drop_unserved=True) == 3
    monkeypatch.setattr(core, "MAX_REPORTS_PER_ITERATION", 10)
    flood = np.repeat(served, 5, axis=0)
    assert curriculum.add_reports(1, flood, np.zeros(len(flood)), drop_unserved=True) == 7  # 3 + 7 = the cap
    assert curriculum.add_reports(1, flood, np.zeros(len(flood)), drop_unserved=True) == 0
    _, success, _ = curriculum.request_goals(2, 4, 2) and curriculum.last_labeling
    assert len(success) == 6  # the labeling used the 10 kept episodes, per goal
