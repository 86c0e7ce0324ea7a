"""Policy-gradient surrogate losses: REINFORCE, IWPG, PPO-clip and PPO-penalty with adaptive β.

Every loss is to be *minimised*, i.e. it is the negated surrogate objective. Advantages and old
log-probabilities are detached inside: they are constants of the surrogate, and a stray graph
through them would silently change the gradient.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import torch
from torch import Tensor


def _check_same_shape(**tensors: Tensor) -> None:
    """Raise ``ValueError`` unless all tensors have one shape.

    Why: ``logp`` of shape ``[B]`` against advantages of shape ``[B, 1]`` broadcasts to ``[B, B]``
    and yields a wrong yet finite loss.
    """
    items = list(tensors.items())
    name0, t0 = items[0]
    for name, t in items[1:]:
        if t.shape != t0.shape:
            raise ValueError(f"{name} has shape {tuple(t.shape)} but {name0} has {tuple(t0.shape)}")


def vanilla_pg_loss(logp: Tensor, adv: Tensor) -> Tensor:
    r"""REINFORCE loss :math:`-\mathrm{mean}(\log\pi_\theta(a|s)\,\hat A)` (Williams 1992).

    Its gradient is the likelihood-ratio policy gradient estimate
    :math:`-\mathrm{mean}(\nabla\log\pi\,\hat A)`; only valid for data from the current policy.
    """
    _check_same_shape(logp=logp, adv=adv)
    return -(logp * adv.detach()).mean()


def iwpg_loss(logp: Tensor, logp_old: Tensor, adv: Tensor) -> Tensor:
    r"""Importance-weighted PG loss :math:`-\mathrm{mean}(r_\theta \hat A)`, :math:`r_\theta = \pi_\theta/\pi_{old}`.

    The conservative-policy-iteration surrogate :math:`L^{CPI}` (Kakade & Langford 2002; Schulman
    et al. 2017, eq. 6). At :math:`\theta = \theta_{old}` its gradient equals the REINFORCE one;
    the ratio keeps it correct for the further steps taken on the same batch.
    """
    _check_same_shape(logp=logp, logp_old=logp_old, adv=adv)
    ratio = torch.exp(logp - logp_old.detach())
    return -(ratio * adv.detach()).mean()


def clipped_surrogate_loss(logp: Tensor, logp_old: Tensor, adv: Tensor,
                           clip_eps: float) -> tuple[Tensor, Tensor]:
    r"""PPO clipped surrogate (Schulman et al. 2017, eq. 7), negated.

    .. math::
        L = -\mathrm{mean}\big(\min(r\hat A,\ \mathrm{clip}(r, 1-\epsilon, 1+\epsilon)\hat A)\big)

    The min makes it a pessimistic bound: the ratio is clipped only where moving it further would
    *improve* the objective (A > 0 and r > 1+ε, or A < 0 and r < 1−ε), so those samples give zero
    gradient, while changes that make the objective worse are never clipped away.

    Returns:
        ``(loss, clipfrac)`` where ``clipfrac = mean(|r − 1| > ε)`` (a detached diagnostic, the
        definition CleanRL and SB3 log; it also counts samples on the unclipped side of the min).
    """
    _check_same_shape(logp=logp, logp_old=logp_old, adv=adv)
    adv = adv.detach()
    ratio = torch.exp(logp - logp_old.detach())
    unclipped = ratio * adv
    clipped = torch.clamp(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * adv
    loss = -torch.min(unclipped, clipped).mean()
    clipfrac = ((ratio.detach() - 1.0).abs() > clip_eps).to(ratio.dtype).mean()
    return loss, clipfrac


def kl_penalty_loss(logp: Tensor, logp_old: Tensor, adv: Tensor, kl: Tensor,
                    beta: float) -> Tensor:
    r"""PPO adaptive-KL-penalty loss (Schulman et al. 2017, eq. 8), negated.

    .. math:: L = -\mathrm{mean}(r_\theta \hat A) + \beta\,\mathrm{KL}[\pi_{old}, \pi_\theta]

    ``kl`` is a scalar tensor supplied by the caller (differentiable w.r.t. θ, e.g. the analytic
    mean KL), because which estimator to use depends on the distribution family. Pair it with
    :class:`AdaptiveKLBeta` to update ``beta`` between iterations.
    """
    if kl.dim() != 0:
        raise ValueError(f"kl must be a scalar tensor (the batch-mean KL), got shape {tuple(kl.shape)}")
    return iwpg_loss(logp, logp_old, adv) + beta * kl


class AdaptiveKLBeta:
    """Adaptive KL-penalty coefficient β (Schulman et al. 2017, §4).

    After each policy update with mean KL ``d``: if ``d > target·tolerance`` then ``β ← β·factor``;
    if ``d < target/tolerance`` then ``β ← β/factor``; otherwise β is unchanged. The paper uses
    ``tolerance = 1.5`` and ``factor = 2`` and notes the result is insensitive to both.
    """

    def __init__(self, beta: float = 1.0, target: float = 0.01, factor: float = 2.0,
                 tolerance: float = 1.5) -> None:
        if beta <= 0:
            raise ValueError(f"beta must be > 0, got {beta}")
        if target <= 0:
            raise ValueError(f"target must be > 0, got {target}")
        # factor <= 1 or tolerance < 1 would invert or overlap the two branches.
        if factor <= 1:
            raise ValueError(f"factor must be > 1, got {factor}")
        if tolerance < 1:
            raise ValueError(f"tolerance must be >= 1, got {tolerance}")
        self.beta = float(beta)
        self.target = float(target)
        self.factor = float(factor)
        self.tolerance = float(tolerance)

    def update(self, kl: float) -> float:
        """Adapt β to the measured mean KL of the last update and return the new β."""
        kl = float(kl)  # accepts a 0-d tensor too
        if kl > self.target * self.tolerance:
            self.beta *= self.factor  # policy moved too far: penalise harder
        elif kl < self.target / self.tolerance:
            self.beta /= self.factor  # policy barely moved: relax the penalty
        return self.beta

    def state_dict(self) -> dict[str, float]:
        """Plain floats, so checkpoints stay loadable without this class's pickled state."""
        return {"beta": self.beta, "target": self.target, "factor": self.factor,
                "tolerance": self.tolerance}

    def load_state_dict(self, state: dict[str, float]) -> None:
        """Restore from :meth:`state_dict`; missing keys keep their current value."""
        for key in ("beta", "target", "factor", "tolerance"):
            if key in state:
                setattr(self, key, float(state[key]))

    def __repr__(self) -> str:
        return (f"AdaptiveKLBeta(beta={self.beta}, target={self.target}, factor={self.factor}, "
                f"tolerance={self.tolerance})")


