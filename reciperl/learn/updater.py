"""One policy iteration's update: every objective x trust region x code-level ingredient, one loop.

The loop is CleanRL-shaped (epochs over shuffled minibatches) with the recipe's ingredients as
hooks: the objective picks the surrogate, the trust region either checks KL after steps
(early stopping) or replaces the gradient step by a natural-gradient / TRPO step, and the
code-level ingredients (advantage standardisation, entropy bonus, gradient clipping, KL-adaptive
learning rate) slot in where they act. The value function is trained in the joint loss or by its
own optimiser afterwards (sipga's separate value net).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from reciperl.learn.callbacks import CallbackList, OptimizerStep
from reciperl.learn.kl_hooks import KLHooks
from reciperl.learn.storage import Batch
from reciperl.nn.actor_critic import ActorCritic
from reciperl.nn.flat import FlatParameters
from reciperl.objectives.policy import SURROGATES, AdaptiveKLBeta, SurrogateInputs
from reciperl.objectives.value import value_loss
from reciperl.optim.grad_clip import clip_gradients
from reciperl.optim.schedules import KLAdaptiveLR
from reciperl.recipe.config import Recipe
from reciperl.trust_region.early_stop import KLEarlyStop
from reciperl.trust_region.kl import k3_kl
from reciperl.trust_region.natural import natural_gradient_step


class DivergenceError(RuntimeError):
    """A loss or parameter became NaN/inf; training stops and the last good checkpoint is kept."""


@dataclass
class UpdateState:
    """Mutable learner state that persists across iterations (and lives in checkpoints)."""

    optimizer: torch.optim.Optimizer | None
    value_optimizer: torch.optim.Optimizer | None
    kl_beta: AdaptiveKLBeta | None = None
    kl_lr: KLAdaptiveLR | None = None
    early_stop: KLEarlyStop | None = None
    generator: torch.Generator | None = None  # minibatch shuffling; owned by the trainer, saved in checkpoints
    policy_flat: FlatParameters | None = None  # contiguous policy parameters / gradients
    value_flat: FlatParameters | None = None  # contiguous value parameters / gradients

    def zero_grad(self, which: str = "joint") -> None:
        for f in ((self.policy_flat, self.value_flat) if which == "joint" else (self.value_flat,)):
            if f is not None:
                f.zero_grad()
    extra: dict[str, Any] = field(default_factory=dict)


def standardize(x: Tensor, with_mean: bool, eps: float = 1e-8) -> Tensor:
    """Advantage standardisation (section 3.3 of *The Successful Ingredients of Policy Gradient Algorithms*); optionally divide by std only."""
    if x.numel() < 2:
        return x - x.mean() if with_mean else x
    std = x.std()
    return ((x - x.mean()) if with_mean else x) / (std + eps)


def _check_finite(name: str, x: Tensor) -> None:
    if not torch.isfinite(x).all():
        raise DivergenceError(
            f"{name} became NaN/inf; training stopped (the last good checkpoint is kept). "
            "Lower the learning rate, enable code_level.grad_clip, or standardise observations/advantages."
        )


def update(model: ActorCritic, batch: Batch, r: Recipe, st: UpdateState, callbacks: CallbackList | None = None,
           learner: Any = None) -> dict[str, float]:
    """Optimise policy (and value) on one batch; returns the iteration's loss / KL statistics.

    ``callbacks`` get :meth:`~reciperl.learn.callbacks.Callback.on_optimizer_step` after every
    optimiser step (policy or joint, separate value, natural-gradient), with ``learner`` in the event.
    """
    cbs = callbacks if callbacks is not None and callbacks.has("on_optimizer_step") else None
    dist = model.dist
    code, obj, tr = r.code_level, r.objective, r.trust_region
    adv = batch.advantages
    if code.adv_norm == "batch":
        adv = standardize(adv, code.adv_norm_mean)
        batch = dataclasses.replace(batch, advantages=adv)
    var_y = batch.returns.var()
    explained_variance = float(1 - (batch.returns - batch.values).var() / var_y) if var_y > 0 else float("nan")
    if model.value_norm is not None:
        # value-target normalisation: moments of this batch's returns first, then the critic fits
        # standardised returns (and value clipping acts in standardised units)
        model.value_norm.update(batch.returns)
        batch = dataclasses.replace(batch, returns=model.value_norm(batch.returns), values=model.value_norm(batch.values))
    joint = r.value.optimizer == "joint"
    stats: dict[str, list[float]] = {k: [] for k in ("policy", "value", "entropy", "approx_kl", "clipfrac", "grad_norm")}

    if tr.kind in ("natural", "trpo"):
        stats.update(_natural_step(model, batch, adv, r, cbs, learner))
    else:
        stats.update(_gradient_epochs(model, batch, adv, r, st, cbs, learner))

    if not joint:
        stats["value"] = _value_update(model, batch, r, st, cbs, learner)

    with torch.no_grad():
        params_new = model.dist_params(batch.obs)
        full_kl = float(dist.kl(batch.dist_params, params_new).mean())
    if obj.kind == "kl_penalty" and st.kl_beta is not None:
        st.kl_beta.update(full_kl)
        stats["kl_beta"] = [st.kl_beta.beta]  # type: ignore[list-item]
    for p in model.parameters():
        _check_finite("a model parameter", p.data)

    out = {f"losses/{k}": (sum(v) / len(v)) for k, v in stats.items() if v and k in ("policy", "value", "entropy", "approx_kl", "clipfrac")}
    out["losses/kl"] = full_kl
    out["losses/grad_norm"] = sum(stats["grad_norm"]) / len(stats["grad_norm"]) if stats["grad_norm"] else float("nan")
    out["losses/explained_variance"] = explained_variance
    for k in ("early_stopped", "epochs_done", "optimizer_steps", "kl_beta"):
        if k in stats:
            out[f"trust_region/{k}"] = float(stats[k][0])  # type: ignore[arg-type]
    for k in ("cg_residual", "step_size", "accepted", "backtracks", "surrogate_improvement"):
        if k in stats:
            out[f"trust_region/{k}"] = float(stats[k])  # type: ignore[arg-type]
    return out


def _gradient_epochs(model: ActorCritic, batch: Batch, adv: Tensor, r: Recipe, st: UpdateState,
                     cbs: CallbackList | None = None, learner: Any = None) -> dict[str, Any]:
    """Epochs over shuffled minibatches of the first-order objectives (REINFORCE, IWPG, PPO, KL-penalty).

    The KL-driven ingredients act at their anchors' points (:class:`~reciperl.learn.kl_hooks.KLHooks`):
    before the step of the minibatch that measured the KL, after a step, or at the end of an epoch.
    Per-minibatch statistics stay tensors until the end of the iteration: converting each to a
    Python float costs more than the arithmetic on networks this small.
    """
    dist, code, obj = model.dist, r.code_level, r.objective
    joint = r.value.optimizer == "joint"
    surrogate, hooks = SURROGATES[obj.kind], KLHooks(model, batch, r, st)
    n = len(batch)
    size = math.ceil(n / r.update.minibatches) if r.update.minibatches > 0 else r.update.minibatch_size
    # the flat buffers: one tensor each instead of one per layer
    clip_policy, clip_value = [st.policy_flat.param], [st.value_flat.param] if joint else None
    clip_modules = model.policy_modules() + (model.value_modules() if joint else [])
    step_params = ("policy", "value") if joint else ("policy",)  # the flat buffers this optimiser steps
    pols, vals, ents, kls, clips, gns = [], [], [], [], [], []
    stopped, epochs_done, steps = False, 0, 0
    perm_once = torch.randperm(n, generator=st.generator) if r.update.shuffle == "once" else None
    for epoch in range(r.update.epochs):
        perm = perm_once if perm_once is not None else torch.randperm(n, generator=st.generator)
        epoch_kls: list[Tensor] = []
        shuffled = batch.index(perm)  # one gather per epoch; minibatches are then contiguous views
        for start in range(0, n, size):
            mb = shuffled.slice(start, start + size)
            a = standardize(mb.advantages, code.adv_norm_mean) if code.adv_norm == "minibatch" else mb.advantages
            params, v = model(mb.obs) if joint else (model.dist_params(mb.obs), None)
            if code.entropy_coef > 0:
                logp, entropy = dist.log_prob_entropy(params, mb.actions)
                entropy = entropy.mean()
            else:  # no bonus: keep the entropy (a logged statistic) out of the backward graph
                logp = dist.log_prob(params, mb.actions)
                with torch.no_grad():
                    entropy = dist.entropy(params.detach()).mean()
            with torch.no_grad():
                approx_kl = k3_kl(mb.logp, logp.detach()).mean()  # SB3/CleanRL's approx_kl, for logs
            if hooks.has_before and hooks.before_step(mb, params.detach(), approx_kl):
                stopped = True
                break
            pg, clipfrac = surrogate(SurrogateInputs(logp, mb.logp, a, lambda: dist.kl(mb.dist_params, params).mean(),
                                                     obj.clip_eps, st.kl_beta.beta if st.kl_beta is not None else 0.0))
            loss = pg - code.entropy_coef * entropy if code.entropy_coef > 0 else pg
            if joint:
                vl = value_loss(r.value.loss, v, mb.values, mb.returns, r.value.clip_eps, r.value.huber_delta, r.value.half)
                loss = loss + r.value.coef * vl
                vals.append(vl.detach())
            st.zero_grad("joint")
            loss.backward()
            grads = _gradients(st, *step_params) if cbs is not None and cbs.wants_gradients else None  # before clipping
            gns.append(clip_gradients(code.grad_clip_scope, code.grad_clip, clip_policy, clip_value, clip_modules))
            st.optimizer.step()
            epoch_kls.append(approx_kl)
            pols.append(pg.detach())
            ents.append(entropy.detach())
            if clipfrac is not None:
                clips.append(clipfrac)
            if cbs is not None:
                stats = {"policy": pols[-1], "entropy": ents[-1], "approx_kl": approx_kl, "grad_norm": torch.as_tensor(gns[-1]),
                         **({"value": vals[-1]} if joint else {}), **({"clipfrac": clipfrac} if clipfrac is not None else {})}
                cbs.on_optimizer_step(OptimizerStep(learner, model, mb, "policy", epoch, steps, stats, grads))
            steps += 1
            if hooks.has_after and hooks.after_step():
                stopped = True
                break
        kls.extend(epoch_kls)
        epochs_done += 1
        if stopped or hooks.end_of_epoch(epoch_kls):
            stopped = True
            break
    # losses are checked once per iteration (a per-minibatch check costs a sync each time); a
    # NaN anywhere poisons the parameters, which update() checks before anything is saved
    for name, xs in (("the policy loss", pols), ("the value loss", vals)):
        if xs:
            _check_finite(name, torch.stack(xs))
    mean = lambda xs: [float(torch.stack(xs).mean())] if xs else []  # noqa: E731
    return {"policy": mean(pols), "value": mean(vals), "entropy": mean(ents), "approx_kl": mean(kls),
            "clipfrac": mean(clips), "grad_norm": [sum(gns) / len(gns)] if gns else [],
            "early_stopped": [1.0 if stopped else 0.0], "epochs_done": [float(epochs_done)],
            "optimizer_steps": [float(steps)]}


def _gradients(st: UpdateState, *which: str) -> dict[str, Tensor]:
    """Copies of the flat gradients the step used (before clipping), for callbacks that asked for them."""
    flats = {"policy": st.policy_flat, "value": st.value_flat}
    return {k: flats[k].grad.clone() for k in which}


def _natural_step(model: ActorCritic, batch: Batch, adv: Tensor, r: Recipe, cbs: CallbackList | None = None,
                  learner: Any = None) -> dict[str, Any]:
    """NPG / TRPO on the full batch (Kakade 2001; Schulman et al. 2015)."""
    dist, tr = model.dist, r.trust_region
    ent = r.code_level.entropy_coef
    sub = slice(None, None, tr.fvp_subsample)

    def surrogate() -> Tensor:
        params = model.dist_params(batch.obs)
        logp = dist.log_prob(params, batch.actions)
        s = (torch.exp(logp - batch.logp) * adv).mean()
        return s + ent * dist.entropy(params).mean() if ent > 0 else s

    def kl() -> Tensor:
        return dist.kl(batch.dist_params, model.dist_params(batch.obs)).mean()

    def kl_fvp() -> Tensor:
        return dist.kl(batch.dist_params[sub], model.dist_params(batch.obs[sub])).mean()

    params_list = [p for p in model.policy_parameters() if p.requires_grad]
    res = natural_gradient_step(
        params_list, surrogate, kl, tr.delta,
        cg_iters=tr.cg_iters, cg_tol=tr.cg_tol, damping=tr.damping, fvp_kl_fn=kl_fvp,
        line_search=tr.kind == "trpo", max_backtracks=tr.max_backtracks,
        backtrack_ratio=tr.backtrack_ratio, accept_kl_ratio=tr.accept_kl_ratio,
    )
    with torch.no_grad():
        params = model.dist_params(batch.obs)
        logp = dist.log_prob(params, batch.actions)
        pg = -float((torch.exp(logp - batch.logp) * adv).mean())
        entropy = float(dist.entropy(params).mean())
    out: dict[str, Any] = {"policy": [pg], "entropy": [entropy], "approx_kl": [res.get("kl", float("nan"))],
                           "grad_norm": [res.get("grad_norm", float("nan"))]}
    if cbs is not None:
        # the natural step's gradient is the surrogate's (computed inside the step, never clipped)
        st_stats = {k: torch.as_tensor(float(v)) for k, v in res.items()}
        st_stats.update(policy=torch.as_tensor(pg), entropy=torch.as_tensor(entropy))
        cbs.on_optimizer_step(OptimizerStep(learner, model, batch, "natural", 0, 0, st_stats, None))
    out.update({k: res[k] for k in ("cg_residual", "step_size", "accepted", "backtracks", "surrogate_improvement") if k in res})
    return out


def _value_update(model: ActorCritic, batch: Batch, r: Recipe, st: UpdateState, cbs: CallbackList | None = None,
                  learner: Any = None) -> list[float]:
    """The separate value optimiser: epochs x minibatches of the value loss (sipga: Adam, 5 x 16)."""
    vc = r.value
    n = len(batch)
    size = math.ceil(n / vc.minibatches)
    losses: list[float] = []
    k = 0
    for epoch in range(vc.epochs):
        perm = torch.randperm(n, generator=st.generator)
        for i in range(0, n, size):
            idx = perm[i : i + size]
            v = model.value_raw(batch.obs[idx])
            loss = value_loss(vc.loss, v, batch.values[idx], batch.returns[idx], vc.clip_eps, vc.huber_delta, vc.half)
            _check_finite("the value loss", loss)
            st.zero_grad("value")
            loss.backward()
            grads = _gradients(st, "value") if cbs is not None and cbs.wants_gradients else None
            if r.code_level.grad_clip > 0 and r.code_level.grad_clip_scope == "per_module":
                for m in model.value_modules():
                    torch.nn.utils.clip_grad_norm_(m.parameters(), r.code_level.grad_clip)
            st.value_optimizer.step()
            losses.append(float(loss.detach()))
            if cbs is not None:
                cbs.on_optimizer_step(OptimizerStep(learner, model, batch.index(idx), "value", epoch, k, {"value": loss.detach()}, grads))
            k += 1
    return losses
