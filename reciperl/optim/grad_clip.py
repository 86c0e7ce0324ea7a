"""Gradient-norm clipping with the anchors' scopes.

* ``"global"``  – one norm over all (policy + value) parameters: CleanRL, SB3
  (``clip_grad_norm_(agent.parameters(), 0.5)``).
* ``"policy"``  – only the policy parameters are clipped (sipga: 0.5); the value net is
  trained by its own optimiser and left alone.
* ``"per_module"`` – each given module is clipped separately (rsl_rl: 1.0), so a large
  value-gradient cannot shrink the policy's step.
"""

from __future__ import annotations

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
    return float(_grad_norm(list(params)))


def _grad_norm(params: list[Tensor]) -> Tensor:
    grads = [p.grad.detach() for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(())
    return torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g, 2.0) for g in grads]), 2.0)


def _clip(params: list[Tensor], max_norm: float) -> Tensor:
    params = [p for p in params if p.grad is not None]
    if not params:
        return torch.zeros(())
    if max_norm <= 0:
        return _grad_norm(params)
    # one fused pass: clip_grad_norm_ returns the pre-clip total norm it computed
    return torch.nn.utils.clip_grad_norm_(params, max_norm, foreach=True)


def clip_gradients(
    scope: str,
    max_norm: float,
    policy_params: Optional[Iterable[Tensor]],
    value_params: Optional[Iterable[Tensor]],
    modules: Optional[list[torch.nn.Module]] = None,
    as_tensor: bool = False,
) -> float | Tensor:
    """Clip gradient norms in place according to ``scope`` and return the pre-clip norm.

    Args:
        scope: ``"global"``, ``"policy"`` or ``"per_module"``.
        max_norm: clipping threshold; ``<= 0`` disables clipping (the norm is still
            computed and returned, for logging).
        policy_params, value_params: parameter iterables (``None`` = empty). Used by the
            ``"global"`` and ``"policy"`` scopes.
        modules: the modules to clip separately; required for ``"per_module"``.
        as_tensor: return the norm as a 0-d tensor on the gradients' device instead of a float
            (the update loop: a float would make the host wait for a GPU at every minibatch).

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
        norm = _clip(_unique(policy + value), max_norm)
    elif scope == "policy":
        norm = _clip(_unique(policy), max_norm)
    else:
        if not modules:
            raise ValueError("clip_gradients: scope 'per_module' needs a non-empty list of modules")
        groups = [_unique(module.parameters()) for module in modules]
        # modules without gradients add nothing to the norm (and have no device to put a zero on)
        norms = [_clip(ps, max_norm) for ps in groups if any(p.grad is not None for p in ps)]
        norm = torch.linalg.vector_norm(torch.stack(norms), 2.0) if norms else torch.zeros(())
    return norm if as_tensor else float(norm)
