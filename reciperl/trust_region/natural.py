"""Natural policy gradient (NPG) and the shared machinery of TRPO.

NPG (Kakade 2001; as used by Schulman et al. 2015 and sipga):

1. g = ∇_θ L(θ) of the surrogate L to *maximise* (e.g. mean(r·A)).
2. F·v via double backprop: the Hessian of the mean KL(π_old ‖ π_θ) (π_old detached) at
   θ = θ_old equals the Fisher information matrix, so F·v = ∇(∇KL · v) without ever
   forming F (Schulman et al. 2015, App. C "Efficiently solving the trust-region
   constrained optimization problem").  Damping adds λ·v (sipga: 0.1).
3. x ≈ F⁻¹g by conjugate gradient (10 iterations, tolerance 1e-10).
4. The largest step along x whose *quadratic* KL model equals δ:
   ½ (αx)ᵀF(αx) = δ  ⇒  α = sqrt(2δ / xᵀFx); θ ← θ + αx (no line search for NPG).

TRPO = the same direction followed by a backtracking line search
(:func:`reciperl.trust_region.trpo.backtracking_line_search`).
"""

from __future__ import annotations

import math
import warnings
from typing import Callable, Iterable, Optional, Sequence

import torch
from torch import Tensor

from .conjugate_gradient import conjugate_gradient

__all__ = [
    "flat_params",
    "set_flat_params",
    "flat_grad",
    "make_fvp",
    "fisher_vector_product",
    "natural_gradient_step",
]


def flat_params(params: Iterable[Tensor]) -> Tensor:
    """Concatenate the parameters into one detached 1-D vector (a copy, safe to keep)."""
    return torch.cat([p.detach().reshape(-1) for p in params]).clone()


def set_flat_params(params: Iterable[Tensor], flat: Tensor) -> None:
    """Write a 1-D vector produced by :func:`flat_params` back into ``params`` in place.

    Done under ``no_grad`` so that the write is not recorded in any autograd graph and
    leaf parameters stay leaves (optimisers keep working after a TRPO step).
    """
    params = list(params)
    n = sum(p.numel() for p in params)
    if flat.numel() != n:
        raise ValueError(f"set_flat_params: vector has {flat.numel()} elements, parameters have {n}")
    offset = 0
    with torch.no_grad():
        for p in params:
            k = p.numel()
            p.copy_(flat[offset : offset + k].view_as(p))
            offset += k


def flat_grad(
    y: Tensor,
    params: Sequence[Tensor],
    create_graph: bool = False,
    retain_graph: Optional[bool] = None,
) -> Tensor:
    """∇_params y as one 1-D vector; parameters ``y`` does not depend on get zeros.

    ``allow_unused`` + zero fill keeps the vector aligned with :func:`flat_params` even
    when a parameter does not influence ``y`` (e.g. the value head of a shared net).
    """
    params = list(params)
    grads = torch.autograd.grad(y, params, create_graph=create_graph, retain_graph=retain_graph, allow_unused=True)
    return torch.cat([(torch.zeros_like(p) if g is None else g).reshape(-1) for g, p in zip(grads, params)])


def make_fvp(kl_fn: Callable[[], Tensor], params: Sequence[Tensor], damping: float) -> Callable[[Tensor], Tensor]:
    """Build v ↦ (∇²KL)·v + damping·v, reusing one forward/backward of the KL.

    ∇KL is computed once with ``create_graph=True``; each product then needs only the
    second backward pass.  CG calls the product ~10 times per update, so this avoids
    ten KL forward passes compared with :func:`fisher_vector_product`.
    """
    params = list(params)
    kl = kl_fn()
    grad_kl = flat_grad(kl, params, create_graph=True)

    def fvp(v: Tensor) -> Tensor:
        v = v.detach()
        gv = torch.dot(grad_kl, v)
        if gv.requires_grad:
            # retain_graph: the same ∇KL graph serves every CG iteration.
            hv = flat_grad(gv, params, retain_graph=True)
        else:  # KL gradient is constant in θ (e.g. KL independent of params): zero curvature.
            hv = torch.zeros_like(v)
        return (hv + damping * v).detach()

    return fvp


def fisher_vector_product(
    kl_fn: Callable[[], Tensor],
    params: Sequence[Tensor],
    v: Tensor,
    damping: float,
) -> Tensor:
    """(∇²_θ KL)·v + damping·v by double backprop (Schulman et al. 2015, App. C).

    ``kl_fn()`` must return the mean KL(π_old ‖ π_θ) with π_old *detached* and the graph
    to θ intact.  At θ = θ_old its Hessian is the Fisher information matrix F, so this is
    F·v + λv without forming F.  Damping λ makes the (possibly singular) F positive
    definite for CG, e.g. softmax logits are invariant to a common shift.
    """
    return make_fvp(kl_fn, params, damping)(v)


def _no_step(grad_norm: float, cg_residual: float) -> dict[str, float]:
    return {
        "cg_residual": float(cg_residual),
        "step_size": 0.0,
        "accepted": 0.0,
        "backtracks": 0.0,
        "kl": 0.0,
        "surrogate_improvement": 0.0,
        "grad_norm": float(grad_norm),
    }


