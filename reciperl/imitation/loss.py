"""The imitation loss: how far the policy is from the expert's actions.

Behaviour cloning ("An Introduction to Deep Reinforcement and Imitation Learning", section on
behaviour cloning) minimises over expert pairs (s, a*)

    L(θ) = −E[log π_θ(a* | s)] − c_H · E[H(π_θ(· | s))] + λ · ‖θ‖²,

the negative log-likelihood of the expert's action (a categorical for discrete actions, the diagonal
Gaussian for continuous ones), with an optional entropy bonus c_H and L2 penalty λ on the policy's
weights (not its log std). For continuous actions ``mse`` / ``huber`` regress the Gaussian's mean on
a* instead (the log std then gets no gradient; the deterministic policy is the mean either way).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

IMITATION_LOSSES = ("nll", "mse", "huber")


def policy_weights(model: torch.nn.Module) -> list[Tensor]:
    """The policy's weights and biases the L2 term covers (its trunk and head; not the log std)."""
    return [p for m in model.policy_modules() for p in m.parameters()]


def imitation_loss(model: torch.nn.Module, obs: Tensor, target: Tensor, kind: str = "nll", entropy_coef: float = 0.0,
                   l2: float = 0.0) -> tuple[Tensor, dict[str, Tensor]]:
    """The loss on a minibatch of raw observations and expert actions; returns (loss, detached parts).

    Parts: ``data`` (the NLL / MSE / Huber term), ``entropy`` (mean policy entropy), ``l2`` (the sum of
    squared weights), and for discrete actions ``accuracy`` (mode == expert action).
    """
    if kind not in IMITATION_LOSSES:
        raise ValueError(f"unknown imitation loss {kind!r}; choose one of {', '.join(IMITATION_LOSSES)}")
    dist = model.dist
    params = model.dist_params(obs)
    if kind == "nll":
        data = -dist.log_prob(params, target).mean()
    elif dist.discrete:
        raise ValueError(f"imitation.loss={kind} regresses a continuous action's mean; discrete actions use imitation.loss=nll")
    elif kind == "mse":
        data = F.mse_loss(dist.mode(params), target)
    else:
        data = F.huber_loss(dist.mode(params), target)
    entropy = dist.entropy(params).mean()
    sq = torch.stack([p.pow(2).sum() for p in policy_weights(model)]).sum() if l2 > 0 else torch.zeros((), device=obs.device)
    loss = data - entropy_coef * entropy + l2 * sq
    parts = {"data": data.detach(), "entropy": entropy.detach(), "l2": sq.detach()}
    if dist.discrete:
        parts["accuracy"] = (dist.mode(params) == target).float().mean().detach()
    return loss, parts


__all__ = ["IMITATION_LOSSES", "imitation_loss", "policy_weights"]
