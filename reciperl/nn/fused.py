"""Several actor-critics of one architecture evaluated as one batched computation, with autograd.

Self-play trains one learner per side (IPPO, S-IPPO, MAPPO's actors); when the sides share an
architecture, their forwards are the same sequence of operations on different weights. Here the
``L`` models' weights are stacked along a leading learner dimension at every call (``torch.stack`` of
the parameters themselves, so the graph reaches each model's own parameters and ``backward``
accumulates into each one's own gradient buffer) and every layer is one ``torch.baddbmm`` over
``[L, B, in]`` inputs: one kernel per layer for all learners instead of one per learner. That halves
the operation count of two learners' updates and rollouts, which is what costs on a GPU, where
kernels of these sizes leave the device mostly idle. On a CPU the update's matmuls are
arithmetic-bound, so it saves little there (BENCHMARKS.md, "The second learner").

The gradients are exact: learner ``l``'s loss depends only on its slice of the stack, so the
gradient of the sum of the learners' losses is, for each learner, the gradient of its own loss.
The forward equals each model's own :meth:`~reciperl.nn.actor_critic.ActorCritic.forward` up to
float rounding (batched and plain matmuls sum in different orders; ~1e-7).
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

from reciperl.nn.mlp import FUNCTIONAL_ACTIVATIONS


def _signature(model: nn.Module) -> tuple | str:
    """A hashable architecture key of an ActorCritic, or why it cannot be fused (a string)."""
    from reciperl.nn.actor_critic import ActorCritic
    from reciperl.nn.distributions import Categorical, DiagGaussian

    if type(model) is not ActorCritic:
        return f"the model is a {type(model).__name__}, not reciperl's MLP ActorCritic"
    if model.shared or model.critic_trunk is None:
        return "network.shared=true (a shared trunk)"
    trunks = []
    for trunk in (model.actor_trunk, model.critic_trunk):
        parts: list[object] = []
        for m in trunk:
            if type(m) is nn.Linear and m.bias is not None:
                parts.append((m.in_features, m.out_features))
            elif type(m) in FUNCTIONAL_ACTIVATIONS:
                parts.append(repr(m))
            else:
                return f"the network has a {type(m).__name__} layer (network.encoder=cnn); fusing covers flat MLPs"
        trunks.append(tuple(parts))
    if not isinstance(model.dist, (Categorical, DiagGaussian)):
        return f"the action distribution is {type(model.dist).__name__}; fusing covers Categorical and DiagGaussian heads"
    p = model.actor_head.weight
    return (tuple(trunks), type(model.dist).__name__, model.actor_head.out_features, model.obs_dim,
            model._select_actor, model._select_critic, isinstance(getattr(model, "log_std", None), nn.Parameter),
            str(p.device), p.dtype)


def unfusable(models: Sequence[nn.Module]) -> str | None:
    """Why these models cannot run as one batched computation (``None``: they can)."""
    if len(models) < 2:
        return "fewer than two models"
    sigs = [_signature(m) for m in models]
    for s in sigs:
        if isinstance(s, str):
            return s
    if any(s != sigs[0] for s in sigs[1:]):
        return "the learners' networks differ in architecture (widths, activations, heads, observation sizes or device)"
    return None


def _trunk(trunks: list[nn.Sequential], x: Tensor) -> Tensor:
    """The stacked trunks on ``x`` [L, B, in]: one ``baddbmm`` per linear layer, the activation on the whole stack."""
    for k, m in enumerate(trunks[0]):
        if type(m) is nn.Linear:
            x = _linear([t[k] for t in trunks], x)
        else:
            x = FUNCTIONAL_ACTIVATIONS[type(m)](x)
    return x


def _linear(layers: list[nn.Linear], x: Tensor) -> Tensor:
    w = torch.stack([la.weight for la in layers])  # [L, out, in]
    b = torch.stack([la.bias for la in layers]).unsqueeze(1)  # [L, 1, out]
    return torch.baddbmm(b, x, w.transpose(1, 2))


def _dist_params(models: Sequence[nn.Module], h: Tensor) -> list[Tensor]:
    """Each model's distribution parameters from the stacked actor features ``h`` [L, B, d]."""
    from reciperl.nn.distributions import DiagGaussian

    out = _linear([m.actor_head for m in models], h)
    if not isinstance(models[0].dist, DiagGaussian):
        return list(out.unbind(0))
    res = []
    for m, o in zip(models, out.unbind(0)):
        log_std = m.log_std.clamp(m.log_std_min, m.log_std_max)
        res.append(torch.cat([o, log_std.expand_as(o)], -1))
    return res


def fused_forward(models: Sequence[nn.Module], obs: Sequence[Tensor], value: bool = True
                  ) -> list[tuple[Tensor, Tensor | None]]:
    """``[(model.forward(obs_l))]`` for every model, as one stacked computation: each model's
    ``(distribution parameters, raw value)`` (value ``None`` with ``value=False``: the actor alone).

    Every ``obs_l`` is ``[B, D]`` with the same ``B``; each model normalises its own with its own statistics.
    """
    xs = [m.normalize(o) for m, o in zip(models, obs)]
    h = _trunk([m.actor_trunk for m in models], torch.stack([m._actor_in(x) for m, x in zip(models, xs)]))
    params = _dist_params(models, h)
    if not value:
        return [(p, None) for p in params]
    hv = _trunk([m.critic_trunk for m in models], torch.stack([m._critic_in(x) for m, x in zip(models, xs)]))
    v = _linear([m.critic_head for m in models], hv).squeeze(-1)  # [L, B]
    return list(zip(params, v.unbind(0)))


def fused_actor_means(models: Sequence[nn.Module], obs: Sequence[Tensor]) -> list[Tensor]:
    """The actor heads' outputs (the Gaussian mean, or the logits) of every model, stacked: the rollout's per-step forward."""
    xs = [m._actor_in(m.normalize(o)) for m, o in zip(models, obs)]
    h = _trunk([m.actor_trunk for m in models], torch.stack(xs))
    return list(_linear([m.actor_head for m in models], h).unbind(0))


__all__ = ["fused_actor_means", "fused_forward", "unfusable"]
