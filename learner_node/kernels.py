"""The learner's speed kernels: the tanh MLP differentiated by hand, the value fit's Adam loop in TorchScript.

`trpo.py` states the algorithm with autograd (its Fisher-vector product and value fit are the
reference); this module computes the same numbers faster, and `tests/test_trpo.py` checks each
against its autograd twin. A network is given as its Linear layers' weights and biases
(weights[i] is (out, in)); the hidden layers are tanh; any other shape raises TypeError.

- `make_fisher_vector_product`: forward-mode J v, then J^T w, with one forward pass's activations
  kept (3.7x faster products than autograd twice for the ant).
- `scripted_fit_value`: every minibatch's gradients by hand and torch's fused Adam kernel on the
  optimiser's own state (bit for bit `.grad` + `optimizer.step()`), as one TorchScript call.

`fit_epochs`, compiled by TorchScript (`scripted_fit_epochs`), runs a whole value fit (every
minibatch's gradients and torch's fused Adam kernel) in one call that holds no GIL: the learner
fits while the sims collect in the same process (`goid train`), and eager torch's GIL hand-off at
each of its ~2,500 small ops per fit made the fit 3x slower beside the sims' threads and slowed
them too. No `from __future__ import annotations` here: TorchScript reads these annotations.
"""

import functools
import warnings
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn

from goid_curriculum.common.policy import GaussianActor


def mlp_layer_inputs(weights: list[Tensor], biases: list[Tensor], x: Tensor) -> list[Tensor]:
    """The input of each Linear of a tanh MLP: x, then each hidden layer's tanh output."""
    inputs = [x]
    for index in range(len(weights) - 1):
        inputs.append(torch.tanh(torch.addmm(biases[index], inputs[-1], weights[index].t())))
    return inputs


def mlp_backward(weights: list[Tensor], inputs: list[Tensor], grad_out: Tensor) -> list[Tensor]:
    """Gradients of sum(grad_out * MLP(x)) for each layer's weight and bias, in parameter order."""
    grads: list[Tensor] = []
    for index in range(len(weights) - 1, -1, -1):
        grads.insert(0, grad_out.sum(0))
        grads.insert(0, grad_out.t() @ inputs[index])
        if index > 0:  # through the tanh whose output is this layer's input
            grad_out = (grad_out @ weights[index]) * (1.0 - inputs[index] * inputs[index])
    return grads


def squared_error_grads(weights: list[Tensor], biases: list[Tensor], obs: Tensor, targets: Tensor) -> list[Tensor]:
    """Gradients of mean((MLP(obs) - targets)^2) for each layer's weight and bias, in parameter order."""
    inputs = mlp_layer_inputs(weights, biases, obs)
    values = torch.addmm(biases[-1], inputs[-1], weights[-1].t())
    return mlp_backward(weights, inputs, (values - targets.unsqueeze(1)) * (2.0 / targets.shape[0]))


def fit_epochs(weights: list[Tensor], biases: list[Tensor], exp_avgs: list[Tensor],
               exp_avg_sqs: list[Tensor], steps: list[Tensor], obs: Tensor, targets: Tensor,
               orders: list[Tensor], minibatch: int, lr: float, beta1: float, beta2: float,
               eps: float) -> None:
    """Minibatch Adam on mean squared error, one epoch per permutation in `orders`, updating in place.

    Each epoch takes contiguous minibatches of the permuted samples. The update is torch.optim.Adam's
    with fused=True (the same step increment and kernel), on its state tensors, so the optimiser
    and a checkpoint of it stay valid.
    """
    params: list[Tensor] = []
    for index in range(len(weights)):
        params.append(weights[index])
        params.append(biases[index])
    count = targets.shape[0]
    for order in orders:
        shuffled_obs, shuffled_targets = obs[order], targets[order]
        for start in range(0, count, minibatch):
            grads = squared_error_grads(weights, biases, shuffled_obs[start:start + minibatch],
                                        shuffled_targets[start:start + minibatch])
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, torch.jit.annotate(list[Tensor], []), steps,
                               lr=lr, beta1=beta1, beta2=beta2, weight_decay=0.0, eps=eps, amsgrad=False,
                               maximize=False)


@functools.cache
def scripted_fit_epochs() -> Callable[..., None]:
    """`fit_epochs` compiled by TorchScript (once per process, on first use)."""
    with warnings.catch_warnings():
        # TorchScript is deprecated in torch 2.x but present in the pinned 2.13, and runs this loop without the GIL.
        warnings.filterwarnings("ignore", message=".*torch.jit.script.*", category=DeprecationWarning)
        return torch.jit.script(fit_epochs)


def tanh_mlp_linears(net: nn.Sequential, what: str) -> list[nn.Linear]:
    """The Linear layers of a `common.policy.mlp` (Linear, Tanh, ..., Linear); TypeError for any other network.

    The Fisher-vector product and the value fit below differentiate this shape by hand.
    """
    linears = [layer for layer in net if isinstance(layer, nn.Linear)]
    expected = [nn.Linear if i % 2 == 0 else nn.Tanh for i in range(2 * len(linears) - 1)]
    if [type(layer) for layer in net] != expected:
        raise TypeError(f"{what} must be a tanh MLP (goid_curriculum.common.policy.mlp), got {net}")
    return linears


