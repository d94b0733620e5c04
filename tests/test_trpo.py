"""TRPO + GAE math against hand-computed answers and independent computations."""

import math

import numpy as np
import pytest
import torch
from torch.func import functional_call

from goid_curriculum.common.experience import ExperienceBatch, as_experience_batch, stack_envs
from goid_curriculum.common.numpy_actor import NumpyActor
from goid_curriculum.common.policy import ANCHOR_HIDDEN_SIZES, GaussianActor, actor_from_bytes, actor_to_bytes
from learner_node.critic import ValueFunction
from learner_node.kernels import make_fisher_vector_product, squared_error_grads, tanh_mlp_linears
from learner_node.trpo import (
    RolloutSamples,
    TRPOConfig,
    compute_samples,
    conjugate_gradient,
    fisher_vector_product,
    fit_value,
    flat_grad,
    flat_params,
    gae,
    line_search,
    make_autograd_fisher_vector_product,
    make_critic_optimizer,
    set_flat_params,
    trpo_update,
)


def column(values):
    return np.asarray(values, dtype=np.float64).reshape(-1, 1)


# --- GAE -------------------------------------------------------------------------------------


def test_gae_constant_value_reward_at_last_step():
    # 4 steps, V = 0.5 everywhere, reward 1 at the last step where the episode terminates.
    # deltas: 0 + 0.9 * 0.5 - 0.5 = -0.05 for t < 3, and 1 - 0.5 = 0.5 at t = 3; gamma*lam = 0.72.
    rewards = column([0, 0, 0, 1])
    values = column([0.5] * 4)
    terminated = column([0, 0, 0, 1]).astype(bool)
    truncated = np.zeros_like(terminated)
    advantages, returns = gae(rewards, values, terminated, truncated, np.zeros_like(values), 0.9, 0.8)
    expected = [0.074704, 0.1732, 0.31, 0.5]  # A3 = .5, A2 = -.05 + .72 * .5, ...
    np.testing.assert_allclose(advantages[:, 0], expected, atol=1e-12)
    np.testing.assert_allclose(returns[:, 0], np.asarray(expected) + 0.5, atol=1e-12)


def test_gae_lambda_one_gives_discounted_monte_carlo_return():
    rewards = column([0, 0, 0, 1])
    terminated = column([0, 0, 0, 1]).astype(bool)
    _, returns = gae(rewards, column([0.5] * 4), terminated, np.zeros_like(terminated),
                     np.zeros((4, 1)), gamma=0.9, lam=1.0)
    np.testing.assert_allclose(returns[:, 0], [0.729, 0.81, 0.9, 1.0], atol=1e-12)


def test_gae_bootstraps_on_truncation_not_on_termination():
    # Episode ends at t = 1, a new one runs at t = 2 (the batch's last step, bootstrapped with 20).
    # gamma = lam = 0.5. Truncated: delta1 = 0.5 * 10 - 2 = 3, delta0 = 0.5 * 2 - 1 = 0,
    # delta2 = 0.5 * 20 - 3 = 7; A = [0 + 0.25 * 3, 3, 7]. Terminated: delta1 = -2, A0 = -0.5.
    rewards = np.zeros((3, 1))
    values = column([1, 2, 3])
    bootstrap = column([0, 10, 20])
    ended = column([0, 1, 0]).astype(bool)
    none = np.zeros_like(ended)
    adv_truncated, _ = gae(rewards, values, none, ended, bootstrap, 0.5, 0.5)
    np.testing.assert_allclose(adv_truncated[:, 0], [0.75, 3.0, 7.0], atol=1e-12)
    adv_terminated, _ = gae(rewards, values, ended, none, bootstrap, 0.5, 0.5)
    np.testing.assert_allclose(adv_terminated[:, 0], [-0.5, -2.0, 7.0], atol=1e-12)


