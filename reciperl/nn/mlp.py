"""Multi-layer perceptrons built from the recipe's structural ingredients."""

from __future__ import annotations

from torch import nn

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
