"""Labels from success estimates (boundaries of success_min / success_max) and episode matching."""

import numpy as np
import pytest

from goid_curriculum.curriculum import (
    LABEL_EASY,
    LABEL_GOID,
    LABEL_HARD,
    LABEL_UNLABELED,
    estimate_success,
    label_goals,
)

E, G, H, U = LABEL_EASY, LABEL_GOID, LABEL_HARD, LABEL_UNLABELED


def test_label_codes_are_the_design_codes():
    assert (E, G, H, U) == (0, 1, 2, -1)


def test_labels_at_the_boundaries():
    success = np.array([0.0, 0.0999, 0.1, 0.5, 0.9, 0.9001, 1.0, np.nan])
    np.testing.assert_array_equal(label_goals(success, 0.1, 0.9), [H, H, G, G, G, E, E, U])


def test_labels_with_other_thresholds_and_rollout_fractions():
    # 4 rollouts per goal give fractions 0, 1/4, ... ; with [0.25, 0.75] both ends are GOID.
    success = np.array([0, 1, 2, 3, 4]) / 4
    np.testing.assert_array_equal(label_goals(success, 0.25, 0.75), [H, G, G, G, E])


def test_bad_label_inputs_raise():
    with pytest.raises(ValueError):
        label_goals(np.array([1.5]))
    with pytest.raises(ValueError):
        label_goals(np.array([0.5]), success_min=0.9, success_max=0.1)
    with pytest.raises(ValueError):
        label_goals(np.zeros((2, 2)))


def test_estimate_success_matches_float32_reported_goals():
    served = np.array([[0.1, 0.2], [1.3, -0.7], [0.1, 0.2], [4.0, 4.0]])  # a duplicate, an unreported goal
    reported = served[[0, 0, 1, 1, 1]].astype(np.float32)  # what the sim sends back
    success = np.array([1, 0, 1, 1, 0], dtype=float)
    estimate = estimate_success(served, reported, success)
    np.testing.assert_allclose(estimate[:3], [0.5, 2 / 3, 0.5])
    assert np.isnan(estimate[3])


def test_estimate_success_does_not_match_a_different_goal():
    served = np.array([[0.0, 0.0]])
    estimate = estimate_success(served, np.array([[0.0, 0.01]]), np.array([1.0]))
    assert np.isnan(estimate[0])


def test_estimate_success_with_no_episodes():
    estimate = estimate_success(np.zeros((3, 2)), np.zeros((0, 2)), np.zeros(0))
    assert np.all(np.isnan(estimate)) and estimate.shape == (3,)
    np.testing.assert_array_equal(label_goals(estimate), [U, U, U])


def test_estimate_success_in_three_dimensions_and_signed_zero():
    served = np.array([[0.0, 1.0, 2.0], [-0.0, 1.0, 2.5], [0.3, 0.3, 0.3]])
    reported = np.array([[-0.0, 1.0, 2.0], [0.0, 1.0, 2.5], [0.0, 1.0, 2.5]], dtype=np.float32)
    estimate = estimate_success(served, reported, np.array([1.0, 0.0, 1.0]))
    np.testing.assert_allclose(estimate[:2], [1.0, 0.5])
    assert np.isnan(estimate[2])
