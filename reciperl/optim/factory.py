"""Optimiser construction (structural ingredient: Adam, SGD, RMSprop)."""

from __future__ import annotations

from typing import Iterable, Union

import torch
from torch import Tensor

__all__ = ["OPTIMIZERS", "make_optimizer"]

OPTIMIZERS: tuple[str, ...] = ("adam", "sgd", "rmsprop")


def make_optimizer(
    kind: str,
    params: Union[Iterable[Tensor], Iterable[dict]],
    lr: float,
    eps: float,
    momentum: float = 0.0,
    alpha: float = 0.99,
) -> torch.optim.Optimizer:
    """Build an optimiser by name.

    Args:
        kind: ``"adam"``, ``"sgd"`` or ``"rmsprop"`` (case-insensitive).
        params: parameters or parameter groups.
        lr: learning rate (the study uses ×10 for SGD; that is the recipe's job).
        eps: numerical ε of Adam / RMSprop (study: 1e-8 … 1e-5; CleanRL/SB3 1e-5); unused
            by SGD.
        momentum: SGD / RMSprop momentum.
        alpha: RMSprop smoothing constant (PyTorch default 0.99).
    """
    name = kind.lower() if isinstance(kind, str) else kind
    if name == "adam":
        # the fused kernel updates all tensors in one call: several times faster than the
        # per-tensor loop for the many small tensors of RL networks (same update rule)
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)
    if name == "sgd":
        return torch.optim.SGD(params, lr=lr, momentum=momentum)
    if name == "rmsprop":
        return torch.optim.RMSprop(params, lr=lr, alpha=alpha, eps=eps, momentum=momentum)
    raise ValueError(f"make_optimizer: unknown optimizer kind {kind!r}; valid kinds are {OPTIMIZERS}")