def test_gae_timeouts_terminal_put_value_zero_after_a_truncation_only():
    """The same batch as above: a time-out at t = 1 then the batch's cut at t = 2 (not a time-out).

    Time-outs terminal: delta1 = 0 - 2 = -2, delta0 = 0.5 * 2 - 1 = 0, A0 = 0.25 * -2 = -0.5; the cut at
    t = 2 is still bootstrapped: delta2 = 0.5 * 20 - 3 = 7. With lambda 1 and V 0 the returns are the
    discounted Monte Carlo returns that end at the time-out, as rllab's sampler computes them.
    """
    rewards = np.zeros((3, 1))
    values = column([1, 2, 3])
    bootstrap = column([0, 10, 20])
    ended = column([0, 1, 0]).astype(bool)
    none = np.zeros_like(ended)
    advantages, _ = gae(rewards, values, none, ended, bootstrap, 0.5, 0.5, bootstrap_timeouts=False)
    np.testing.assert_allclose(advantages[:, 0], [-0.5, -2.0, 7.0], atol=1e-12)
    bootstrapped, _ = gae(rewards, values, none, ended, bootstrap, 0.5, 0.5, bootstrap_timeouts=True)
    np.testing.assert_allclose(bootstrapped[:, 0], [0.75, 3.0, 7.0], atol=1e-12)
    # A reward at the time-out's step counts, nothing after it: returns 0.81 0.9 1 (gamma 0.9, lambda 1).
    rewards = column([0, 0, 1])
    timeout = column([0, 0, 1]).astype(bool)
    _, returns = gae(rewards, np.zeros((3, 1)), np.zeros_like(timeout), timeout, column([5, 5, 5]), 0.9, 1.0,
                     bootstrap_timeouts=False)
    np.testing.assert_allclose(returns[:, 0], [0.81, 0.9, 1.0], atol=1e-12)


def test_gae_envs_are_independent_columns():
    rng = np.random.default_rng(0)
    rewards, values, bootstrap = rng.normal(size=(3, 5, 2))
    terminated = rng.random((5, 2)) < 0.2
    truncated = rng.random((5, 2)) < 0.2
    both, _ = gae(rewards, values, terminated, truncated, bootstrap, 0.99, 0.95)
    for b in range(2):
        one, _ = gae(rewards[:, b:b + 1], values[:, b:b + 1], terminated[:, b:b + 1],
                     truncated[:, b:b + 1], bootstrap[:, b:b + 1], 0.99, 0.95)
        np.testing.assert_allclose(both[:, b], one[:, 0])


# --- batches ----------------------------------------------------------------------------------


def zero_critic(obs_dim):
    critic = ValueFunction(obs_dim, hidden_sizes=(4,))
    for p in critic.parameters():
        torch.nn.init.zeros_(p)
    return critic


def make_batch(num_steps, num_envs, obs_dim=3, act_dim=2, goal_dim=2, seed=0, reward_rows=(),
               terminated_rows=(), truncated_rows=()):
    rng = np.random.default_rng(seed)
    rows = num_steps * num_envs
    rewards = np.zeros(rows, np.float32)
    rewards[list(reward_rows)] = 1
    terminated = np.zeros(rows, np.uint8)
    terminated[list(terminated_rows)] = 1
    truncated = np.zeros(rows, np.uint8)
    truncated[list(truncated_rows)] = 1
    last = np.arange((num_steps - 1) * num_envs, rows)
    bootstrap_rows = np.union1d(np.flatnonzero(truncated & ~terminated), last[terminated[last] == 0])
    return ExperienceBatch(
        num_steps=num_steps, num_envs=num_envs, obs_dim=obs_dim, act_dim=act_dim, goal_dim=goal_dim,
        observations=rng.normal(size=rows * obs_dim).astype(np.float32),
        actions=rng.normal(size=rows * act_dim).astype(np.float32),
        log_probs=np.zeros(rows, np.float32), rewards=rewards, terminated=terminated, truncated=truncated,
        achieved_goals=rng.normal(size=rows * goal_dim).astype(np.float32),
        bootstrap_rows=bootstrap_rows.astype(np.uint32),
        bootstrap_observations=rng.normal(size=bootstrap_rows.size * obs_dim).astype(np.float32),
    )


