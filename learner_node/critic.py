"""The critic: V(s, g) as a tanh MLP, the learner's alone (the sims never see it)."""

from __future__ import annotations

import torch
from torch import nn

from goid_curriculum.common.policy import mlp


class ValueFunction(nn.Module):
    """V(s, g): a separate tanh MLP, fitted by regression each update."""

    def __init__(self, obs_dim: int, hidden_sizes: tuple[int, ...] = (64, 64)):
        super().__init__()
        self.net = mlp(obs_dim, 1, tuple(hidden_sizes))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Values, shape (batch,)."""
        return self.net(obs).squeeze(-1)
