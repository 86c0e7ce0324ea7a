"""Conjugate gradient for solving F x = g with only matrix-vector products available."""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import Tensor

__all__ = ["conjugate_gradient"]


def conjugate_gradient(
    Avp: Callable[[Tensor], Tensor],
    b: Tensor,
    iters: int = 10,
    tol: float = 1e-10,
) -> tuple[Tensor, float]:
    """Approximately solve A x = b for symmetric positive-definite A given ``Avp(v) = A v``.

    Standard linear CG (Nocedal & Wright, *Numerical Optimization*, 2nd ed., Alg. 5.2)
    started at x₀ = 0, with the residual written as r = b − A x (N&W use the opposite sign).
    It runs at most ``iters`` iterations and stops early once rᵀr < ``tol`` — the same
    rule as TRPO's reference code and sipga (10 iterations, 1e-10).

    TRPO/NPG never form the Fisher matrix F; each iteration costs one Fisher-vector
    product, which is why a truncated CG (10 iterations) is used instead of a solve.

    Returns:
        ``(x, rᵀr)`` where rᵀr is the squared residual norm at the returned x, as a float.
        If a non-positive or non-finite curvature pᵀAp is met (A not SPD along p, e.g.
        no damping on a singular Fisher), iteration stops and the current x is returned;
        the caller sees a large residual and its own xᵀFx guard.
    """
    if iters < 0:
        raise ValueError(f"conjugate_gradient: iters must be >= 0, got {iters}")
    b = b.detach()
    x = torch.zeros_like(b)
    r = b.clone()  # r₀ = b − A·0
    p = r.clone()
    rr = torch.dot(r, r)
    for _ in range(iters):
        if rr.item() < tol:
            break
        Ap = Avp(p).detach()
        pAp = torch.dot(p, Ap)
        pAp_f = pAp.item()
        if not math.isfinite(pAp_f) or pAp_f <= 0.0:
            # Without positive curvature the CG step length is undefined; stop rather than
            # return a direction that increases the quadratic model.
            break
        alpha = rr / pAp
        x = x + alpha * p
        r = r - alpha * Ap
        rr_new = torch.dot(r, r)
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x, float(rr.item())