def test_compute_samples_reads_the_time_major_layout():
    # 3 steps x 2 envs: env 1 reaches its goal at t = 2 (row 2 * 2 + 1 = 5); V = 0.
    batch = make_batch(3, 2, reward_rows=[5], terminated_rows=[5])
    samples = compute_samples(batch, zero_critic(3), gamma=0.5, lam=1.0)
    # Env 1's rows 1, 3, 5 get 0.25, 0.5, 1; env 0 never sees a reward.
    np.testing.assert_allclose(samples.advantages.numpy(), [0, 0.25, 0, 0.5, 0, 1.0], atol=1e-7)


def test_several_batches_equal_separate_batches_and_stacking():
    a = make_batch(4, 2, seed=1, reward_rows=[3], terminated_rows=[3], truncated_rows=[4])
    b = make_batch(4, 3, seed=2, reward_rows=[7], terminated_rows=[7])
    c = make_batch(2, 1, seed=3)
    critic = ValueFunction(3, hidden_sizes=(8,))
    together = compute_samples([a, b, c], critic, 0.9, 0.9)
    separate = [compute_samples(x, critic, 0.9, 0.9).advantages for x in (a, b, c)]
    torch.testing.assert_close(together.advantages, torch.cat(separate))
    # Same num_steps: stacking along the env axis gives the same per-env advantages.
    stacked = compute_samples(stack_envs([as_experience_batch(a), as_experience_batch(b)]), critic, 0.9, 0.9)
    grid = stacked.advantages.reshape(4, 5)
    torch.testing.assert_close(grid[:, :2].reshape(-1), separate[0])
    torch.testing.assert_close(grid[:, 2:].reshape(-1), separate[1])


def test_missing_bootstrap_observation_is_rejected():
    batch = make_batch(3, 1, truncated_rows=[1])._replace(bootstrap_rows=np.array([2], np.uint32),
                                                          bootstrap_observations=np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="row 1"):
        as_experience_batch(batch)


# --- conjugate gradient and Fisher-vector product ----------------------------------------------


def test_conjugate_gradient_solves_spd_system():
    matrix = torch.tensor([[4.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 2.0]], dtype=torch.float64)
    b = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    x = conjugate_gradient(lambda v: matrix @ v, b, iters=10)
    np.testing.assert_allclose(x.numpy(), np.linalg.solve(matrix.numpy(), b.numpy()), atol=1e-10)
    np.testing.assert_allclose((matrix @ x).numpy(), b.numpy(), atol=1e-10)


def explicit_fisher(actor, obs):
    """Closed-form Gaussian Fisher: mean block J^T diag(1/sigma^2) J averaged, log-std block 2 I."""
    names = [name for name, _ in actor.named_parameters()]
    shapes = [p.shape for p in actor.parameters()]
    sizes = [p.numel() for p in actor.parameters()]
    theta = flat_params(list(actor.parameters())).double()
    actor.mean.double()

    def mean_of(flat):
        params, offset = {}, 0
        for name, shape, size in zip(names, shapes, sizes):
            if name.startswith("mean."):
                params[name[len("mean."):]] = flat[offset:offset + size].reshape(shape)
            offset += size
        return functional_call(actor.mean, params, (obs.double(),))

    jacobian = torch.autograd.functional.jacobian(mean_of, theta)  # (n, act_dim, params)
    inv_var = torch.exp(-2 * actor.log_std.double().detach())
    fisher = torch.einsum("nap,a,naq->pq", jacobian, inv_var, jacobian) / obs.shape[0]
    # Index of the log-std entries in the flat vector (its position in parameters() order).
    offsets = np.cumsum([0] + sizes)
    position = names.index("log_std")
    idx = torch.arange(int(offsets[position]), int(offsets[position + 1]))
    fisher[idx, idx] += 2.0  # d^2 KL / d log_std^2 = 2 per dimension; no mean/log-std cross terms
    actor.float()
    return fisher


