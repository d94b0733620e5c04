"""Backpropagation through a tanh MLP written out by hand, and the value fit's Adam loop in TorchScript.

A network is given as its Linear layers' weights and biases (weights[i] is (out, in)); the hidden
layers are tanh. `trpo.py` builds the Fisher-vector product and the value fit on these functions.

`fit_epochs`, compiled by TorchScript (`scripted_fit_epochs`), runs a whole value fit (every
minibatch's gradients and torch's fused Adam kernel) in one call that holds no GIL: the learner
fits while the sims collect in the same process (`goid train`), and eager torch's GIL hand-off at
each of its ~2,500 small ops per fit made the fit 3x slower beside the sims' threads and slowed
them too. No `from __future__ import annotations` here: TorchScript reads these annotations.
"""

import functools
import warnings
from collections.abc import Callable

import torch
from torch import Tensor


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
