"""Trust Region Policy Optimization with Generalized Advantage Estimation, as small pure functions.

The learner of the GOID paper's appendix A: TRPO (Schulman et al. 2015, https://arxiv.org/abs/1502.05477)
with GAE (Schulman et al. 2016, https://arxiv.org/abs/1506.02438), gamma 0.998, lambda 0.995, max KL 0.01.
Reads top to bottom: the math (GAE, flat parameters, conjugate gradient, Fisher-vector product, line
search), the config, then `trpo_update`, which runs them in order. No ROS here. The Fisher-vector
product and the value fit are written here with autograd, as the papers define them; the fast
versions training uses by default (`TRPOConfig.kernels`) are in `learner_node/kernels.py`, tested
equal to these.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from goid_curriculum.common.experience import ExperienceBatch, as_experience_batch
from goid_curriculum.common.policy import GaussianActor
from learner_node import VALUE_BASELINES, kernels
from learner_node.critic import LinearFeatureBaseline, ValueFunction

# ---------------------------------------------------------------------------------------------
# Generalized Advantage Estimation
# ---------------------------------------------------------------------------------------------


def gae(rewards: np.ndarray, values: np.ndarray, terminated: np.ndarray, truncated: np.ndarray,
        bootstrap_values: np.ndarray, gamma: float = 0.998, lam: float = 0.995, bootstrap_timeouts: bool = True
        ) -> tuple[np.ndarray, np.ndarray]:
    """Generalized Advantage Estimation (Schulman et al. 2016, https://arxiv.org/abs/1506.02438, eq. 16).

    All arrays are time-major, shape (num_steps, num_envs). `values[t, b]` is V(s_t) of env b.
    `bootstrap_values[t, b]` is V(s_{t+1}) where the episode goes on but the env's next row is not its
    successor: at truncations (time limit) and at the batch's last step; it is ignored elsewhere.
    A terminated step has no successor value (the sparse reward episode ended there); a truncated one
    is bootstrapped, so a time limit is not mistaken for the end of the task. `bootstrap_timeouts`
    False counts a time limit as the end (value 0 after it), as rllab's sampler does for every path's
    last step; a batch cut inside an episode is bootstrapped either way.
    Returns (advantages, returns) with returns = advantages + values (the lambda-returns), float64.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    terminated = np.asarray(terminated, dtype=bool)
    truncated = np.asarray(truncated, dtype=bool)
    bootstrap_values = np.asarray(bootstrap_values, dtype=np.float64)
    num_steps = rewards.shape[0]

    next_values = np.empty_like(values)
    next_values[:-1] = values[1:]
    next_values[-1] = bootstrap_values[-1]
    next_values = np.where(truncated, bootstrap_values if bootstrap_timeouts else 0.0, next_values)
    next_values = np.where(terminated, 0.0, next_values)
    # The advantage recursion runs on only while the env's next row continues the same episode.
    continues = ~(terminated | truncated)
    continues[-1] = False

    deltas = rewards + gamma * next_values - values
    advantages = np.zeros_like(values)
    running = np.zeros(values.shape[1:], dtype=np.float64)
    for t in reversed(range(num_steps)):
        running = deltas[t] + gamma * lam * continues[t] * running
        advantages[t] = running
    return advantages, advantages + values


def explained_variance(predicted: torch.Tensor, target: torch.Tensor) -> float:
    """1 - Var(target - predicted) / Var(target): 1 is a perfect value function, 0 a constant one."""
    variance = target.var()
    if variance.item() == 0:
        return float("nan")
    return float(1.0 - (target - predicted).var() / variance)


# ---------------------------------------------------------------------------------------------
# Flat parameter vectors
# ---------------------------------------------------------------------------------------------


def flat_params(params: Sequence[torch.Tensor]) -> torch.Tensor:
    """All parameters as one detached vector, in order (the TRPO search space, Schulman et al. 2015)."""
    return torch.cat([p.detach().reshape(-1) for p in params])


def set_flat_params(params: Sequence[torch.Tensor], flat: torch.Tensor) -> None:
    """Write a vector made by `flat_params` back into the parameters, in place."""
    offset = 0
    with torch.no_grad():
        for p in params:
            count = p.numel()
            p.copy_(flat[offset : offset + count].view_as(p))
            offset += count
    if offset != flat.numel():
        raise ValueError(f"flat vector has {flat.numel()} values, parameters need {offset}")


def flat_grad(output: torch.Tensor, params: Sequence[torch.Tensor], create_graph: bool = False,
              retain_graph: bool | None = None) -> torch.Tensor:
    """Gradient d output / d params as one vector; parameters that do not affect the output get zeros."""
    grads = torch.autograd.grad(output, list(params), create_graph=create_graph, retain_graph=retain_graph,
                                allow_unused=True)
    return torch.cat([(torch.zeros_like(p) if g is None else g).reshape(-1) for g, p in zip(grads, params)])


# ---------------------------------------------------------------------------------------------
# Natural gradient: conjugate gradient on Fisher-vector products
# ---------------------------------------------------------------------------------------------


def conjugate_gradient(Avp: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, iters: int = 10,
                       residual_tol: float = 1e-10) -> torch.Tensor:
    """Solve A x = b for symmetric positive-definite A given only x -> A x (Schulman et al. 2015, app. C).

    Hestenes-Stiefel conjugate gradient from x = 0; stops after `iters` steps or once the squared
    residual falls below `residual_tol`. TRPO uses it to get F^-1 g without forming the Fisher F.
    """
    x = torch.zeros_like(b)
    residual = b.clone()
    direction = b.clone()
    residual_sq = residual @ residual
    for _ in range(iters):
        if residual_sq <= residual_tol:
            break
        a_direction = Avp(direction)
        alpha = residual_sq / (direction @ a_direction)
        x += alpha * direction
        residual -= alpha * a_direction
        new_residual_sq = residual @ residual
        direction = residual + (new_residual_sq / residual_sq) * direction
        residual_sq = new_residual_sq
    return x


def fisher_vector_product(actor: GaussianActor, obs: torch.Tensor, v: torch.Tensor,
                          damping: float = 0.0) -> torch.Tensor:
    """(F + damping I) v for one vector v (Schulman et al. 2015, app. C.1) by the hand-written kernel."""
    return kernels.make_fisher_vector_product(actor, obs, damping)(v)


def make_autograd_fisher_vector_product(actor: GaussianActor, obs: torch.Tensor, damping: float
                                        ) -> Callable[[torch.Tensor], torch.Tensor]:
    """The map v -> (F + damping I) v by autograd twice (Pearlmutter's trick): TRPO's definition.

    F is the Hessian of the mean KL(pi_old || pi_theta) at theta = theta_old (the Fisher information
    of the policy): differentiate the KL once keeping the graph, then its product with v.
    `kernels.make_fisher_vector_product` computes the same matrix written out for the tanh MLP.
    """
    params = list(actor.parameters())
    with torch.no_grad():
        old = actor.distribution(obs)
    kl = torch.distributions.kl_divergence(old, actor.distribution(obs)).sum(-1).mean()
    kl_gradient = flat_grad(kl, params, create_graph=True)

    def fisher_vector_product(v: torch.Tensor) -> torch.Tensor:
        return flat_grad(kl_gradient @ v, params, retain_graph=True).detach() + damping * v

    return fisher_vector_product


# ---------------------------------------------------------------------------------------------
# Backtracking line search
# ---------------------------------------------------------------------------------------------


class LineSearchResult(NamedTuple):
    """Outcome of `line_search`; on failure the parameters are back at their old values."""

    accepted: bool
    backtracks: int  # step halvings (by `ratio`) tried before acceptance, or all of them on failure
    step_fraction: float  # fraction of the full step taken, 0 on failure
    objective: float  # surrogate at the final parameters
    kl: float  # mean KL(old || final), 0 on failure


def line_search(params: Sequence[torch.Tensor], full_step: torch.Tensor,
                evaluate: Callable[[], tuple[float, float]], old_objective: float, max_kl: float,
                max_backtracks: int = 10, ratio: float = 0.8) -> LineSearchResult:
    """Backtracking line search on the full natural-gradient step (Schulman et al. 2015, section 6).

    Tries theta_old + ratio^i * full_step for i = 0 .. max_backtracks - 1 and accepts the first that
    improves the surrogate and keeps the mean KL within `max_kl`. `evaluate()` returns
    (surrogate, kl) at the current parameters. When no step is accepted the parameters are restored.
    """
    old = flat_params(params)
    for i in range(max_backtracks):
        fraction = ratio**i
        set_flat_params(params, old + fraction * full_step)
        with torch.no_grad():
            objective, kl = evaluate()
        if np.isfinite(objective) and np.isfinite(kl) and kl <= max_kl and objective > old_objective:
            return LineSearchResult(True, i, fraction, float(objective), float(kl))
    set_flat_params(params, old)
    return LineSearchResult(False, max_backtracks, 0.0, float(old_objective), 0.0)


# ---------------------------------------------------------------------------------------------
# Config and samples
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TRPOConfig:
    """TRPO + GAE hyperparameters; defaults from the GOID paper's appendix A where it gives them."""

    gamma: float = 0.998  # discount (paper)
    lam: float = 0.995  # GAE lambda (paper)
    bootstrap_timeouts: bool = True  # a time limit's next value from the critic; False: 0 (rllab's sampler)
    max_kl: float = 0.01  # trust region: mean KL(old || new) per step (paper)
    cg_iters: int = 10  # conjugate gradient iterations (paper)
    cg_damping: float = 0.1  # added to the Fisher's diagonal for a well-conditioned solve
    cg_residual_tol: float = 1e-10  # CG stops early below this squared residual
    fisher_subsample: int = 5  # Fisher-vector products on every k-th sample (OpenAI baselines' 5)
    line_search_backtracks: int = 10  # step shrinkages tried before giving up (and restoring)
    line_search_ratio: float = 0.8  # each backtrack multiplies the step by this
    normalize_advantages: bool = True  # zero mean, unit std advantages per update
    learn_std: bool = True  # False: the log-std stays at its initial value (the anchor's point mass, learn_std False)
    value_lr: float = 3e-3  # Adam learning rate of the value function
    value_epochs: int = 5  # passes over the batch fitting V to the lambda-returns each update
    value_minibatch: int = 1024  # samples per Adam step of the value fit
    kernels: bool = True  # the hand-written kernels (learner_node/kernels.py); False: plain autograd, the reference
    value_baseline: str = "mlp"  # the critic: "mlp" (ValueFunction) or "linear" (rllab's LinearFeatureBaseline)

    def __post_init__(self) -> None:
        checks = {
            "gamma": 0 < self.gamma <= 1, "lam": 0 <= self.lam <= 1, "max_kl": self.max_kl > 0,
            "cg_iters": self.cg_iters >= 1, "cg_damping": self.cg_damping >= 0,
            "fisher_subsample": self.fisher_subsample >= 1,
            "line_search_backtracks": self.line_search_backtracks >= 1,
            "line_search_ratio": 0 < self.line_search_ratio < 1, "value_lr": self.value_lr > 0,
            "value_epochs": self.value_epochs >= 0, "value_minibatch": self.value_minibatch >= 1,
            "value_baseline": self.value_baseline in VALUE_BASELINES,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"TRPOConfig.{name}={getattr(self, name)!r} is out of range")


class RolloutSamples(NamedTuple):
    """Flat per-sample tensors for one update, advantages computed (SB3's RolloutBufferSamples)."""

    observations: torch.Tensor  # (n, obs_dim)
    actions: torch.Tensor  # (n, act_dim)
    log_probs: torch.Tensor  # (n,) log-probabilities stored by the acting sim
    advantages: torch.Tensor  # (n,) GAE, not normalised
    returns: torch.Tensor  # (n,) lambda-returns, the value function's regression targets
    values: torch.Tensor  # (n,) V(s) before this update's fit
    rewards: torch.Tensor  # (n,)
    episode_steps: torch.Tensor  # (n,) the sample's step in its episode (the linear baseline's time feature)


@torch.no_grad()
def compute_samples(batches: Any, critic: nn.Module, gamma: float, lam: float,
                    bootstrap_timeouts: bool = True) -> RolloutSamples:
    """GAE for one batch or a list of batches (one per sim node), each on its own time-major grid.

    Batches from different sim nodes may have different num_steps and num_envs, so advantages are
    computed per batch and only then are the rows concatenated. `critic(obs, episode_steps)` is a
    ValueFunction or a LinearFeatureBaseline; a bootstrap observation's step is its row's plus one.
    """
    if hasattr(batches, "num_steps"):  # one batch (itself a NamedTuple, so not tested as a tuple)
        batches = [batches]
    parts: list[tuple[np.ndarray, ...]] = []
    for raw in batches:
        batch: ExperienceBatch = as_experience_batch(raw)
        grid = (batch.num_steps, batch.num_envs)
        if batch.episode_steps.size:
            steps = batch.episode_steps
        elif isinstance(critic, LinearFeatureBaseline):
            raise ValueError("value_baseline linear needs episode_steps in the experience; the sim node "
                             "that sent this batch is older than the learner: update it")
        else:
            steps = np.zeros(batch.observations.shape[0], dtype=np.int64)
        values = critic(torch.from_numpy(batch.observations), torch.from_numpy(steps)).double().numpy()
        bootstrap_values = np.zeros(batch.observations.shape[0])
        if batch.bootstrap_rows.size:
            bootstrap_values[batch.bootstrap_rows] = critic(
                torch.from_numpy(batch.bootstrap_observations),
                torch.from_numpy(steps[batch.bootstrap_rows] + 1)).double().numpy()
        advantages, returns = gae(batch.rewards.reshape(grid), values.reshape(grid),
                                  batch.terminated.reshape(grid), batch.truncated.reshape(grid),
                                  bootstrap_values.reshape(grid), gamma, lam, bootstrap_timeouts)
        parts.append((batch.observations, batch.actions, batch.log_probs, advantages.reshape(-1),
                      returns.reshape(-1), values, batch.rewards, steps))
    columns = [np.concatenate(column) for column in zip(*parts)]
    return RolloutSamples(*(torch.as_tensor(c, dtype=torch.float32) for c in columns))


# ---------------------------------------------------------------------------------------------
# The update
# ---------------------------------------------------------------------------------------------


def trpo_update(actor: GaussianActor, critic: nn.Module, critic_optimizer: torch.optim.Optimizer | None,
                batch: Any, config: TRPOConfig = TRPOConfig(),
                generator: torch.Generator | None = None) -> dict[str, float]:
    """One TRPO update of the actor and one value-function fit from one collected batch.

    Trust Region Policy Optimization, Schulman et al. 2015 (https://arxiv.org/abs/1502.05477), with
    Generalized Advantage Estimation, Schulman et al. 2016 (https://arxiv.org/abs/1506.02438); the
    structure follows sb3-contrib's TRPO (https://sb3-contrib.readthedocs.io/en/master/modules/trpo.html).
    The three stages are also callable one by one (`compute_samples`, `policy_step`, `fit_value`):
    the learner node fits the value function while the sim nodes collect the next batch.

    :param actor: Gaussian policy; all its parameters, the log-std included, move inside the trust region.
    :param critic: value function V(s, g) (ValueFunction or LinearFeatureBaseline), fitted to the GAE
        lambda-returns after the policy step.
    :param critic_optimizer: optimiser over critic.parameters() (Adam, lr config.value_lr); None for
        the linear baseline, which is solved in closed form.
    :param batch: an ExperienceBatch (time-major, see goid_curriculum.common.experience) or a list of them, one per
        sim node; collected with exactly this actor's weights.
    :param config: gamma, lam (GAE); max_kl (trust region); cg_iters, cg_damping (natural gradient);
        line_search_backtracks, line_search_ratio (step acceptance); value_epochs, value_minibatch
        (value fit); normalize_advantages.
    :param generator: random source for the value fit's minibatch order (reproducible runs).
    :return: stats with stable names: train/kl, train/surrogate, train/entropy,
        train/line_search_success, train/explained_variance, train/value_loss, and more.
    """
    # Advantages by GAE over each batch's time-major grid, with the critic before its fit.
    samples = compute_samples(batch, critic, config.gamma, config.lam, config.bootstrap_timeouts)
    stats = policy_step(actor, samples, config)
    stats.update(fit_value(critic, critic_optimizer, samples, config, generator))
    return stats


def policy_step(actor: GaussianActor, samples: RolloutSamples, config: TRPOConfig = TRPOConfig()) -> dict[str, float]:
    """The TRPO step of the actor on one update's samples (surrogate, natural gradient, line search).

    Does not touch the critic: `samples` carry the advantages computed before its fit. Returns the
    policy's stats (train/kl, train/surrogate, train/entropy, train/line_search_success, ...).
    """
    obs, actions = samples.observations, samples.actions
    advantages = samples.advantages
    if config.normalize_advantages and advantages.numel() > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    params = list(actor.parameters())

    # Surrogate objective L(theta) = E[pi_theta(a|s) / pi_old(a|s) * A] and its gradient at theta_old.
    # One forward pass gives both pi_old (detached) and the graph of the gradient: at theta_old the
    # ratio is exp(0) = 1 and its gradient that of log pi, the same numbers as a separate no-grad pass.
    dist = actor.distribution(obs)
    log_prob = dist.log_prob(actions).sum(-1)
    old_log_prob = log_prob.detach()
    old_dist = torch.distributions.Normal(dist.loc.detach(), dist.scale.detach())
    # The sim acted with these weights, so its stored log-probs should match ours (a wiring check).
    log_prob_gap = float((old_log_prob - samples.log_probs).abs().mean())

    objective = (torch.exp(log_prob - old_log_prob) * advantages).mean()
    policy_gradient = flat_grad(objective, params)
    del dist, log_prob  # the graph is spent; free its activations before the Fisher products
    old_objective = float(objective.detach())
    # Log-std first in the flat layout; the Gaussian's Fisher has no mean/log-std cross block, so a zero
    # gradient there keeps the whole natural step off the log-std.
    if params[0] is not actor.log_std:
        raise TypeError("policy_step: actor.parameters() must start with the log-std")
    fixed_std = slice(0, 0 if config.learn_std else actor.log_std.numel())
    policy_gradient[fixed_std] = 0.0

    # Natural gradient direction s = F^-1 g by conjugate gradient on Fisher-vector products.
    make_fvp = kernels.make_fisher_vector_product if config.kernels else make_autograd_fisher_vector_product
    fvp = make_fvp(actor, obs[:: config.fisher_subsample], config.cg_damping)
    search_direction = conjugate_gradient(fvp, policy_gradient, config.cg_iters, config.cg_residual_tol)
    # Largest step along s with the quadratic KL model 1/2 s^T F s at the bound max_kl.
    s_f_s = float(search_direction @ fvp(search_direction))
    step_size = float(np.sqrt(2.0 * config.max_kl / s_f_s)) if s_f_s > 0 else 0.0
    full_step = step_size * search_direction
    full_step[fixed_std] = 0.0  # exactly, whatever CG's rounding
    expected_improvement = float(policy_gradient @ full_step)
    del fvp  # frees the stored activations before the line search

    # Backtracking line search; restores the old parameters when no step is accepted.
    def evaluate() -> tuple[float, float]:
        new_dist = actor.distribution(obs)  # one forward pass for both the surrogate and the KL
        ratio = torch.exp(new_dist.log_prob(actions).sum(-1) - old_log_prob)
        kl = torch.distributions.kl_divergence(old_dist, new_dist).sum(-1).mean()
        return float((ratio * advantages).mean()), float(kl)

    result = line_search(params, full_step, evaluate, old_objective, config.max_kl,
                         config.line_search_backtracks, config.line_search_ratio)
    with torch.no_grad():  # the std does not depend on the state, so neither does the entropy
        entropy = float(torch.distributions.Normal(0.0, actor.log_std.exp()).entropy().sum())
    return {
        "train/kl": result.kl,
        "train/surrogate": result.objective,
        "train/surrogate_improvement": result.objective - old_objective,
        "train/expected_improvement": expected_improvement,
        "train/entropy": entropy,
        "train/line_search_success": float(result.accepted),
        "train/line_search_backtracks": float(result.backtracks),
        "train/step_fraction": result.step_fraction,
        "train/explained_variance": explained_variance(samples.values, samples.returns),
        "train/policy_gradient_norm": float(policy_gradient.norm()),
        "train/std": float(actor.log_std.detach().exp().mean()),
        "train/advantage_mean": float(samples.advantages.mean()),
        "train/reward_mean": float(samples.rewards.mean()),
        "train/log_prob_gap": log_prob_gap,
        "train/samples": float(len(samples.returns)),
    }


def fit_value(critic: nn.Module, critic_optimizer: torch.optim.Optimizer | None, samples: RolloutSamples,
              config: TRPOConfig = TRPOConfig(), generator: torch.Generator | None = None) -> dict[str, float]:
    """Value-function regression on the samples' lambda-returns.

    The linear baseline is one ridge solve (`LinearFeatureBaseline.fit`). The MLP gets value_epochs
    passes of minibatch Adam; each epoch shuffles once and takes contiguous minibatches of the shuffled copy. With
    `config.kernels` the whole fit is one TorchScript call (`kernels.scripted_fit_value`: hand-written
    gradients and torch's fused Adam on the optimiser's own state, holding no GIL beside the sims);
    otherwise autograd and `optimizer.step()` per minibatch (`autograd_fit_epochs`, the reference).
    Returns train/value_loss (after) and train/value_loss_before.
    """
    obs, returns = samples.observations, samples.returns
    value_loss_before = float(((samples.values - returns) ** 2).mean())
    if isinstance(critic, LinearFeatureBaseline):
        critic.fit(obs, samples.episode_steps, returns)
    else:
        orders = [torch.randperm(len(returns), generator=generator) for _ in range(config.value_epochs)]
        if orders:
            fit = kernels.scripted_fit_value if config.kernels else autograd_fit_epochs
            fit(critic, critic_optimizer, obs, returns, orders, config.value_minibatch)
    with torch.no_grad():
        value_loss = float(((critic(obs, samples.episode_steps) - returns) ** 2).mean())
    return {"train/value_loss": value_loss, "train/value_loss_before": value_loss_before}


def autograd_fit_epochs(critic: ValueFunction, optimizer: torch.optim.Optimizer, obs: torch.Tensor,
                        returns: torch.Tensor, orders: list[torch.Tensor], minibatch: int) -> None:
    """The plain value fit: per minibatch, autograd of the mean squared error and one optimiser step."""
    for order in orders:
        for start in range(0, len(returns), minibatch):
            rows = order[start:start + minibatch]
            optimizer.zero_grad(set_to_none=True)
            ((critic(obs[rows]) - returns[rows]) ** 2).mean().backward()
            optimizer.step()


def make_critic_optimizer(critic: nn.Module, config: TRPOConfig) -> torch.optim.Adam | None:
    """The value function's Adam optimiser with the config's learning rate (None for the linear baseline).

    fused: one kernel per step for all parameters, the same update rule; ~20 % less value-fit time on CPU.
    """
    if isinstance(critic, LinearFeatureBaseline):
        return None
    return torch.optim.Adam(critic.parameters(), lr=config.value_lr, fused=True)