def test_fisher_vector_product_equals_explicit_fisher_times_vector():
    torch.manual_seed(0)
    actor = GaussianActor(obs_dim=2, act_dim=2, hidden_sizes=(3,), init_log_std=-0.3)
    with torch.no_grad():
        actor.mean[-1].weight.normal_()  # undo the small init so every block of F is non-trivial
        actor.log_std.copy_(torch.tensor([-0.3, 0.2]))
    obs = torch.randn(7, 2)
    fisher = explicit_fisher(actor, obs)
    n = fisher.shape[0]
    for seed in range(3):
        v = torch.randn(n, generator=torch.Generator().manual_seed(seed))
        got = fisher_vector_product(actor, obs, v, damping=0.1).double()
        torch.testing.assert_close(got, fisher @ v.double() + 0.1 * v.double(), atol=1e-5, rtol=1e-4)


def kl_hessian(actor, obs):
    """The Hessian of the mean KL(pi_old || pi_theta) at theta = theta_old, by autograd twice (TRPO's definition)."""
    names = [name for name, _ in actor.named_parameters()]
    shapes = [p.shape for p in actor.parameters()]
    sizes = [p.numel() for p in actor.parameters()]
    theta = flat_params(list(actor.parameters())).double()
    actor.double()
    with torch.no_grad():
        old = actor.distribution(obs.double())

    def kl_at(flat):
        params = dict(zip(names, (chunk.reshape(shape) for chunk, shape in zip(flat.split(sizes), shapes))))
        mean = functional_call(actor.mean, {k[len("mean."):]: v for k, v in params.items() if k.startswith("mean.")},
                               (obs.double(),))
        new = torch.distributions.Normal(mean, params["log_std"].exp().expand_as(mean))
        return torch.distributions.kl_divergence(old, new).sum(-1).mean()

    hessian = torch.autograd.functional.hessian(kl_at, theta)
    actor.float()
    return hessian


def test_fisher_vector_product_equals_the_kl_hessian_for_deeper_nets():
    """Two hidden layers and several action dimensions, as the paper's policy (and the ant's 8 actions)."""
    torch.manual_seed(1)
    actor = GaussianActor(obs_dim=4, act_dim=3, hidden_sizes=(5, 4))
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.5 * torch.randn_like(p))
    obs = torch.randn(11, 4)
    hessian = kl_hessian(actor, obs)
    for seed in range(3):
        v = torch.randn(hessian.shape[0], generator=torch.Generator().manual_seed(seed))
        got = fisher_vector_product(actor, obs, v, damping=0.05).double()
        torch.testing.assert_close(got, hessian @ v.double() + 0.05 * v.double(), atol=1e-5, rtol=1e-4)


def test_value_gradients_by_hand_equal_autograd():
    torch.manual_seed(2)
    critic = ValueFunction(obs_dim=5, hidden_sizes=(7, 6))
    obs, targets = torch.randn(33, 5), torch.randn(33)
    loss = ((critic(obs) - targets) ** 2).mean()
    expected = torch.autograd.grad(loss, list(critic.parameters()))
    linears = tanh_mlp_linears(critic.net, "critic")
    with torch.no_grad():
        got = squared_error_grads([layer.weight for layer in linears], [layer.bias for layer in linears], obs, targets)
    for grad, want in zip(got, expected):
        torch.testing.assert_close(grad, want, atol=1e-6, rtol=1e-5)


