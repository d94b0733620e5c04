"""The actor network and the one weight format the sim and the learner share.

The actor is the Gaussian MLP policy of TRPO (Schulman et al. 2015, appendix A of the GOID paper):
two hidden layers of 32 tanh units and a state-independent log standard deviation. Weights travel
as safetensors bytes (on `/learner/policy` and in `/sim/collect` requests) with the architecture
and version in the safetensors metadata, so a reader needs nothing else to rebuild the network.
"""

from __future__ import annotations

import json

import torch
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors
from torch import nn

HIDDEN_SIZES = (32, 32)
ANCHOR_HIDDEN_SIZES = (64, 64)  # rllab-curriculum's maze_gan_algo.py GaussianMLPPolicy
# The actor's initial weights: "paper" torch's default Linear init with the last layer x0.01 (a policy close to
# zero-mean noise); "glorot" rllab's GaussianMLPPolicy: Glorot-uniform weights (gain 1), zero biases, no scaling.
ACTOR_INITS = ("paper", "glorot")
FORMAT = "goid_curriculum.actor.v1"


class PolicyFormatError(ValueError):
    """Bytes that are not an actor written by `actor_to_bytes`."""


def mlp(in_dim: int, out_dim: int, hidden_sizes: tuple[int, ...]) -> nn.Sequential:
    """A tanh MLP with a linear output layer."""
    layers: list[nn.Module] = []
    last = in_dim
    for size in hidden_sizes:
        layers += [nn.Linear(last, size), nn.Tanh()]
        last = size
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


