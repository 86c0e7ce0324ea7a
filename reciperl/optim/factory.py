"""Optimiser construction (structural ingredient: Adam, SGD, RMSprop), through the optimiser registry.

:data:`OPTIMIZERS` maps ``optimizer.kind`` to a factory of ``(params, OptimizerSettings)``;
:func:`register_optimizer` adds one, and the recipe accepts its name.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable, Union

import torch
from torch import Tensor

__all__ = ["OPTIMIZERS", "OptimizerFactory", "OptimizerSettings", "make_optimizer", "register_optimizer"]

#: Parameters or parameter groups, as every ``torch.optim`` constructor takes them.
Params = Union[Iterable[Tensor], Iterable[dict[str, Any]]]


@dataclass(frozen=True)
class OptimizerSettings:
    """The recipe's optimiser hyperparameters; each factory reads only its own."""

    lr: float  # initial learning rate (schedules change it in the param groups afterwards)
    eps: float  # numerical epsilon of Adam / RMSprop (study: 1e-8 ... 1e-5; CleanRL/SB3 1e-5)
    momentum: float = 0.0  # SGD / RMSprop momentum
    alpha: float = 0.99  # RMSprop smoothing constant (PyTorch's default)


#: An optimiser factory: ``(params, settings) -> torch.optim.Optimizer``.
OptimizerFactory = Callable[[Params, OptimizerSettings], torch.optim.Optimizer]


def _adam(params: Params, s: OptimizerSettings) -> torch.optim.Optimizer:
    # the fused kernel updates all tensors in one call: several times faster than the
    # per-tensor loop for the many small tensors of RL networks (same update rule)
    return torch.optim.Adam(params, lr=s.lr, eps=s.eps, fused=True)


def _sgd(params: Params, s: OptimizerSettings) -> torch.optim.Optimizer:
    return torch.optim.SGD(params, lr=s.lr, momentum=s.momentum)


def _rmsprop(params: Params, s: OptimizerSettings) -> torch.optim.Optimizer:
    return torch.optim.RMSprop(params, lr=s.lr, alpha=s.alpha, eps=s.eps, momentum=s.momentum)


#: The optimiser registry: ``optimizer.kind`` -> factory. A new optimiser is its factory, one
#: :func:`register_optimizer` call (or entry here) and its test; the recipe's choices read this dict.
OPTIMIZERS: dict[str, OptimizerFactory] = {
    "adam": _adam,
    "sgd": _sgd,
    "rmsprop": _rmsprop,
}


def register_optimizer(name: str, factory: OptimizerFactory) -> None:
    """Make ``factory`` the optimiser ``optimizer.kind=name`` (the recipe accepts the name from now on).

    Raises:
        ValueError: if ``name`` is taken.
    """
    if name in OPTIMIZERS:
        raise ValueError(f"optimizer {name!r} is already registered; pick another name or del OPTIMIZERS[{name!r}] first")
    OPTIMIZERS[name] = factory


def make_optimizer(
    kind: str,
    params: Params,
    lr: float,
    eps: float,
    momentum: float = 0.0,
    alpha: float = 0.99,
) -> torch.optim.Optimizer:
    """Build the optimiser registered as ``kind``.

    Args:
        kind: a key of :data:`OPTIMIZERS`, e.g. ``"adam"``, ``"sgd"`` or ``"rmsprop"`` (case-insensitive).
        params: parameters or parameter groups.
        lr: learning rate (the study uses ×10 for SGD; that is the recipe's job).
        eps: numerical ε of Adam / RMSprop (study: 1e-8 … 1e-5; CleanRL/SB3 1e-5); unused
            by SGD.
        momentum: SGD / RMSprop momentum.
        alpha: RMSprop smoothing constant (PyTorch default 0.99).

    Raises:
        ValueError: for an unknown ``kind``.
    """
    factory = OPTIMIZERS.get(kind) or (OPTIMIZERS.get(kind.lower()) if isinstance(kind, str) else None)
    if factory is None:
        raise ValueError(f"make_optimizer: unknown optimizer kind {kind!r}; valid kinds: {', '.join(OPTIMIZERS)}")
    return factory(params, OptimizerSettings(lr, eps, momentum, alpha))