def test_scripted_value_fit_is_adam_step_by_step_bit_for_bit():
    # The reference: each minibatch's gradients into .grad, then torch's own fused Adam step.
    torch.manual_seed(4)
    critic = ValueFunction(obs_dim=6, hidden_sizes=(16, 8))
    obs, returns = torch.randn(700, 6), torch.randn(700)
    zeros = torch.zeros(700)
    samples = RolloutSamples(obs, zeros, zeros, zeros, returns, zeros, zeros, zeros)
    config = TRPOConfig(value_epochs=3, value_minibatch=128)  # 700 = 5 x 128 + 60: a short last minibatch
    reference = ValueFunction(obs_dim=6, hidden_sizes=(16, 8))
    reference.load_state_dict(critic.state_dict())
    optimizer, reference_optimizer = make_critic_optimizer(critic, config), make_critic_optimizer(reference, config)
    generator, reference_generator = torch.Generator().manual_seed(9), torch.Generator().manual_seed(9)
    linears = tanh_mlp_linears(reference.net, "critic")
    for _ in range(2):  # the second fit starts from the Adam state the first left
        fit_value(critic, optimizer, samples, config, generator)
        for _ in range(config.value_epochs):
            order = torch.randperm(700, generator=reference_generator)
            for start in range(0, 700, 128):
                rows = order[start:start + 128]
                with torch.no_grad():
                    grads = squared_error_grads([layer.weight for layer in linears],
                                                [layer.bias for layer in linears], obs[rows], returns[rows])
                for param, grad in zip(reference.parameters(), grads):
                    param.grad = grad
                reference_optimizer.step()
    for got, want in zip(critic.state_dict().values(), reference.state_dict().values()):
        assert torch.equal(got, want)
    got_state, want_state = optimizer.state_dict()["state"], reference_optimizer.state_dict()["state"]
    assert got_state.keys() == want_state.keys() and float(got_state[0]["step"]) == 2 * 3 * 6
    for index in got_state:
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(got_state[index][name], want_state[index][name])
    with pytest.raises(TypeError, match="fused"):
        fit_value(critic, torch.optim.SGD(critic.parameters(), lr=0.1), samples, config)


def test_fisher_kernel_equals_the_autograd_fisher_vector_product():
    """kernels.make_fisher_vector_product against trpo's plain one (autograd twice), on the paper's actor."""
    torch.manual_seed(5)
    actor = GaussianActor(obs_dim=6, act_dim=3)
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.3 * torch.randn_like(p))
    obs = torch.randn(64, 6)
    kernel = make_fisher_vector_product(actor, obs, 0.1)
    reference = make_autograd_fisher_vector_product(actor, obs, 0.1)
    for seed in range(3):
        v = torch.randn(sum(p.numel() for p in actor.parameters()), generator=torch.Generator().manual_seed(seed))
        torch.testing.assert_close(kernel(v), reference(v), atol=1e-5, rtol=1e-4)


def test_kernels_and_autograd_give_the_same_trpo_update():
    """TRPOConfig(kernels=False) runs the plain autograd paths: the same policy and critic within float error."""
    task_obs, task_act = 5, 2
    successes = list(range(3, 320, 7))
    batch = make_batch(40, 8, obs_dim=task_obs, act_dim=task_act, seed=6, reward_rows=successes,
                       terminated_rows=successes)
    results = []
    for kernels in (True, False):
        torch.manual_seed(7)
        actor, critic = GaussianActor(task_obs, task_act), ValueFunction(task_obs)
        initial_actor = {name: value.clone() for name, value in actor.state_dict().items()}
        config = TRPOConfig(kernels=kernels, value_epochs=2, value_minibatch=64)
        stats = trpo_update(actor, critic, make_critic_optimizer(critic, config), batch, config,
                            torch.Generator().manual_seed(8))
        results.append((actor.state_dict(), critic.state_dict(), stats))
    (actor_k, critic_k, stats_k), (actor_a, critic_a, stats_a) = results
    # float32 rounding of the two Fisher products differs (1e-7 relative); ten CG steps amplify it to ~1e-5.
    for name in actor_k:
        torch.testing.assert_close(actor_k[name], actor_a[name], atol=1e-4, rtol=1e-3)
    for name in critic_k:
        torch.testing.assert_close(critic_k[name], critic_a[name], atol=1e-4, rtol=1e-3)
    moved = max(float((actor_k[name] - before).abs().max()) for name, before in initial_actor.items())
    assert moved > 1e-3  # the step is far larger than the tolerance: a real comparison
    assert stats_k["train/line_search_success"] == stats_a["train/line_search_success"]
    assert abs(stats_k["train/value_loss"] - stats_a["train/value_loss"]) < 1e-5 * max(1.0, stats_a["train/value_loss"])


def test_hand_differentiated_parts_refuse_other_networks():
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 1))
    with pytest.raises(TypeError, match="tanh MLP"):
        tanh_mlp_linears(net, "the critic")