class GaussianActor(nn.Module):
    """pi(a | s, g) = N(mu(s, g), diag(exp(log_std))^2); the log-std is a free parameter."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: tuple[int, ...] = HIDDEN_SIZES,
                 init_log_std: float = 0.0, init: str = "paper"):
        super().__init__()
        if init not in ACTOR_INITS:
            raise ValueError(f"actor init {init!r}: choose one of {', '.join(ACTOR_INITS)}")
        self.obs_dim, self.act_dim, self.hidden_sizes = obs_dim, act_dim, tuple(hidden_sizes)
        self.mean = mlp(obs_dim, act_dim, self.hidden_sizes)
        with torch.no_grad():
            if init == "glorot":
                for layer in self.mean:
                    if isinstance(layer, nn.Linear):
                        nn.init.xavier_uniform_(layer.weight)
                        layer.bias.zero_()
            else:  # a small last layer keeps the initial policy close to zero-mean noise
                self.mean[-1].weight.mul_(0.01)
                self.mean[-1].bias.zero_()
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        """The action distribution for a batch of observations (independent per dimension)."""
        mean = self.mean(obs)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Log-density of whole action vectors, shape (batch,)."""
        return self.distribution(obs).log_prob(actions).sum(-1)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, generator: torch.Generator | None = None,
            deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample actions and their log-probabilities for a batch of observations."""
        mean = self.mean(obs)
        std = self.log_std.exp().expand_as(mean)
        if deterministic:
            actions = mean
        else:
            actions = mean + std * torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        log_prob = torch.distributions.Normal(mean, std).log_prob(actions).sum(-1)
        return actions, log_prob


def actor_to_bytes(actor: GaussianActor, version: int = 0) -> bytes:
    """Serialise an actor to safetensors bytes carrying its architecture and version."""
    metadata = {
        "format": FORMAT,
        "obs_dim": str(actor.obs_dim),
        "act_dim": str(actor.act_dim),
        "hidden_sizes": json.dumps(list(actor.hidden_sizes)),
        "version": str(int(version)),
    }
    tensors = {name: t.detach().contiguous().cpu() for name, t in actor.state_dict().items()}
    return save_safetensors(tensors, metadata=metadata)


def actor_metadata(data: bytes) -> dict[str, str]:
    """The metadata of actor bytes, without building the network."""
    if len(data) < 8:
        raise PolicyFormatError(f"policy bytes too short ({len(data)} bytes); expected safetensors")
    header = safetensors_header(data)
    metadata = header.get("__metadata__") or {}
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        found = metadata.get("format") if isinstance(metadata, dict) else metadata
        raise PolicyFormatError(f"policy format {found!r} is not {FORMAT!r}")
    return metadata


def safetensors_header(data: bytes) -> dict:
    """The JSON header of safetensors bytes, a dict of tensor entries; PolicyFormatError for anything else."""
    header_len = int.from_bytes(data[:8], "little")
    if header_len <= 0 or 8 + header_len > len(data):
        raise PolicyFormatError("policy bytes are not safetensors (bad header length)")
    try:
        header = json.loads(data[8 : 8 + header_len])
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # RecursionError: nesting beyond Python's stack
        reason = "nested too deep" if isinstance(exc, RecursionError) else str(exc)
        raise PolicyFormatError(f"policy bytes are not safetensors ({reason})") from None
    if not isinstance(header, dict):
        raise PolicyFormatError(f"policy bytes are not safetensors (its header is a {type(header).__name__}, "
                                f"not an object)")
    return header


# The largest network a policy's bytes may ask for: checked before anything is built (a 6 KB header
# claiming two 16,384-unit layers would otherwise cost a gigabyte).
MAX_POLICY_DIM = 1024  # obs_dim, act_dim and each hidden layer
MAX_POLICY_LAYERS = 8


def actor_architecture(data: bytes) -> tuple[int, int, tuple[int, ...], int]:
    """(obs_dim, act_dim, hidden_sizes, version) of policy bytes, checked without building anything.

    The sizes must be within the limits and equal the tensor shapes in the header; PolicyFormatError otherwise.
    """
    metadata = actor_metadata(data)
    try:
        obs_dim, act_dim, version = int(metadata["obs_dim"]), int(metadata["act_dim"]), int(metadata["version"])
        hidden = json.loads(metadata["hidden_sizes"])
        if not isinstance(hidden, list) or not all(isinstance(h, int) and not isinstance(h, bool) for h in hidden):
            raise ValueError(f"hidden_sizes {metadata['hidden_sizes']!r} is not a list of integers")
    except (KeyError, ValueError, TypeError, RecursionError) as exc:  # metadata values are the sender's strings
        raise PolicyFormatError(f"policy metadata is incomplete or malformed ({type(exc).__name__}: {exc})") from None
    sizes = [obs_dim, act_dim, *hidden]
    if not 1 <= len(hidden) <= MAX_POLICY_LAYERS or not all(1 <= size <= MAX_POLICY_DIM for size in sizes):
        raise PolicyFormatError(f"policy architecture obs_dim {obs_dim}, act_dim {act_dim}, hidden_sizes {hidden} "
                                f"is outside the limits (1..{MAX_POLICY_LAYERS} hidden layers, every size "
                                f"1..{MAX_POLICY_DIM})")
    header = safetensors_header(data)
    widths = [obs_dim, *hidden, act_dim]
    expected = {"log_std": [act_dim]}
    for layer, (fan_in, fan_out) in enumerate(zip(widths[:-1], widths[1:])):
        expected[f"mean.{2 * layer}.weight"] = [fan_out, fan_in]
        expected[f"mean.{2 * layer}.bias"] = [fan_out]
    found = {name: entry.get("shape") if isinstance(entry, dict) else entry
             for name, entry in header.items() if name != "__metadata__"}
    if found != expected:
        raise PolicyFormatError(f"policy tensors {sorted(found)} do not have the shapes its metadata describes")
    return obs_dim, act_dim, tuple(hidden), version


def actor_from_bytes(data: bytes) -> tuple[GaussianActor, int]:
    """Rebuild an actor from `actor_to_bytes` output; returns (actor, version).

    Refuses (PolicyFormatError) an architecture beyond the limits or unlike its tensors, before
    building it, and weights that are not finite.
    """
    data = bytes(data)
    obs_dim, act_dim, hidden, version = actor_architecture(data)
    actor = GaussianActor(obs_dim, act_dim, hidden)
    try:
        actor.load_state_dict(load_safetensors(data))
    except Exception as exc:  # safetensors and torch raise several types for corrupt data
        raise PolicyFormatError(f"policy weights do not load: {exc}") from None
    bad = [name for name, tensor in actor.state_dict().items() if not torch.isfinite(tensor).all()]
    if bad:
        raise PolicyFormatError(f"policy weights are not finite (NaN or inf in {', '.join(bad)})")
    return actor, version
