"""Weight initialisation schemes: Kaiming-uniform, Glorot, orthogonal.

The schemes of section 3.4 of *The Successful Ingredients of Policy Gradient Algorithms*.
"""

from __future__ import annotations

import math

from torch import nn

INITS = ("kaiming_uniform", "glorot", "orthogonal")


def init_linear(layer: nn.Linear | nn.Conv2d, scheme: str, gain: float, zero_bias: bool = True) -> nn.Linear | nn.Conv2d:
    """Initialise one layer (linear or convolution) in place.

    - ``kaiming_uniform``: PyTorch's own ``nn.Linear`` default (Kaiming-uniform with a = sqrt(5));
      ``gain`` is ignored, as in the paper code.
    - ``glorot``: Xavier-uniform (Glorot & Bengio 2010) scaled by ``gain``.
    - ``orthogonal``: Saxe et al. 2014, as in CleanRL/SB3 (sqrt 2 hidden, 0.01 policy head, 1 value head).
    """
    if scheme == "kaiming_uniform":
        nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5))
        if not zero_bias:
            fan_in = layer.weight[0].numel()  # in_features, or in_channels x kernel area
            bound = 1 / math.sqrt(fan_in)
            nn.init.uniform_(layer.bias, -bound, bound)
    elif scheme == "glorot":
        nn.init.xavier_uniform_(layer.weight, gain=gain)
    elif scheme == "orthogonal":
        nn.init.orthogonal_(layer.weight, gain=gain)
    else:
        raise ValueError(f"unknown init '{scheme}'; choose one of {', '.join(INITS)}")
    if zero_bias:
        nn.init.zeros_(layer.bias)
    return layer