# --- line search and the update ---------------------------------------------------------------


def test_line_search_restores_parameters_when_no_step_is_accepted():
    weight = torch.nn.Parameter(torch.tensor([1.0, -2.0]))
    before = weight.detach().clone()
    calls = []

    def evaluate():  # every candidate breaks the trust region
        calls.append(weight.detach().clone())
        return 5.0, 1.0

    result = line_search([weight], torch.tensor([1.0, 1.0]), evaluate, old_objective=0.0, max_kl=0.01,
                         max_backtracks=4, ratio=0.5)
    assert not result.accepted and result.step_fraction == 0.0
    assert torch.equal(weight.detach(), before)
    torch.testing.assert_close(torch.stack(calls), before + torch.tensor([[1.0], [0.5], [0.25], [0.125]]))


def test_line_search_takes_the_first_acceptable_step():
    weight = torch.nn.Parameter(torch.tensor([0.0]))

    def evaluate():  # objective = w, KL = w^2: w = 1 and 0.5 break KL 0.3, 0.25 is accepted
        w = float(weight)
        return w, w * w

    result = line_search([weight], torch.tensor([1.0]), evaluate, 0.0, max_kl=0.1, max_backtracks=5,
                         ratio=0.5)
    assert result.accepted and result.backtracks == 2 and result.step_fraction == 0.25
    assert float(weight.detach()) == 0.25


def gaussian_kl(mu_old, std_old, mu_new, std_new):
    """KL(old || new) of diagonal Gaussians summed over dims, by the textbook formula."""
    return (torch.log(std_new / std_old) + (std_old ** 2 + (mu_old - mu_new) ** 2) / (2 * std_new ** 2)
            - 0.5).sum(-1).mean()