@dataclass
class SurrogateInputs:
    """What one minibatch hands a policy objective (``objective.kind``) in the update loop."""

    logp: Tensor  # log pi_theta(a|s), with graph
    logp_old: Tensor  # behaviour log-probabilities
    adv: Tensor  # advantages (standardised when the recipe says so)
    kl: Callable[[], Tensor]  # differentiable mean analytic KL(pi_old || pi_theta), computed on demand
    clip_eps: float
    beta: float  # the adaptive KL coefficient (kind=kl_penalty)


def _vanilla(x: SurrogateInputs) -> tuple[Tensor, Optional[Tensor]]:
    return vanilla_pg_loss(x.logp, x.adv), None


def _iwpg(x: SurrogateInputs) -> tuple[Tensor, Optional[Tensor]]:
    return iwpg_loss(x.logp, x.logp_old, x.adv), None


def _clip(x: SurrogateInputs) -> tuple[Tensor, Optional[Tensor]]:
    return clipped_surrogate_loss(x.logp, x.logp_old, x.adv, x.clip_eps)


def _kl_penalty(x: SurrogateInputs) -> tuple[Tensor, Optional[Tensor]]:
    return kl_penalty_loss(x.logp, x.logp_old, x.adv, x.kl(), x.beta), None


#: A policy objective: ``inputs -> (loss to minimise, clip fraction or None)``.
Surrogate = Callable[[SurrogateInputs], tuple[Tensor, Optional[Tensor]]]

#: The policy-objective registry: ``objective.kind`` -> surrogate. A new objective is one function
#: here (with its loss above) or a :func:`register_objective` call, and its test. The first-order
#: loop minimises it per minibatch; NPG / TRPO maximise its negation on the full batch.
SURROGATES: dict[str, Surrogate] = {
    "vanilla": _vanilla,
    "iwpg": _iwpg,
    "clip": _clip,
    "kl_penalty": _kl_penalty,
}

#: Names of the built-in policy objectives (the recipe reads :data:`SURROGATES`, which registration extends).
POLICY_OBJECTIVES: tuple[str, ...] = tuple(SURROGATES)


def register_objective(name: str, fn: Surrogate) -> None:
    """Make ``fn`` the policy objective ``objective.kind=name`` (the recipe accepts the name from now on).

    Raises:
        ValueError: if ``name`` is taken.
    """
    if name in SURROGATES:
        raise ValueError(f"policy objective {name!r} is already registered; pick another name or del SURROGATES[{name!r}] first")
    SURROGATES[name] = fn
