"""rllab's LinearFeatureBaseline as the learner's `value_baseline linear`, and the episode steps it needs."""

import numpy as np
import pytest
import torch

from goid_curriculum.common.experience import as_experience_batch
from goid_curriculum.common.policy import GaussianActor
from goid_curriculum.common.tasks import make_task
from learner_node.checkpoint import LearnerState, load_checkpoint, save_checkpoint
from learner_node.critic import LinearFeatureBaseline, make_critic
from learner_node.trpo import TRPOConfig, compute_samples, fit_value, make_critic_optimizer
from sim_node.batched_env import BatchedEnv, ShardedEnv
from sim_node.runner import collect


def test_features_are_rllabs():
    obs = torch.tensor([[1.0, -20.0], [0.5, 3.0]])
    steps = torch.tensor([0, 250])
    features = LinearFeatureBaseline.features(obs, steps).numpy()
    # [o clipped to [-10, 10], o^2, t, t^2, t^3, 1] with t = step / 100.
    np.testing.assert_allclose(features, [
        [1.0, -10.0, 1.0, 100.0, 0.0, 0.0, 0.0, 1.0],
        [0.5, 3.0, 0.25, 9.0, 2.5, 6.25, 15.625, 1.0],
    ])
    assert LinearFeatureBaseline.feature_count(2) == features.shape[1]
    # A float64 observation, or a strided view of a wider one, gives the same float64 features.
    wide = torch.cat([obs.double(), torch.zeros(2, 1, dtype=torch.float64)], dim=1)[:, :2]
    again = LinearFeatureBaseline.features(wide, steps)
    assert again.dtype == torch.float64 and np.array_equal(again.numpy(), features)


def test_fit_is_the_least_squares_answer():
    rng = np.random.default_rng(0)
    obs = torch.from_numpy(rng.normal(size=(200, 3)).astype(np.float32))
    steps = torch.from_numpy(rng.integers(0, 400, size=200))
    returns = torch.from_numpy(rng.normal(size=200).astype(np.float32))
    baseline = LinearFeatureBaseline(3)
    assert baseline(obs, steps).abs().max() == 0  # before its first fit it predicts 0, as rllab's
    baseline.fit(obs, steps, returns)
    x = LinearFeatureBaseline.features(obs, steps).numpy()
    expected = np.linalg.lstsq(x, returns.double().numpy(), rcond=None)[0]
    assert baseline.coefficients.numpy() == pytest.approx(expected, rel=1e-4, abs=1e-6)
    # Targets that are a linear function of the features are fitted exactly.
    weights = rng.normal(size=x.shape[1])
    baseline.fit(obs, steps, torch.from_numpy(x @ weights))
    assert baseline(obs, steps).double().numpy() == pytest.approx(x @ weights, abs=1e-4)


def test_fit_of_rank_deficient_features_is_finite():
    # Every observation and step the same: 10 identical columns but the bias; ridge keeps it finite.
    baseline = LinearFeatureBaseline(4)
    obs, steps = torch.zeros((50, 4)), torch.zeros(50, dtype=torch.int64)
    baseline.fit(obs, steps, torch.full((50,), 0.7))
    assert torch.isfinite(baseline.coefficients).all()
    assert baseline(obs, steps).numpy() == pytest.approx(np.full(50, 0.7), abs=1e-4)


def test_collect_records_each_rows_episode_step():
    task = make_task("point_mass_cross")
    env = ShardedEnv(task, 6, nthread=1, seed=0, horizon=7, shards=2)
    actor = GaussianActor(task.obs_dim, task.act_dim)
    batch, _ = collect(env, actor, task.coverage_grid()[-3:], 6 * 17, seed=1)
    steps = batch.episode_steps.reshape(17, 6)
    # Far goals are not reached in 17 steps: every copy counts 0..6 and starts again at each truncation.
    assert steps[:, 0].tolist() == [t % 7 for t in range(17)]
    assert (steps == steps[:, :1]).all()
    # The linear baseline reads them: the bootstrap successor of a truncated step is step 7.
    critic = make_critic("linear", task.obs_dim)
    critic.coefficients[-4] = 1.0  # V = t
    samples = compute_samples(batch, critic, gamma=1.0, lam=0.0)
    grid = samples.values.reshape(17, 6).numpy()
    assert grid[:, 0] == pytest.approx(steps[:, 0] / 100, abs=1e-6)
    returns = samples.returns.reshape(17, 6).numpy()
    assert returns[6, 0] == pytest.approx(0.07, abs=1e-6)  # lambda 0, no reward: r + V(s') = 7 / 100
    env.close()


def test_linear_baseline_refuses_a_batch_without_episode_steps():
    task = make_task("point_mass_cross")
    env = BatchedEnv(task, 2, nthread=1, seed=0, horizon=5)
    batch, _ = collect(env, GaussianActor(task.obs_dim, task.act_dim), task.coverage_grid()[:2], 10, seed=0)
    old = as_experience_batch(batch._replace(episode_steps=np.zeros(0, np.uint32)))
    with pytest.raises(ValueError, match="episode_steps"):
        compute_samples(old, make_critic("linear", task.obs_dim), 0.99, 0.95)
    compute_samples(old, make_critic("mlp", task.obs_dim), 0.99, 0.95)  # the MLP does not need them
    env.close()


def test_linear_critic_checkpoint_round_trip(tmp_path):
    task = make_task("point_mass_multipath")
    config = TRPOConfig(value_baseline="linear")
    critic = make_critic("linear", task.obs_dim)
    env = BatchedEnv(task, 4, nthread=1, seed=0, horizon=20)
    actor = GaussianActor(task.obs_dim, task.act_dim)
    batch, _ = collect(env, actor, task.coverage_grid()[:3], 80, seed=0)
    samples = compute_samples(batch, critic, config.gamma, config.lam)
    assert make_critic_optimizer(critic, config) is None
    stats = fit_value(critic, None, samples, config)
    assert stats["train/value_loss"] <= stats["train/value_loss_before"]
    state = LearnerState(iteration=1, updates=5, actor=actor, critic=critic, optimizer=None,
                         value_generator=torch.Generator(), numpy_rng=np.random.default_rng(0),
                         visited=np.zeros((0, 2), np.float32), pending_samples=samples, pending_record={})
    directory = save_checkpoint(tmp_path, state)
    restored = load_checkpoint(directory, lambda c: make_critic_optimizer(c, config))
    assert isinstance(restored.critic, LinearFeatureBaseline) and restored.optimizer is None
    assert torch.equal(restored.critic.coefficients, critic.coefficients)
    assert torch.equal(restored.pending_samples.episode_steps, samples.episode_steps)
    env.close()
