"""TRPO's backtracking line search (Schulman et al. 2015, App. C) and a TRPO step.

The natural-gradient direction only satisfies the KL constraint under a quadratic model;
the line search makes the *actual* update safe: shrink the step geometrically until the
surrogate really improves and the *measured* mean KL is within the trust region.
sipga's acceptance rule: improvement > 0 and KL ≤ 1.5·δ, up to 15 trials of ×0.8
(the paper's table says 10 trials); if every trial fails, no step is taken.
"""

from __future__ import annotations

import math
from typing import Callable, Iterable, Optional

import torch
from torch import Tensor

from .natural import flat_params, natural_gradient_step, set_flat_params

__all__ = ["backtracking_line_search", "trpo_step"]


def backtracking_line_search(
    params: Iterable[Tensor],
    surrogate_fn: Callable[[], Tensor],
    kl_fn: Callable[[], Tensor],
    full_step: Tensor,
    max_kl: float,
    surrogate_old: Optional[float] = None,
    max_backtracks: int = 15,
    backtrack_ratio: float = 0.8,
    accept_kl_ratio: float = 1.5,
) -> dict:
    """Try θ_old + ratio^k · full_step for k = 0..max_backtracks−1; keep the first acceptable.

    A trial is accepted when L(θ) − L(θ_old) > 0 and mean KL(π_old ‖ π_θ) ≤
    ``accept_kl_ratio · max_kl`` (both finite).  If no trial is accepted the parameters
    are restored to θ_old — a rejected TRPO update must leave the policy unchanged.

    Args:
        params: parameters to move, in :func:`flat_params` order matching ``full_step``.
        surrogate_fn: surrogate L(θ) to maximise (evaluated here without grad).
        kl_fn: mean KL(π_old ‖ π_θ) (evaluated here without grad).
        full_step: the NPG step α·x (fraction 1).
        max_kl: δ.
        surrogate_old: L(θ_old) if already known (saves one forward pass).

    Returns:
        ``{"accepted": bool, "fraction": float, "backtracks": int, "kl": float,
        "surrogate_improvement": float}``; on rejection fraction, kl and improvement
        are 0.0 (the policy did not move) and backtracks = ``max_backtracks``.
    """
    if not (0.0 < backtrack_ratio < 1.0):
        raise ValueError(f"backtracking_line_search: backtrack_ratio must be in (0, 1), got {backtrack_ratio}")
    if max_backtracks < 1:
        raise ValueError(f"backtracking_line_search: max_backtracks must be >= 1, got {max_backtracks}")
    params = list(params)
    theta_old = flat_params(params)
    if surrogate_old is None:
        with torch.no_grad():
            surrogate_old = float(surrogate_fn().item())
    kl_limit = accept_kl_ratio * max_kl

    for k in range(max_backtracks):
        fraction = backtrack_ratio**k
        set_flat_params(params, theta_old + fraction * full_step)
        with torch.no_grad():
            improvement = float(surrogate_fn().item()) - surrogate_old
            kl = float(kl_fn().item())
        if math.isfinite(improvement) and math.isfinite(kl) and improvement > 0.0 and kl <= kl_limit:
            return {
                "accepted": True,
                "fraction": fraction,
                "backtracks": k,
                "kl": kl,
                "surrogate_improvement": improvement,
            }

    set_flat_params(params, theta_old)
    return {"accepted": False, "fraction": 0.0, "backtracks": max_backtracks, "kl": 0.0, "surrogate_improvement": 0.0}


def trpo_step(
    params: Iterable[Tensor],
    surrogate_fn: Callable[[], Tensor],
    kl_fn: Callable[[], Tensor],
    max_kl: float,
    **kwargs,
) -> dict[str, float]:
    """:func:`~reciperl.trust_region.natural.natural_gradient_step` with ``line_search=True``."""
    kwargs["line_search"] = True
    return natural_gradient_step(params, surrogate_fn, kl_fn, max_kl, **kwargs)
