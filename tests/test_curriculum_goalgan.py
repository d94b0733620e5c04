"""GoalGAN (Florensa et al. 2018 LSGAN) learns to generate goals of the GOID label."""

import numpy as np
import torch

from goid_curriculum.curriculum import LABEL_EASY, LABEL_GOID
from goid_curriculum.curriculum.goalgan import GoalGAN

RING = (2.0, 3.5)


def ring_labels(goals):
    radius = np.linalg.norm(goals, axis=1)
    return np.where((radius >= RING[0]) & (radius <= RING[1]), LABEL_GOID, LABEL_EASY).astype(np.int8)


def test_goalgan_generates_goals_in_a_ring_of_goid_labels():
    torch.set_num_threads(1)
    gan = GoalGAN((-5.0, -5.0), (5.0, 5.0), seed=0)
    assert not gan.ready
    rng = np.random.default_rng(0)
    for _ in range(3):  # three curriculum steps of ~250 LSGAN iterations on uniform labelled goals
        goals = rng.uniform(-5, 5, size=(300, 2))
        labels = ring_labels(goals)
        gan.update(goals[labels == LABEL_GOID], labels, goals)
    assert gan.ready
    raw = gan.generate(4000)
    in_ring = ring_labels(raw) == LABEL_GOID
    assert in_ring.mean() >= 0.7  # uniform goals fall in this ring with probability ~0.27
    # Not one collapsed mode: every quadrant of the ring gets generated goals.
    angles = np.arctan2(raw[in_ring, 1], raw[in_ring, 0])
    assert np.all(np.histogram(angles, bins=4, range=(-np.pi, np.pi))[0] > 0.05 * in_ring.sum())
    # Served samples are the generator's outputs plus 0.5 m Gaussian noise, clipped to the bounds.
    state = gan.torch_rng.get_state()
    raw = gan.generate(4000)
    gan.torch_rng.set_state(state)
    samples = gan.sample(4000, rng)
    assert np.all(np.abs(samples) <= 5.0)
    unclipped = np.all(np.abs(samples) < 5.0, axis=1)
    assert abs(np.std(samples[unclipped] - raw[unclipped]) - 0.5) < 0.03