def make_fisher_vector_product(actor: GaussianActor, obs: torch.Tensor, damping: float
                               ) -> Callable[[torch.Tensor], torch.Tensor]:
    """The map v -> (F + damping I) v at the actor's current parameters (Schulman et al. 2015, app. C.1).

    F is the Hessian of the mean KL(pi_old || pi_theta) at theta = theta_old, which equals the Fisher
    information of the policy. For a Gaussian with mean mu(s) and a state-independent log-std it is
    block diagonal: (1/N) sum_n J_n^T diag(1/sigma^2) J_n for the mean network's parameters (J_n the
    Jacobian of mu(s_n)) and 2 I for the log-std. Each product is one forward-mode pass through the
    tanh MLP (J v) and one backward pass (J^T w) written out by hand, with the layer activations kept
    from one forward pass: the same matrix as differentiating the KL twice (Pearlmutter's trick, which
    tests/test_trpo.py checks it against), at a third of the cost for the ant (no autograd graph).
    The vector's layout is `flat_params(actor.parameters())`: log-std first, then each Linear's
    weight and bias.
    """
    linears = tanh_mlp_linears(actor.mean, "the actor's mean")
    weights = [layer.weight.detach() for layer in linears]
    inputs = mlp_layer_inputs(weights, [layer.bias.detach() for layer in linears], obs)
    slopes = [1.0 - hidden * hidden for hidden in inputs[1:]]  # tanh' of each hidden layer, kept for every product
    inverse_variance = torch.exp(-2.0 * actor.log_std.detach()) / obs.shape[0]
    layout = [actor.log_std] + [p for layer in linears for p in (layer.weight, layer.bias)]
    if [id(p) for p in actor.parameters()] != [id(p) for p in layout]:
        raise TypeError("make_fisher_vector_product: actor.parameters() is not log-std then each Linear's weight, bias")
    sizes = [p.numel() for p in layout]

    @torch.no_grad()
    def fisher_vector_product(v: torch.Tensor) -> torch.Tensor:
        parts = torch.split(v, sizes)
        # J v: the mean's directional derivative along the weight and bias tangents, layer by layer.
        tangent = None
        for index, layer in enumerate(linears):
            d_out = torch.addmm(parts[2 + 2 * index], inputs[index], parts[1 + 2 * index].view_as(layer.weight).t())
            if tangent is not None:
                d_out.addmm_(tangent, layer.weight.t())
            tangent = d_out * slopes[index] if index < len(slopes) else d_out
        # J^T diag(1/sigma^2) (J v) / N: backpropagate the weighted tangent.
        grads = mlp_backward(weights, inputs, tangent * inverse_variance)
        return torch.cat([2.0 * parts[0], *(g.reshape(-1) for g in grads)]) + damping * v

    return fisher_vector_product


def fused_adam_state(optimizer: torch.optim.Optimizer) -> tuple[dict[str, Any], dict[Any, dict[str, torch.Tensor]]]:
    """The one param group and the per-parameter state of a fused Adam, created as Adam's first step would."""
    groups = optimizer.param_groups
    plain = (isinstance(optimizer, torch.optim.Adam) and len(groups) == 1 and groups[0]["fused"]
             and not groups[0]["amsgrad"] and not groups[0]["maximize"] and groups[0]["weight_decay"] == 0)
    if not plain:
        raise TypeError("fit_value needs make_critic_optimizer's Adam (fused, one group, no amsgrad, "
                        f"maximize or weight decay), got {optimizer!r}")
    for param in groups[0]["params"]:
        if not optimizer.state[param]:
            optimizer.state[param] = {
                "step": torch.zeros((), dtype=torch.float32),  # a fused Adam's step counter
                "exp_avg": torch.zeros_like(param, memory_format=torch.preserve_format),
                "exp_avg_sq": torch.zeros_like(param, memory_format=torch.preserve_format),
            }
    return groups[0], optimizer.state


def scripted_fit_value(critic: nn.Module, optimizer: torch.optim.Optimizer, obs: Tensor, returns: Tensor,
                       orders: list[Tensor], minibatch: int) -> None:
    """`trpo.autograd_fit_epochs` as one TorchScript call on a fused Adam's own state (same numbers)."""
    linears = tanh_mlp_linears(critic.net, "the critic")
    group, state = fused_adam_state(optimizer)
    params = [p for layer in linears for p in (layer.weight, layer.bias)]
    beta1, beta2 = group["betas"]
    scripted_fit_epochs()([layer.weight.detach() for layer in linears], [layer.bias.detach() for layer in linears],
                          [state[p]["exp_avg"] for p in params], [state[p]["exp_avg_sq"] for p in params],
                          [state[p]["step"] for p in params], obs, returns, orders, minibatch,
                          float(group["lr"]), float(beta1), float(beta2), float(group["eps"]))
