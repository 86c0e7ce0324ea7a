"""Gradient-norm clipping with the anchors' scopes.

* ``"global"``  – one norm over all (policy + value) parameters: CleanRL, SB3
  (``clip_grad_norm_(agent.parameters(), 0.5)``).
* ``"policy"``  – only the policy parameters are clipped (sipga: 0.5); the value net is
  trained by its own optimiser and left alone.
* ``"per_module"`` – each given module is clipped separately (rsl_rl: 1.0), so a large
  value-gradient cannot shrink the policy's step.
"""

from __future__ import annotations

import math
from typing import Iterable, Optional

import torch
from torch import Tensor

__all__ = ["GRAD_CLIP_SCOPES", "clip_gradients", "grad_norm"]

GRAD_CLIP_SCOPES: tuple[str, ...] = ("global", "policy", "per_module")


def _unique(params: Iterable[Tensor]) -> list[Tensor]:
    # Shared parameters (a common trunk listed under both policy and value) must be
    # counted and scaled once, as clip_grad_norm_ on model.parameters() would do.
    seen: set[int] = set()
    out: list[Tensor] = []
    for p in params:
        if id(p) not in seen:
            seen.add(id(p))
            out.append(p)
    return out


def grad_norm(params: Iterable[Tensor]) -> float:
    """L2 norm of the gradients of ``params`` taken together (params without grad skipped)."""
    grads = [p.grad.detach() for p in params if p.grad is not None]
    if not grads:
        return 0.0
    return float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g, 2.0) for g in grads]), 2.0))


def _clip(params: list[Tensor], max_norm: float) -> float:
    params = [p for p in params if p.grad is not None]
    if not params:
        return 0.0
    if max_norm <= 0:
        return grad_norm(params)
    # one fused pass: clip_grad_norm_ returns the pre-clip total norm it computed
    return float(torch.nn.utils.clip_grad_norm_(params, max_norm, foreach=True))


def clip_gradients(
    scope: str,
    max_norm: float,
    policy_params: Optional[Iterable[Tensor]],
    value_params: Optional[Iterable[Tensor]],
    modules: Optional[list[torch.nn.Module]] = None,
) -> float:
    """Clip gradient norms in place according to ``scope`` and return the pre-clip norm.

    Args:
        scope: ``"global"``, ``"policy"`` or ``"per_module"``.
        max_norm: clipping threshold; ``<= 0`` disables clipping (the norm is still
            computed and returned, for logging).
        policy_params, value_params: parameter iterables (``None`` = empty). Used by the
            ``"global"`` and ``"policy"`` scopes.
        modules: the modules to clip separately; required for ``"per_module"``.

    Returns:
        The pre-clip L2 norm of the gradients the scope covers: all policy + value
        parameters for ``"global"``, the policy parameters for ``"policy"``, and all
        modules' parameters together (sqrt of the sum of squared per-module norms) for
        ``"per_module"``.
    """
    if scope not in GRAD_CLIP_SCOPES:
        raise ValueError(f"clip_gradients: unknown scope {scope!r}; valid scopes are {GRAD_CLIP_SCOPES}")
    max_norm = float(max_norm)
    policy = list(policy_params) if policy_params is not None else []
    value = list(value_params) if value_params is not None else []

    if scope == "global":
        return _clip(_unique(policy + value), max_norm)
    if scope == "policy":
        return _clip(_unique(policy), max_norm)

    if not modules:
        raise ValueError("clip_gradients: scope 'per_module' needs a non-empty list of modules")
    squared = 0.0
    for module in modules:
        n = _clip(_unique(module.parameters()), max_norm)
        squared += n * n
    return math.sqrt(squared)
