"""Multi-layer perceptrons built from the recipe's structural ingredients."""

from __future__ import annotations

from typing import Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from reciperl.nn.init import init_linear

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
    "silu": nn.SiLU,
}


def mlp(
    in_dim: int,
    hidden: tuple[int, ...],
    activation: str,
    init: str,
    hidden_gain: float,
    zero_bias: bool = True,
) -> tuple[nn.Sequential, int]:
    """(Linear, activation) pairs; returns the trunk and its output width."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation '{activation}'; choose one of {', '.join(ACTIVATIONS)}")
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [init_linear(nn.Linear(d, h), init, hidden_gain, zero_bias), ACTIVATIONS[activation]()]
        d = h
    return nn.Sequential(*layers), d


#: activation module type -> its functional form, for forwards that skip ``nn.Module.__call__``
#: (``functional_forward``, the CNN encoder, self-play's stacked policies); public because those
#: live in other modules and must treat exactly the same activations as plain functions
FUNCTIONAL_ACTIVATIONS: dict[type[nn.Module], Callable[[Tensor], Tensor]] = {
    nn.Tanh: torch.tanh, nn.ReLU: torch.relu, nn.ELU: F.elu, nn.LeakyReLU: F.leaky_relu, nn.SiLU: F.silu}


def functional_forward(seq: nn.Sequential, x: Tensor) -> Tensor:
    """``seq(x)`` without the per-module call overhead (hooks are not run).

    On small networks the ``nn.Module.__call__`` machinery costs as much as the arithmetic; the
    rollout calls the actor once per environment step and the update once per minibatch, so both
    go through this path. The result is identical to ``seq(x)``.
    """
    for m in seq:
        if type(m) is nn.Linear:
            x = F.linear(x, m.weight, m.bias)
        else:
            f = FUNCTIONAL_ACTIVATIONS.get(type(m))
            x = f(x) if f is not None else m(x)
    return x
