"""Several actor-critics of one architecture evaluated as one batched computation, with autograd.

Self-play trains one learner per side (IPPO, S-IPPO, MAPPO's actors); when the sides share an
architecture, their forwards are the same sequence of operations on different weights. Here the
``L`` models' weights are stacked along a leading learner dimension (in an update at every minibatch,
``torch.stack`` of the parameters themselves, so the graph reaches each model's own parameters and
``backward`` accumulates into each one's own gradient buffer; in a rollout once, since the policies
are fixed there: :func:`fused_actor_sampler`) and every layer is one ``torch.baddbmm`` over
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


def _plan(trunks: list[nn.Sequential], heads: list[nn.Linear] | None = None) -> list[object]:
    """The stacked layers of ``trunks`` (then ``heads``): per linear layer its weights ``[L, in, out]`` and biases
    ``[L, 1, out]`` stacked from every model's own parameters (in autograd's graph when grad is on), per
    activation its function. Stacking copies the weights, so a caller whose weights stay fixed (a rollout)
    builds the plan once."""
    plan: list[object] = []
    for k, m in enumerate(trunks[0]):
        plan.append(_stacked([t[k] for t in trunks]) if type(m) is nn.Linear else FUNCTIONAL_ACTIVATIONS[type(m)])
    if heads is not None:
        plan.append(_stacked(heads))
    return plan


def _stacked(layers: list[nn.Linear]) -> tuple[Tensor, Tensor]:
    w = torch.stack([la.weight for la in layers]).transpose(1, 2)  # [L, in, out]
    b = torch.stack([la.bias for la in layers]).unsqueeze(1)  # [L, 1, out]
    return w, b


def _apply(plan: list[object], x: Tensor) -> Tensor:
    """A plan on ``x`` [L, B, in]: one ``baddbmm`` per linear layer, each activation on the whole stack."""
    for step in plan:
        x = torch.baddbmm(step[1], x, step[0]) if isinstance(step, tuple) else step(x)  # type: ignore[operator, index]
    return x


def _actor_in(models: Sequence[nn.Module], xs: Sequence[Tensor]) -> Tensor:
    return torch.stack([m._actor_in(x) for m, x in zip(models, xs)])


def fused_forward(models: Sequence[nn.Module], obs: Sequence[Tensor], value: bool = True
                  ) -> list[tuple[Tensor, Tensor | None]]:
    """``[(model.forward(obs_l))]`` for every model, as one stacked computation: each model's
    ``(distribution parameters, raw value)`` (value ``None`` with ``value=False``: the actor alone).

    Every ``obs_l`` is ``[B, D]`` with the same ``B``; each model normalises its own with its own statistics.
    """
    from reciperl.nn.distributions import DiagGaussian

    xs = [m.normalize(o) for m, o in zip(models, obs)]
    out = _apply(_plan([m.actor_trunk for m in models], [m.actor_head for m in models]), _actor_in(models, xs))
    params = list(out.unbind(0))
    if isinstance(models[0].dist, DiagGaussian):  # the log-std is a parameter of each model, not a head output
        params = [torch.cat([o, m.log_std.clamp(m.log_std_min, m.log_std_max).expand_as(o)], -1) for m, o in zip(models, params)]
    if not value:
        return [(p, None) for p in params]
    hv = torch.stack([m._critic_in(x) for m, x in zip(models, xs)])
    v = _apply(_plan([m.critic_trunk for m in models], [m.critic_head for m in models]), hv).squeeze(-1)  # [L, B]
    return list(zip(params, v.unbind(0)))


def fused_actor_sampler(models: Sequence[nn.Module]):  # noqa: ANN201 - a closure
    """The rollout's per-step forward of every model: raw observations ``[obs_l]`` -> the actor heads' outputs
    (Gaussian mean, or logits). The policies are fixed during a rollout, so their stacked weights are built
    once here (as :meth:`~reciperl.nn.actor_critic.ActorCritic.rollout_sampler` hoists the std); the
    normalisers are read at every call, since the rollout updates them."""
    with torch.no_grad():
        plan = _plan([m.actor_trunk for m in models], [m.actor_head for m in models])

    def heads(obs: Sequence[Tensor]) -> list[Tensor]:
        return list(_apply(plan, _actor_in(models, [m.normalize(o) for m, o in zip(models, obs)])).unbind(0))

    return heads


__all__ = ["fused_actor_sampler", "fused_forward", "unfusable"]