def test_trpo_update_step_satisfies_kl_bound_and_improves_surrogate():
    torch.manual_seed(0)
    batch = make_batch(50, 4, obs_dim=3, act_dim=2, seed=5, reward_rows=range(0, 200, 7),
                       terminated_rows=range(0, 200, 7))
    actor = GaussianActor(3, 2)
    critic = ValueFunction(3)
    obs = torch.from_numpy(batch.observations.reshape(-1, 3))
    with torch.no_grad():
        mu_old, std_old = actor.mean(obs).clone(), actor.log_std.exp().clone()
        log_std_old = actor.log_std.clone()
    config = TRPOConfig(max_kl=0.01)
    stats = trpo_update(actor, critic, make_critic_optimizer(critic, config), batch, config,
                        generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        kl = gaussian_kl(mu_old, std_old.expand_as(mu_old), actor.mean(obs),
                         actor.log_std.exp().expand_as(mu_old))
    assert stats["train/line_search_success"] == 1.0
    assert 0 < float(kl) <= config.max_kl
    assert stats["train/kl"] == pytest.approx(float(kl), rel=1e-4)
    assert stats["train/surrogate_improvement"] > 0
    assert not torch.equal(actor.log_std, log_std_old)  # the log-std moves inside the trust region
    for name in ("train/kl", "train/surrogate", "train/entropy", "train/line_search_success",
                 "train/explained_variance", "train/value_loss"):
        assert np.isfinite(stats[name]), name


@pytest.mark.parametrize("kernels", [True, False], ids=["kernels", "autograd"])
def test_learn_std_false_keeps_the_log_std_and_still_steps_the_mean(kernels):
    batch = make_batch(50, 4, obs_dim=3, act_dim=2, seed=5, reward_rows=range(0, 200, 7),
                       terminated_rows=range(0, 200, 7))
    torch.manual_seed(0)
    actor, critic = GaussianActor(3, 2, init_log_std=-0.5), ValueFunction(3)
    mean_before = [p.detach().clone() for p in actor.mean.parameters()]
    config = TRPOConfig(max_kl=0.01, learn_std=False, kernels=kernels)
    stats = trpo_update(actor, critic, make_critic_optimizer(critic, config), batch, config,
                        generator=torch.Generator().manual_seed(0))
    assert stats["train/line_search_success"] == 1.0 and 0 < stats["train/kl"] <= config.max_kl
    assert torch.equal(actor.log_std.detach(), torch.full((2,), -0.5))  # bit for bit
    assert max(float((p.detach() - q).abs().max()) for p, q in zip(actor.mean.parameters(), mean_before)) > 1e-3


def test_flat_params_round_trip_and_flat_grad_zeros_for_unused():
    a = torch.nn.Parameter(torch.ones(2, 2))
    b = torch.nn.Parameter(torch.zeros(3))
    flat = torch.arange(7, dtype=torch.float32)
    set_flat_params([a, b], flat)
    assert torch.equal(flat_params([a, b]), flat)
    grad = flat_grad((a * 3).sum(), [a, b])
    assert torch.equal(grad, torch.tensor([3.0, 3, 3, 3, 0, 0, 0]))


def test_numpy_actor_acts_with_the_torch_actors_distribution():
    torch.manual_seed(3)
    actor = GaussianActor(obs_dim=5, act_dim=3, init_log_std=-0.4)
    with torch.no_grad():
        actor.mean[-1].weight.normal_()  # a mean that depends on the observation
    policy = NumpyActor(actor)
    obs = np.random.default_rng(0).normal(size=(20_000, 5)).astype(np.float32)
    actions, log_probs = policy.act(obs, np.random.default_rng(1))
    assert actions.dtype == np.float32 and log_probs.dtype == np.float32 and actions.shape == (20_000, 3)
    with torch.no_grad():
        mean = actor.mean(torch.from_numpy(obs)).numpy()
        torch_log_probs = actor.log_prob(torch.from_numpy(obs), torch.from_numpy(actions)).numpy()
    np.testing.assert_allclose(log_probs, torch_log_probs, atol=1e-4)  # what the learner recomputes
    np.testing.assert_allclose(policy.mean(obs), mean, atol=1e-5)
    noise = (actions - mean) / np.exp(-0.4)
    assert np.all(np.abs(noise.mean(axis=0)) < 0.03) and np.all(np.abs(noise.std(axis=0) - 1) < 0.03)
    deterministic, deterministic_log_probs = policy.act(obs, np.random.default_rng(1), deterministic=True)
    np.testing.assert_allclose(deterministic, mean, atol=1e-5)
    with torch.no_grad():
        expected = actor.log_prob(torch.from_numpy(obs[:5]), torch.from_numpy(deterministic[:5])).numpy()
    np.testing.assert_allclose(deterministic_log_probs[:5], expected, atol=1e-4)


def test_anchor_actor_is_glorot_uniform_without_output_scaling_and_round_trips():
    """rllab's GaussianMLPPolicy as the anchor's point mass builds it: (64, 64) tanh, Glorot weights, zero biases."""
    torch.manual_seed(0)
    actor = GaussianActor(obs_dim=6, act_dim=2, hidden_sizes=ANCHOR_HIDDEN_SIZES, init="glorot")
    linears = [layer for layer in actor.mean if isinstance(layer, torch.nn.Linear)]
    assert [(layer.in_features, layer.out_features) for layer in linears] == [(6, 64), (64, 64), (64, 2)]
    for layer in linears:
        bound = math.sqrt(6.0 / (layer.in_features + layer.out_features))
        weight = layer.weight.detach()
        assert weight.abs().max() <= bound and weight.abs().max() > 0.9 * bound  # spread over the whole range
        assert torch.all(layer.bias == 0)
    # No x0.01 on the output layer: its weights' std is Glorot's bound / sqrt(3), not a hundredth of it.
    output = linears[-1].weight.detach()
    assert output.std() > 0.5 * math.sqrt(6.0 / 66) / math.sqrt(3)
    paper = GaussianActor(obs_dim=6, act_dim=2)
    assert paper.mean[-1].weight.detach().abs().max() < 0.01
    restored, version = actor_from_bytes(actor_to_bytes(actor, version=3))
    assert version == 3 and restored.hidden_sizes == (64, 64)
    for a, b in zip(actor.state_dict().values(), restored.state_dict().values()):
        torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="actor init"):
        GaussianActor(6, 2, init="he")
