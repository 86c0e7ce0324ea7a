"""The trust-region registry: ``trust_region.kind`` -> how the size of a policy step is controlled.

A trust region either leaves the policy to the optimiser's first-order minibatch steps, optionally
checked against a KL target by the update loop's hooks (``none``, ``early_stop``), or replaces those
steps by one full-batch step on the recipe's objective (``natural``, ``trpo``). An entry says which
(:class:`TrustRegion`); :func:`register_trust_region` adds one, and the recipe accepts its name.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Optional

from torch import Tensor

from .early_stop import KLEarlyStop
from .natural import natural_gradient_step
from .trpo import trpo_step

# the recipe's ``TrustRegionConfig`` (delta, CG, line-search and KL settings): the recipe imports this
# registry for its choices, so the ingredient names it only in words (ingredients import no layer above them)
TrustRegionConfig = Any

__all__ = ["TRUST_REGIONS", "PolicyStepInputs", "TrustRegion", "register_trust_region"]


@dataclass(frozen=True)
class PolicyStepInputs:
    """What the update hands a full-batch trust-region step: closures over the whole batch."""

    params: list[Tensor]  # the policy parameters to move in place (those with requires_grad)
    surrogate: Callable[[], Tensor]  # the recipe's objective to MAXIMISE (its loss negated, plus the entropy bonus), with graph
    kl: Callable[[], Tensor]  # mean KL(pi_old || pi_theta) over the batch, pi_old detached, with graph
    fvp_kl: Callable[[], Tensor]  # the KL of the Fisher-vector products (every trust_region.fvp_subsample-th observation)
    config: TrustRegionConfig  # the recipe's trust_region section (delta, CG and line-search settings)


#: A full-batch policy step: ``inputs -> statistics`` (python floats, see ``natural_gradient_step``).
PolicyStep = Callable[[PolicyStepInputs], dict[str, float]]


@dataclass(frozen=True)
class TrustRegion:
    """One ``trust_region.kind``."""

    #: a full-batch step replacing the optimiser's (the recipe then has no policy optimiser); None = first-order minibatch steps
    step: Optional[PolicyStep] = None
    #: ``trust_region config -> KL check`` the first-order loop's hooks apply; None = no check
    early_stop: Optional[Callable[[TrustRegionConfig], KLEarlyStop]] = None


def _early_stop(c: TrustRegionConfig) -> KLEarlyStop:
    return KLEarlyStop(c.target_kl, c.scope, c.threshold)


def _natural(x: PolicyStepInputs) -> dict[str, float]:
    """NPG (Kakade 2001, *A Natural Policy Gradient*): the step to the KL radius delta, no line search."""
    c = x.config
    return natural_gradient_step(x.params, x.surrogate, x.kl, c.delta, cg_iters=c.cg_iters, cg_tol=c.cg_tol,
                                 damping=c.damping, fvp_kl_fn=x.fvp_kl, line_search=False)


def _trpo(x: PolicyStepInputs) -> dict[str, float]:
    """TRPO (Schulman et al. 2015, *Trust Region Policy Optimization*): the NPG direction, then a backtracking line search."""
    c = x.config
    return trpo_step(x.params, x.surrogate, x.kl, c.delta, cg_iters=c.cg_iters, cg_tol=c.cg_tol, damping=c.damping,
                     fvp_kl_fn=x.fvp_kl, max_backtracks=c.max_backtracks, backtrack_ratio=c.backtrack_ratio,
                     accept_kl_ratio=c.accept_kl_ratio)


#: The trust-region registry. A new trust region is its module, one :func:`register_trust_region`
#: call (or entry here) and its test; the recipe's choices read this dict.
TRUST_REGIONS: dict[str, TrustRegion] = {
    "none": TrustRegion(),
    "early_stop": TrustRegion(early_stop=_early_stop),
    "natural": TrustRegion(step=_natural),
    "trpo": TrustRegion(step=_trpo),
}


def register_trust_region(name: str, region: TrustRegion) -> None:
    """Make ``region`` the trust region ``trust_region.kind=name`` (the recipe accepts the name from now on).

    Raises:
        ValueError: if ``name`` is taken, or ``region`` sets both a full-batch step and an early stop
            (the early stop checks first-order steps, which a full-batch step replaces).
    """
    if name in TRUST_REGIONS:
        raise ValueError(f"trust region {name!r} is already registered; pick another name or del TRUST_REGIONS[{name!r}] first")
    if region.step is not None and region.early_stop is not None:
        raise ValueError(f"trust region {name!r} sets both step and early_stop; a full-batch step has no first-order steps to stop, so set one")
    TRUST_REGIONS[name] = region
