"""A frozen numpy copy of the actor, for acting in the sims without torch.

Shard processes import this and not `policy` (torch): they start in a fraction of a second.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from goid_curriculum.common.policy import GaussianActor


class NumpyActor:
    """A frozen numpy copy of a GaussianActor for acting on a batch of copies every control step.

    The same distribution as `GaussianActor.act`, in float32, at a few microseconds per call where
    torch's per-op overhead costs about 100 (a collect acts 400 times per point-mass update).
    """

    def __init__(self, actor: GaussianActor):
        linears = [layer for layer in actor.mean if hasattr(layer, "weight")]  # the nn.Linear layers
        self.weights = [layer.weight.detach().numpy().T.astype(np.float32) for layer in linears]
        self.biases = [layer.bias.detach().numpy().astype(np.float32) for layer in linears]
        self.log_std = actor.log_std.detach().numpy().astype(np.float32)
        self.std = np.exp(self.log_std)
        self.act_dim = actor.act_dim
        # log N(a; mean, std) = -|noise|^2 / 2 - this, with noise = (a - mean) / std.
        log_normaliser = self.log_std.sum(dtype=np.float64) + 0.5 * self.act_dim * math.log(2 * math.pi)
        self.log_normaliser = np.float32(log_normaliser)

    def mean(self, obs: np.ndarray) -> np.ndarray:
        """Mean actions (B, act_dim) float32 for observations (B, obs_dim)."""
        hidden = np.asarray(obs, dtype=np.float32)
        for weight, bias in zip(self.weights[:-1], self.biases[:-1]):
            hidden = hidden @ weight
            hidden += bias
            np.tanh(hidden, out=hidden)
        mean = hidden @ self.weights[-1]
        mean += self.biases[-1]
        return mean

    def act(self, obs: np.ndarray, rng: np.random.Generator, deterministic: bool = False
            ) -> tuple[np.ndarray, np.ndarray]:
        """Sampled (or, deterministic, mean) actions (B, act_dim) and their log-probabilities (B,)."""
        mean = self.mean(obs)
        if deterministic:
            return mean, np.full(len(mean), -self.log_normaliser, dtype=np.float32)
        noise = rng.standard_normal(mean.shape, dtype=np.float32)
        log_prob = np.square(noise).sum(axis=1)
        log_prob *= -0.5
        log_prob -= self.log_normaliser
        noise *= self.std
        mean += noise
        return mean, log_prob
