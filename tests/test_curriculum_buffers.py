"""Algorithm 1 (GOID buffer update) and Algorithm 2 (noisy sampling) of the paper, and the easy buffer."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.distance import cdist, pdist
from scipy.stats import chisquare, norm

from goid_curriculum.curriculum import EasyBuffer, EmptyBufferError, GoidBuffer


def goal_batches(dim):
    coords = st.floats(-3, 3, allow_nan=False, width=64)
    return st.lists(arrays(np.float64, st.tuples(st.integers(0, 40), st.just(dim)), elements=coords),
                    min_size=1, max_size=5)


@st.composite
def buffer_cases(draw):
    dim = draw(st.integers(1, 4))
    return (dim, draw(st.floats(0.05, 2.0)), draw(st.integers(1, 40)), draw(st.integers(1, 15)),
            draw(st.sampled_from(["uniform", "fifo"])), draw(goal_batches(dim)))


@settings(max_examples=150, deadline=None)
@given(buffer_cases())
def test_update_invariants(case):
    dim, min_distance, max_size, max_new, eviction, batches = case
    buffer = GoidBuffer(dim, max_size, max_new, min_distance, eviction, np.random.default_rng(0))
    for batch in batches:
        before = len(buffer)
        inserted = buffer.update(batch)
        assert 0 <= inserted <= max_new
        assert len(buffer) == min(before + inserted, max_size)
        assert len(buffer) <= max_size
        if len(buffer) > 1:
            assert pdist(buffer.goals).min() >= min_distance


@settings(max_examples=150, deadline=None)
@given(buffer_cases())
def test_update_rejects_only_goals_too_close(case):
    """Without eviction, the new goals are the candidates in order, and every skipped candidate before
    the max_new stop was closer than min_distance to the buffer as it stood (earlier insertions included)."""
    dim, min_distance, _, max_new, _, batches = case
    buffer = GoidBuffer(dim, 10_000, max_new, min_distance, "fifo", np.random.default_rng(0))
    for batch in batches:
        old = buffer.goals
        inserted = buffer.update(batch)
        new = buffer.goals[len(old):]
        assert len(new) == inserted
        taken = 0
        for goal in batch:
            if taken == inserted:
                break
            current = np.concatenate([old, new[:taken]])
            if taken < len(new) and np.array_equal(goal, new[taken]):
                assert len(current) == 0 or cdist(goal[None], current).min() >= min_distance
                taken += 1
            else:
                assert cdist(goal[None], current).min() < min_distance
        assert taken == inserted
        if inserted < max_new:  # the loop ran through every candidate: each one is now covered
            assert len(batch) == 0 or np.all(cdist(batch, buffer.goals).min(axis=1) < min_distance)


def test_update_hand_computed_example():
    buffer = GoidBuffer(1, max_size=10, max_new=2, min_distance=0.6)
    # 0.0 in; 0.5 too close to 0.0; 1.0 in; the cap of 2 stops before 2.0.
    assert buffer.update(np.array([[0.0], [0.5], [1.0], [2.0]])) == 2
    np.testing.assert_array_equal(buffer.goals, [[0.0], [1.0]])
    # 1.5 is 0.5 from 1.0: out; 1.7 is 0.7 from 1.0: in; 2.0 is 0.3 from 1.7 (inserted this update): out.
    assert buffer.update(np.array([[1.5], [1.7], [2.0]])) == 1
    np.testing.assert_array_equal(buffer.goals, [[0.0], [1.0], [1.7]])


def test_goal_exactly_min_distance_away_is_inserted():
    buffer = GoidBuffer(2, min_distance=0.5)
    assert buffer.update(np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.25]])) == 2


def test_uniform_eviction_is_unbiased():
    """Every goal of the over-full buffer (old or just inserted) is discarded with probability k/(n+k)."""
    max_size, max_new, trials = 10, 5, 3000
    rng = np.random.default_rng(123)
    evicted = np.zeros(max_size + max_new)
    for _ in range(trials):
        buffer = GoidBuffer(1, max_size, max_new, min_distance=0.5, eviction="uniform", rng=rng)
        buffer.update(np.arange(0, 5, dtype=float)[:, None])  # max_new = 5: fill in two updates
        buffer.update(np.arange(5, 10, dtype=float)[:, None])
        assert len(buffer) == max_size
        buffer.update(np.arange(max_size, max_size + max_new, dtype=float)[:, None])
        kept = buffer.goals[:, 0].astype(int)
        evicted[np.setdiff1d(np.arange(max_size + max_new), kept)] += 1
    assert evicted.sum() == trials * max_new
    assert chisquare(evicted).pvalue > 1e-3
    np.testing.assert_allclose(evicted / trials, max_new / (max_size + max_new), atol=0.05)


def test_fifo_eviction_discards_the_oldest():
    buffer = GoidBuffer(1, max_size=6, max_new=4, min_distance=0.5, eviction="fifo")
    for start in range(0, 20, 4):
        buffer.update(np.arange(start, start + 4, dtype=float)[:, None])
    np.testing.assert_array_equal(buffer.goals[:, 0], np.arange(14, 20))


def test_sample_noise_mean_and_variance():
    n, variance = 40_000, 0.5
    buffer = GoidBuffer(3, rng=np.random.default_rng(7))
    buffer.update(np.array([[1.0, -2.0, 0.5]]))
    noise = buffer.sample(n, noise_variance=variance) - np.array([1.0, -2.0, 0.5])
    # 4-sigma bounds on the sample mean and the sample variance of a Gaussian.
    assert np.all(np.abs(noise.mean(axis=0)) < 4 * np.sqrt(variance / n))
    assert np.all(np.abs(noise.var(axis=0, ddof=1) - variance) < 4 * variance * np.sqrt(2 / (n - 1)))


def test_sample_is_uniform_with_replacement():
    buffer = GoidBuffer(1, rng=np.random.default_rng(3))
    buffer.update(np.array([[0.0], [1.0], [2.0]]))
    picks = buffer.sample(30_000, noise_variance=0.0)[:, 0]
    assert set(np.unique(picks)) == {0.0, 1.0, 2.0}
    assert chisquare(np.bincount(picks.astype(int))).pvalue > 1e-3


def test_sample_clips_to_bounds():
    n = 40_000
    buffer = GoidBuffer(2, rng=np.random.default_rng(5))
    buffer.update(np.array([[0.0, 0.0]]))
    goals = buffer.sample(n, noise_variance=0.5, bounds=(np.array([0.0, -1.0]), np.array([1.0, 1.0])))
    assert goals[:, 0].min() == 0.0 and goals[:, 0].max() == 1.0
    assert goals[:, 1].min() == -1.0 and goals[:, 1].max() == 1.0
    std = np.sqrt(0.5)
    # Clipped mass: P(x < 0) = 0.5, P(x > 1) = 1 - Phi(1 / std).
    assert abs(np.mean(goals[:, 0] == 0.0) - 0.5) < 4 * np.sqrt(0.25 / n)
    p_high = norm.sf(1 / std)
    assert abs(np.mean(goals[:, 0] == 1.0) - p_high) < 4 * np.sqrt(p_high * (1 - p_high) / n)


def test_empty_buffers_refuse_to_sample_and_bad_goals_raise():
    with pytest.raises(EmptyBufferError):
        GoidBuffer(2).sample(3)
    with pytest.raises(EmptyBufferError):
        EasyBuffer(2).sample(3)
    buffer = GoidBuffer(2)
    with pytest.raises(ValueError, match="NaN"):
        buffer.update(np.array([[0.0, np.nan]]))
    with pytest.raises(ValueError, match="have 3 dimensions, expected 2"):
        buffer.update(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        buffer.update(np.zeros((2, 3, 2)))
    assert len(buffer) == 0
    with pytest.raises(ValueError, match="eviction"):
        GoidBuffer(2, eviction="lifo")


def test_fill_ignores_max_new_but_not_the_filter():
    buffer = GoidBuffer(1, max_size=300, max_new=30, min_distance=1.0)
    assert buffer.fill(np.arange(0, 100, 0.5)[:, None]) == 100
    assert pdist(buffer.goals).min() >= 1.0


def test_easy_buffer_filters_and_samples_without_noise():
    buffer = EasyBuffer(2, min_distance=0.3, rng=np.random.default_rng(0))
    assert buffer.update(np.array([[0.0, 0.0], [0.1, 0.0], [1.0, 1.0], [1.0, 1.2], [2.0, 2.0]])) == 3
    np.testing.assert_array_equal(buffer.goals, [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])
    assert buffer.update(np.array([[0.0, 0.2], [5.0, 5.0]])) == 1
    samples = buffer.sample(500)
    assert {tuple(row) for row in samples} <= {tuple(row) for row in buffer.goals}
    capped = EasyBuffer(1, min_distance=0.5, rng=np.random.default_rng(0), max_size=4)
    capped.update(np.arange(10, dtype=float)[:, None])
    assert len(capped) == 4