def natural_gradient_step(
    params: Iterable[Tensor],
    surrogate_fn: Callable[[], Tensor],
    kl_fn: Callable[[], Tensor],
    max_kl: float,
    cg_iters: int = 10,
    cg_tol: float = 1e-10,
    damping: float = 0.1,
    fvp_kl_fn: Optional[Callable[[], Tensor]] = None,
    line_search: bool = False,
    max_backtracks: int = 15,
    backtrack_ratio: float = 0.8,
    accept_kl_ratio: float = 1.5,
) -> dict[str, float]:
    """One NPG (``line_search=False``) or TRPO (``line_search=True``) update, in place.

    Args:
        params: the policy parameters to update (those without ``requires_grad`` are
            skipped, e.g. a fixed σ buffer registered as a parameter).
        surrogate_fn: returns the scalar surrogate L(θ) to MAXIMISE, with grad graph.
        kl_fn: returns the mean KL(π_old ‖ π_θ) over the batch (π_old detached), with grad
            graph; used for the line search and for the reported ``kl``.
        max_kl: the trust-region size δ (> 0).
        cg_iters, cg_tol: conjugate-gradient budget (sipga: 10, 1e-10).
        damping: λ in F + λI (sipga: 0.1).
        fvp_kl_fn: KL used for the Fisher-vector products only; defaults to ``kl_fn``.
            sipga subsamples every 4th observation here because F needs far fewer
            samples than g to be estimated well, and FVPs dominate the cost.
        line_search: False → NPG step α·x; True → TRPO backtracking line search.
        max_backtracks, backtrack_ratio, accept_kl_ratio: TRPO line search: try fractions
            ratio^k, k = 0..max_backtracks−1, accept the first with surrogate improvement
            > 0 and KL ≤ accept_kl_ratio·δ; otherwise restore θ.

    Returns:
        python floats ``cg_residual`` (rᵀr after CG), ``step_size`` (α times the
        fraction actually applied; 0 if no step), ``accepted`` (1.0/0.0),
        ``backtracks`` (step-fraction reductions before acceptance, ``max_backtracks``
        if all trials were rejected), ``kl`` and ``surrogate_improvement`` after the
        update (0 when no step was taken), ``grad_norm`` (‖g‖).

    If g is zero or non-finite, or xᵀFx is ≤ 0 or non-finite, no step is taken
    (``accepted = 0``): there is no well-defined natural step, and scaling by
    sqrt(2δ/xᵀFx) would otherwise produce inf/NaN parameters.
    """
    if not (math.isfinite(max_kl) and max_kl > 0):
        raise ValueError(f"natural_gradient_step: max_kl (δ) must be a finite number > 0, got {max_kl!r}")
    params = [p for p in params if p.requires_grad]
    if not params:
        raise ValueError("natural_gradient_step: no parameters with requires_grad=True")

    surrogate = surrogate_fn()
    g = flat_grad(surrogate, params)
    surrogate_old = float(surrogate.detach().item())
    grad_norm = float(g.norm().item())

    if not math.isfinite(grad_norm):
        warnings.warn("natural_gradient_step: non-finite surrogate gradient; no step taken", RuntimeWarning)
        return _no_step(grad_norm, float("nan"))
    if grad_norm == 0.0:
        # Nothing to improve to first order (e.g. all advantages zero): x = 0 and α would be
        # 0/0.  Residual of x = 0 for b = 0 is exactly 0.
        return _no_step(grad_norm, 0.0)

    fvp = make_fvp(fvp_kl_fn if fvp_kl_fn is not None else kl_fn, params, damping)
    x, cg_residual = conjugate_gradient(fvp, g, iters=cg_iters, tol=cg_tol)
    xFx = float(torch.dot(x, fvp(x)).item())
    if not math.isfinite(xFx) or xFx <= 0.0:
        warnings.warn(
            f"natural_gradient_step: xᵀFx = {xFx} is not a positive finite number; no step taken "
            "(increase damping?)",
            RuntimeWarning,
        )
        return _no_step(grad_norm, cg_residual)

    alpha = math.sqrt(2.0 * max_kl / xFx)
    full_step = alpha * x

    if line_search:
        # Imported here: trpo.py builds on this module's helpers, so a top-level import
        # would be circular.
        from .trpo import backtracking_line_search

        ls = backtracking_line_search(
            params,
            surrogate_fn,
            kl_fn,
            full_step,
            max_kl,
            surrogate_old=surrogate_old,
            max_backtracks=max_backtracks,
            backtrack_ratio=backtrack_ratio,
            accept_kl_ratio=accept_kl_ratio,
        )
        return {
            "cg_residual": float(cg_residual),
            "step_size": alpha * ls["fraction"] if ls["accepted"] else 0.0,
            "accepted": 1.0 if ls["accepted"] else 0.0,
            "backtracks": float(ls["backtracks"]),
            "kl": float(ls["kl"]),
            "surrogate_improvement": float(ls["surrogate_improvement"]),
            "grad_norm": grad_norm,
        }

    # NPG: take the full step; the quadratic model says KL ≈ δ, reported for monitoring.
    set_flat_params(params, flat_params(params) + full_step)
    with torch.no_grad():
        kl_new = float(kl_fn().item())
        improvement = float(surrogate_fn().item()) - surrogate_old
    return {
        "cg_residual": float(cg_residual),
        "step_size": alpha,
        "accepted": 1.0,
        "backtracks": 0.0,
        "kl": kl_new,
        "surrogate_improvement": improvement,
        "grad_norm": grad_norm,
    }
