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


def test_the_anchors_replay_holds_states_apart_and_grows_from_visited_states():
    """maze_gan_algo.py's all_goals: GOID goals and on-policy states, each farther than coll_eps 0.3 from the rest."""
    low, high = np.array([-7.0, -7.0]), np.array([7.0, 7.0])
    gan = GoalGAN(low, high, train_iterations=0, replay_distance=0.3, on_policy_steps=1000)
    assert not gan.serves_old_goals and gan.on_policy_steps == 1000
    rng = np.random.default_rng(0)
    visited = np.cumsum(rng.normal(0, 0.05, (2000, 2)), axis=0)  # a random walk: many states close together
    added = gan.add_states(visited)
    assert 0 < added == len(gan.replay) < 500 and gan.serves_old_goals
    distances = np.linalg.norm(gan.replay[:, None] - gan.replay[None], axis=2) + np.eye(len(gan.replay)) * 9
    assert distances.min() > 0.3
    # Every visited state is within 0.3 of a replay state: the replay covers where the policy went.
    assert np.linalg.norm(visited[:, None] - gan.replay[None], axis=2).min(axis=1).max() <= 0.3
    # The same states again add nothing; new far ones are added.
    assert gan.add_states(visited) == 0 and gan.add_states(np.array([[6.0, 6.0], [6.1, 6.0]])) == 1
    # GOID-labelled goals join it at each update; the old goals come from it, without replacement while it can.
    before = len(gan.replay)
    gan.update(np.zeros((0, 2)), np.array([LABEL_GOID, LABEL_EASY]), np.array([[-6.0, -6.0], [-6.0, 6.0]]))
    assert len(gan.replay) == before + 1 and np.any(np.all(gan.replay == [-6.0, -6.0], axis=1))
    old = gan.sample_old(len(gan.replay), np.random.default_rng(1))
    assert len(np.unique(old, axis=0)) == len(gan.replay)
    # Through a checkpoint.
    tensors, metadata = gan.state_dict()
    copy = GoalGAN(low, high, train_iterations=0, replay_distance=0.3, on_policy_steps=1000)
    copy.load_state_dict(tensors, metadata)
    np.testing.assert_array_equal(copy.replay, gan.replay)


def test_the_curriculum_serves_goalgans_old_goals_from_its_replay_and_asks_for_on_policy_states():
    from goid_curriculum.curriculum import SOURCE_EASY, Curriculum, CurriculumConfig, GoalSpace

    space = GoalSpace(low=(-7.0, -7.0), high=(7.0, 7.0), success_radius=0.3)
    config = CurriculumConfig(generator="goalgan", gan_train_iterations=1, gan_replay_distance=0.3,
                              gan_on_policy_steps=500)
    curriculum = Curriculum(config, space)
    asked = []

    def on_policy(steps):
        asked.append(steps)
        return np.random.default_rng(len(asked)).uniform(-7, 7, (steps, 2))

    curriculum.bootstrap(np.random.default_rng(0).uniform(-7, 7, (400, 2)), lambda g: np.full(len(g), 0.5))
    curriculum.request_goals(1, 20, 10, on_policy=on_policy)
    assert asked == []  # nothing closed yet: the bootstrap's GOID goals fill the replay
    goals, _ = curriculum.served
    curriculum.add_reports(1, goals.astype(np.float32), np.ones(len(goals)))
    goals, source = curriculum.request_goals(2, 20, 10, on_policy=on_policy)
    assert asked == [500]
    replay = curriculum.generator.replay
    old = goals[source == SOURCE_EASY]
    assert len(old) == 10 and all(np.min(np.linalg.norm(replay - g, axis=1)) < 1e-5 for g in old)
