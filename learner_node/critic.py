"""The critics: V(s, g) as a tanh MLP, or rllab's LinearFeatureBaseline; the learner's alone (sims never see them).

Both are called as `critic(observations, episode_steps)` and fitted to the lambda-returns after each
policy step (`trpo.fit_value`); the learner's `value_baseline` parameter picks one.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from goid_curriculum.common.policy import mlp
from learner_node import VALUE_BASELINES


class ValueFunction(nn.Module):
    """V(s, g): a separate tanh MLP, fitted by regression each update (Adam, `trpo.fit_value`)."""

    def __init__(self, obs_dim: int, hidden_sizes: tuple[int, ...] = (64, 64)):
        super().__init__()
        self.net = mlp(obs_dim, 1, tuple(hidden_sizes))

    def forward(self, obs: torch.Tensor, episode_steps: torch.Tensor | None = None) -> torch.Tensor:
        """Values, shape (batch,); the episode steps are not an input of this critic."""
        return self.net(obs).squeeze(-1)


class LinearFeatureBaseline(nn.Module):
    """rllab's LinearFeatureBaseline (rllab/baselines/linear_feature_baseline.py), on one update's samples.

    Features of a sample: o = the observation clipped to [-10, 10], o², t, t², t³ and 1, with
    t = episode step / 100. The fit is ridge least squares, (XᵀX + c I) w = Xᵀy with c = 1e-5,
    retried with c ten times larger (five tries in all) while the solution is not finite. Before
    its first fit it predicts 0, as rllab's does.
    """

    def __init__(self, obs_dim: int, reg_coeff: float = 1e-5):
        super().__init__()
        self.obs_dim, self.reg_coeff = obs_dim, float(reg_coeff)
        self.register_buffer("coefficients", torch.zeros(self.feature_count(obs_dim), dtype=torch.float64))

    @staticmethod
    def feature_count(obs_dim: int) -> int:
        """Columns of the feature matrix: 2 obs_dim + 4."""
        return 2 * obs_dim + 4

    @staticmethod
    def features(obs: torch.Tensor, episode_steps: torch.Tensor) -> torch.Tensor:
        """(n, 2 obs_dim + 4) float64: [o, o², t, t², t³, 1]."""
        # Written column block by column block into one array: 4-6x faster than clamp/cat in torch.
        o = obs.detach().numpy()
        n, d = o.shape
        x = np.empty((n, 2 * d + 4))
        np.clip(o, -10.0, 10.0, out=x[:, :d])
        np.multiply(x[:, :d], x[:, :d], out=x[:, d:2 * d])
        t = x[:, 2 * d]
        np.divide(episode_steps.detach().numpy(), 100.0, out=t)
        np.multiply(t, t, out=x[:, 2 * d + 1])
        np.multiply(x[:, 2 * d + 1], t, out=x[:, 2 * d + 2])
        x[:, 2 * d + 3] = 1.0
        return torch.from_numpy(x)

    def forward(self, obs: torch.Tensor, episode_steps: torch.Tensor | None = None) -> torch.Tensor:
        """Values, shape (batch,) float32."""
        if episode_steps is None:
            raise ValueError("the linear baseline needs each sample's episode step (ExperienceBatch.episode_steps)")
        return (self.features(obs, episode_steps) @ self.coefficients).float()

    @torch.no_grad()
    def fit(self, obs: torch.Tensor, episode_steps: torch.Tensor, returns: torch.Tensor) -> float:
        """Ridge fit of the coefficients to `returns`; returns the regulariser that gave a finite solution."""
        x = self.features(obs, episode_steps)
        # torch's matmul, so the learner's torch threads (not numpy's BLAS pool) do the n x k work.
        gram, moment = (x.T @ x).numpy(), (x.T @ returns.double()).numpy()
        reg_coeff = self.reg_coeff
        for _ in range(5):
            solution = np.linalg.lstsq(gram + reg_coeff * np.identity(gram.shape[0]), moment, rcond=None)[0]
            if np.all(np.isfinite(solution)):
                break
            reg_coeff *= 10
        self.coefficients.copy_(torch.from_numpy(solution))
        return reg_coeff


def make_critic(kind: str, obs_dim: int, hidden_sizes: tuple[int, ...] = (64, 64)) -> nn.Module:
    """The critic `value_baseline` names: 'mlp' (ValueFunction) or 'linear' (LinearFeatureBaseline)."""
    if kind == "mlp":
        return ValueFunction(obs_dim, hidden_sizes)
    if kind == "linear":
        return LinearFeatureBaseline(obs_dim)
    raise ValueError(f"value_baseline {kind!r} is unknown; choose one of {', '.join(VALUE_BASELINES)}")


def critic_kind(critic: nn.Module) -> str:
    """'mlp' or 'linear', the `value_baseline` name of a critic."""
    return "linear" if isinstance(critic, LinearFeatureBaseline) else "mlp"
