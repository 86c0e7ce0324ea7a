"""One policy iteration's update: every objective x trust region x code-level ingredient, one loop.

The loop is CleanRL-shaped (epochs over shuffled minibatches) with the recipe's ingredients as
hooks: the objective picks the surrogate, the trust region either checks KL after steps
(early stopping) or replaces the gradient steps by a full-batch natural-gradient / TRPO step on that
surrogate, and the
code-level ingredients (advantage standardisation, entropy bonus, gradient clipping, KL-adaptive
learning rate) slot in where they act. The value function is trained in the joint loss or by its
own optimiser afterwards (sipga's separate value net).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from reciperl.learn.callbacks import CallbackList, OptimizerStep
from reciperl.learn.distributed import DistContext
from reciperl.learn.kl_hooks import KLHooks
from reciperl.learn.small_mlp import NumpyClipAdam
from reciperl.learn.storage import Batch
from reciperl.nn.actor_critic import ActorCritic
from reciperl.nn.flat import FlatParameters
from reciperl.objectives.bounds import ActionBounds
from reciperl.objectives.policy import SURROGATES, AdaptiveKLBeta, SurrogateInputs
from reciperl.objectives.value import value_loss
from reciperl.optim.factory import make_optimizer
from reciperl.optim.grad_clip import clip_gradients
from reciperl.optim.schedules import LR_SCHEDULES, KLAdaptiveLR, set_lr
from reciperl.recipe.config import Recipe
from reciperl.trust_region.early_stop import KLEarlyStop
from reciperl.trust_region.kl import k3_kl
from reciperl.trust_region.registry import TRUST_REGIONS, PolicyStep, PolicyStepInputs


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
    bounds: ActionBounds | None = None  # the action box of code_level.bounds_loss_coef (set by the Learner)
    parallel: DistContext | None = None  # a data-parallel run's context (global statistics and gradients); None: one process
    numpy_step: Any = None  # network.backend's NumPy gradient (reciperl.learn.small_mlp.NumpyStep), set by the Learner; None: autograd
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def for_recipe(cls, r: Recipe, policy_flat: FlatParameters, value_flat: FlatParameters,
                   generator: torch.Generator | None = None) -> "UpdateState":
        """The recipe's optimisers and KL-driven hooks, each read from its axis's registry entry."""
        joint = r.value.optimizer == "joint"
        region, schedule, o = TRUST_REGIONS[r.trust_region.kind], LR_SCHEDULES[r.lr.schedule], r.optimizer
        pol_params = [policy_flat.param, value_flat.param] if joint else [policy_flat.param]
        return cls(
            # a full-batch trust-region step (NPG, TRPO) replaces the policy optimiser
            optimizer=None if region.step is not None else make_optimizer(o.kind, pol_params, r.lr.lr, o.eps, o.momentum, o.alpha),
            value_optimizer=None if joint else make_optimizer("adam", [value_flat.param], r.value.lr, 1e-8),
            policy_flat=policy_flat,
            value_flat=value_flat,
            kl_beta=AdaptiveKLBeta(r.objective.kl_beta, r.objective.kl_target, r.objective.kl_beta_factor) if r.objective.kind == "kl_penalty" else None,
            kl_lr=schedule.kl_rule(r.lr.kl_variant, r.lr.kl_target) if schedule.kl_rule is not None else None,
            early_stop=region.early_stop(r.trust_region) if region.early_stop is not None else None,
            generator=generator,
        )

    def apply_lr_schedule(self, r: Recipe, progress: float) -> None:
        """Set the per-iteration learning rates of ``lr.schedule`` at ``progress`` (KL-driven rules act in the loop)."""
        at = LR_SCHEDULES[r.lr.schedule].per_iteration
        if at is None:
            return
        if self.optimizer is not None:
            set_lr(self.optimizer, at(r.lr.lr, r.lr.final, progress))
        if r.lr.anneal_value and self.value_optimizer is not None:
            set_lr(self.value_optimizer, at(r.value.lr, 0.0, progress))

    def zero_grad(self, which: str = "joint") -> None:
        for f in ((self.policy_flat, self.value_flat) if which == "joint" else (self.value_flat,)):
            if f is not None:
                f.zero_grad()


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
            "Continue from it with a lower learning rate: reciperl resume RUN --set lr.lr=<smaller> (e.g. a third of "
            "the recipe's); or enable code_level.grad_clip, or standardise observations/advantages, in a new run."
        )


def _bounds(r: Recipe, st: UpdateState) -> ActionBounds | None:
    """The action box of the bounds penalty, or ``None`` when it is off."""
    if r.code_level.bounds_loss_coef <= 0:
        return None
    if st.bounds is None:
        raise ValueError("code_level.bounds_loss_coef needs the action bounds: build the update state through a Learner "
                         "(or set UpdateState.bounds to reciperl.objectives.bounds.ActionBounds(action_space, margin))")
    return st.bounds


@dataclass
class UpdateJob:
    """One learner's update: its model, batch, recipe and state, with the callbacks and learner its events carry."""

    model: ActorCritic
    batch: Batch
    r: Recipe
    st: UpdateState
    callbacks: CallbackList | None = None
    learner: Any = None


def update(model: ActorCritic, batch: Batch, r: Recipe, st: UpdateState, callbacks: CallbackList | None = None,
           learner: Any = None) -> dict[str, float]:
    """Optimise policy (and value) on one batch; returns the iteration's loss / KL statistics.

    ``callbacks`` get :meth:`~reciperl.learn.callbacks.Callback.on_optimizer_step` after every
    optimiser step (policy or joint, separate value, natural-gradient), with ``learner`` in the event.
    """
    return update_many([UpdateJob(model, batch, r, st, callbacks, learner)])[0]


def fusion_blocker(parts: list[tuple[ActorCritic, Recipe, UpdateState, int]]) -> str | None:
    """Why these updates cannot run as one batched computation (``None``: they can; :func:`update_many`).

    ``parts``: each learner's ``(model, recipe, update state, batch size)``.
    """
    from reciperl.nn.fused import unfusable

    why = unfusable([m for m, _, _, _ in parts])
    if why is not None:
        return why
    for _, r, st, _ in parts:
        if TRUST_REGIONS[r.trust_region.kind].step is not None:
            return f"trust_region.kind={r.trust_region.kind} takes full-batch steps"
        if st.numpy_step is not None:
            return "network.backend=numpy computes its own gradients"
    if len({r.value.optimizer == "joint" for _, r, _, _ in parts}) > 1:
        return "one learner trains its value in the joint loss and another by its own optimiser (value.optimizer)"
    if len({(n, _minibatch_size(n, r)) for _, r, _, n in parts}) > 1:
        return "the learners' batches or minibatches differ in size (e.g. per-env opponent mixing holds fewer envs for one side)"
    return None


def update_many(jobs: list[UpdateJob], fused: bool = False) -> list[dict[str, float]]:
    """Every job's :func:`update`; ``fused``: the first-order minibatch loops of all jobs in lock step, each
    minibatch's forward and backward one batched computation over the learners (:mod:`reciperl.nn.fused`).

    Each learner keeps its own minibatch order (its generator), optimiser state, gradient clip, KL hooks
    and learning-rate rule, and every ``on_optimizer_step`` fires per learner with its own minibatch and
    pre-clip gradients, so the result equals separate updates up to float rounding. A learner whose KL
    hook stops its loop drops out; the others go on. ``fused`` with jobs that cannot fuse
    (:func:`fusion_blocker`) raises ``ValueError`` naming why.
    """
    if not fused or len(jobs) < 2:
        return [_update_one(j) for j in jobs]
    why = fusion_blocker([(j.model, j.r, j.st, len(j.batch)) for j in jobs])
    if why is not None:
        raise ValueError(f"the learners cannot update as one batched computation: {why}; set multiagent.fuse_learners=never")
    return _update_fused(jobs)


def _update_one(j: UpdateJob) -> dict[str, float]:
    batch, adv, ev = _prepare(j)
    region = TRUST_REGIONS[j.r.trust_region.kind]
    cbs = _event_callbacks(j)
    if region.step is not None:
        stats = _full_batch_step(j.model, batch, adv, j.r, j.st, region.step, cbs, j.learner)
    else:
        stats = _gradient_epochs([(j, batch, adv)])[0]
    return _conclude(j, batch, stats, ev)


def _update_fused(jobs: list[UpdateJob]) -> list[dict[str, float]]:
    prepared = [_prepare(j) for j in jobs]
    stats = _gradient_epochs([(j, b, a) for j, (b, a, _) in zip(jobs, prepared)], fused=True)
    return [_conclude(j, b, s, ev) for j, (b, _, ev), s in zip(jobs, prepared, stats)]


def _event_callbacks(j: UpdateJob) -> CallbackList | None:
    return j.callbacks if j.callbacks is not None and j.callbacks.has("on_optimizer_step") else None


def _prepare(j: UpdateJob) -> tuple[Batch, Tensor, float]:
    """Before the policy loop: batch advantage standardisation, explained variance, value-target normalisation."""
    model, batch, r, st = j.model, j.batch, j.r, j.st
    code = r.code_level
    adv = batch.advantages
    if code.adv_norm == "batch":
        adv = standardize(adv, code.adv_norm_mean) if st.parallel is None else st.parallel.standardize(adv, code.adv_norm_mean)
        batch = dataclasses.replace(batch, advantages=adv)
    var_y = batch.returns.var()
    explained_variance = float(1 - (batch.returns - batch.values).var() / var_y) if var_y > 0 else float("nan")
    if model.value_norm is not None:
        # value-target normalisation: moments of this batch's returns first, then the critic fits
        # standardised returns (and value clipping acts in standardised units)
        model.value_norm.update(batch.returns)
        batch = dataclasses.replace(batch, returns=model.value_norm(batch.returns), values=model.value_norm(batch.values))
    return batch, adv, explained_variance


def _conclude(j: UpdateJob, batch: Batch, policy_stats: dict[str, Any], explained_variance: float) -> dict[str, float]:
    """After the policy loop: the separate value update, the full-batch KL and its adaptive beta, the finiteness check."""
    model, r, st = j.model, j.r, j.st
    stats: dict[str, list[float]] = {k: [] for k in ("policy", "value", "entropy", "approx_kl", "clipfrac", "grad_norm")}
    stats.update(policy_stats)
    if r.value.optimizer != "joint":
        stats["value"] = _value_update(model, batch, r, st, _event_callbacks(j), j.learner)

    with torch.no_grad():
        params_new = model.dist_params(batch.obs)
        kl_mean = model.dist.kl(batch.dist_params, params_new).mean()
        full_kl = float(kl_mean if st.parallel is None else st.parallel.mean_(kl_mean))  # every rank's batch is the same size
    if st.kl_beta is not None:  # the adaptive-beta hook (objective.kind=kl_penalty), on the full-batch KL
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


def _minibatch_size(n: int, r: Recipe) -> int:
    return math.ceil(n / r.update.minibatches) if r.update.minibatches > 0 else r.update.minibatch_size


class _MinibatchLoop:
    """One update's first-order loop: its constants, its KL hooks and its per-step statistics.

    Statistics stay tensors until the end of the iteration: converting each to a Python float costs
    more than the arithmetic on networks this small.
    """

    def __init__(self, model: ActorCritic, batch: Batch, r: Recipe, st: UpdateState,
                 cbs: CallbackList | None, learner: Any) -> None:
        self.model, self.r, self.st, self.cbs, self.learner = model, r, st, cbs, learner
        self.joint = r.value.optimizer == "joint"
        self.surrogate, self.hooks = SURROGATES[r.objective.kind], KLHooks(model, batch, r, st)
        self.beta = st.kl_beta.beta if st.kl_beta is not None else 0.0  # adapted only after the loop
        self.bounds = _bounds(r, st)
        # the flat buffers: one tensor each instead of one per layer
        self.clip_policy, self.clip_value = [st.policy_flat.param], [st.value_flat.param] if self.joint else None
        self.clip_modules = model.policy_modules() + (model.value_modules() if self.joint else [])
        self.step_params = ("policy", "value") if self.joint else ("policy",)  # the flat buffers this optimiser steps
        self.flats = [st.policy_flat, st.value_flat] if self.joint else [st.policy_flat]
        self.rec: dict[str, list[Tensor]] = {k: [] for k in ("policy", "value", "entropy", "approx_kl", "clipfrac", "grad_norm")}
        self.steps = 0
        n = len(batch)
        # the minibatch size, and the layout every optimiser-step event carries
        self.size = _minibatch_size(n, r)
        self.steps_per_epoch, self.epochs = math.ceil(n / self.size), r.update.epochs
        self.fast = st.numpy_step
        # ... and its clip + Adam step where they are torch's global clip and plain Adam
        self.fast_opt = (NumpyClipAdam(st.optimizer, [f.param for f in self.flats])
                         if self.fast is not None and NumpyClipAdam.supported(st.optimizer, r.code_level.grad_clip_scope) else None)

    def advantages(self, mb: Batch) -> Tensor:
        """The minibatch's advantages, standardised here when ``code_level.adv_norm=minibatch``."""
        a, code = mb.advantages, self.r.code_level
        if code.adv_norm == "minibatch":
            a = standardize(a, code.adv_norm_mean) if self.st.parallel is None else self.st.parallel.standardize(a, code.adv_norm_mean)
        return a

    def step(self, mb: Batch, epoch: int) -> bool:
        """One minibatch: forward, pre-step KL hook, objective, backward, clip, step, post-step hook; True = stop."""
        a, m = self.advantages(mb), self.model
        if self.fast is not None:
            return self.numpy_step(mb, a, epoch)
        params, v = m(mb.obs) if self.joint else (m.dist_params(mb.obs), None)
        loss = self.loss(mb, a, params, v)
        if loss is None:
            return True
        self.st.zero_grad("joint")
        loss.backward()
        return self.finish(mb, epoch, *self.pending)

    def loss(self, mb: Batch, a: Tensor, params: Tensor, v: Tensor | None) -> Tensor | None:
        """The minibatch's loss from the forward's outputs (its statistics kept in ``pending`` for :meth:`finish`);
        ``None`` when the pre-step KL hook ends the loop instead."""
        m, r, code = self.model, self.r, self.r.code_level
        if code.entropy_coef > 0:
            logp, entropy = m.dist.log_prob_entropy(params, mb.actions)
            entropy = entropy.mean()
        else:  # no bonus: keep the entropy (a logged statistic) out of the backward graph
            logp = m.dist.log_prob(params, mb.actions)
            with torch.no_grad():
                entropy = m.dist.entropy(params.detach()).mean()
        with torch.no_grad():
            approx_kl = k3_kl(mb.logp, logp.detach()).mean()  # SB3/CleanRL's approx_kl, for logs
        if self.hooks.has_before and self.hooks.before_step(mb, params.detach(), approx_kl):
            return None  # e.g. SB3's early stop: this minibatch's step would exceed the KL target
        kl = lambda: m.dist.kl(mb.dist_params, params).mean()  # noqa: E731  (computed only if the objective asks)
        pg, clipfrac = self.surrogate(SurrogateInputs(logp, mb.logp, a, kl, r.objective.clip_eps, self.beta))
        loss = pg - code.entropy_coef * entropy if code.entropy_coef > 0 else pg
        if self.bounds is not None:  # rl_games' bounds loss on the Gaussian mean
            loss = loss + code.bounds_loss_coef * self.bounds.loss(m.dist.mode(params))
        vl = None
        if self.joint:
            vl = value_loss(r.value.loss, v, mb.values, mb.returns, r.value.clip_eps, r.value.huber_delta, r.value.half)
            loss = loss + r.value.coef * vl
        self.pending = (pg, vl, entropy, approx_kl, clipfrac)
        return loss

    def numpy_step(self, mb: Batch, a: Tensor, epoch: int) -> bool:
        """:meth:`step` with the gradient from ``network.backend``'s NumPy forward and backward
        (:mod:`reciperl.learn.small_mlp`); the hooks, clip, optimiser step and callbacks are :meth:`finish`'s."""
        fast = self.fast
        params, _, logp = fast.forward(mb.obs, mb.actions)
        logp_old = mb.logp.numpy()
        ratio_log = logp.numpy() - logp_old
        approx_kl = torch.tensor(float((np.expm1(ratio_log) - ratio_log).mean()))  # k3, as the autograd path logs
        if self.hooks.has_before and self.hooks.before_step(mb, params, approx_kl):
            return True
        pg, vl, entropy, clipfrac = fast.backward(a.numpy(), logp_old, mb.values.numpy(), mb.returns.numpy(),
                                                  self.r.code_level.entropy_coef > 0)
        return self.finish(mb, epoch, torch.tensor(pg), torch.tensor(vl), torch.tensor(entropy), approx_kl, torch.tensor(clipfrac))

    def finish(self, mb: Batch, epoch: int, pg: Tensor, vl: Tensor | None, entropy: Tensor, approx_kl: Tensor,
               clipfrac: Tensor | None) -> bool:
        """After the gradient: data-parallel mean, the callbacks' pre-clip gradients, clip, optimiser step, statistics,
        ``on_optimizer_step`` and the post-step KL hook; True = stop."""
        m, st, code = self.model, self.st, self.r.code_level
        if st.parallel is not None:  # the global minibatch's gradient (equal shares: the mean of the ranks' means), before clipping
            for f in self.flats:
                st.parallel.mean_(f.grad)
        grads = _gradients(st, *self.step_params) if self.cbs is not None and self.cbs.wants_gradients else None  # before clipping
        if self.fast_opt is not None:
            gn = self.fast_opt.clip(code.grad_clip)
            self.fast_opt.step()
        else:
            gn = clip_gradients(code.grad_clip_scope, code.grad_clip, self.clip_policy, self.clip_value, self.clip_modules,
                                as_tensor=True)  # read once per iteration, with the other statistics
            st.optimizer.step()
        self.record(pg, vl, entropy, approx_kl, clipfrac, gn)
        if self.cbs is not None:
            self.cbs.on_optimizer_step(OptimizerStep(self.learner, m, mb, "policy", epoch, self.steps, self.last(clipfrac), grads,
                                                     self.steps_per_epoch, self.epochs))
        self.steps += 1
        return self.hooks.has_after and self.hooks.after_step()

    def record(self, pg: Tensor, vl: Tensor | None, entropy: Tensor, approx_kl: Tensor, clipfrac: Tensor | None,
               gn: Tensor | float) -> None:
        rec = self.rec
        rec["policy"].append(pg.detach())
        rec["entropy"].append(entropy.detach())
        rec["approx_kl"].append(approx_kl)
        rec["grad_norm"].append(gn)  # type: ignore[arg-type]
        if vl is not None:
            rec["value"].append(vl.detach())
        if clipfrac is not None:
            rec["clipfrac"].append(clipfrac)

    def last(self, clipfrac: Tensor | None) -> dict[str, Tensor]:
        """The last step's statistics (with its clip fraction, if its objective gave one), as the event carries them."""
        rec = self.rec
        out = {"policy": rec["policy"][-1], "entropy": rec["entropy"][-1], "approx_kl": rec["approx_kl"][-1],
               "grad_norm": torch.as_tensor(rec["grad_norm"][-1])}
        if self.joint:
            out["value"] = rec["value"][-1]
        if clipfrac is not None:
            out["clipfrac"] = clipfrac
        return out


def _gradient_epochs(jobs: list[tuple[UpdateJob, Batch, Tensor]], fused: bool = False) -> list[dict[str, Any]]:
    """Epochs over shuffled minibatches of the first-order objectives (REINFORCE, IWPG, PPO, KL-penalty).

    The KL-driven ingredients act at their anchors' points (:class:`~reciperl.learn.kl_hooks.KLHooks`):
    before the step of the minibatch that measured the KL, after a step, or at the end of an epoch.

    ``jobs``: one learner's update, or several in lock step (``fused``: each minibatch of every learner
    still in its loop is one batched forward and one backward, :func:`_fused_step`); each keeps its
    own shuffles, hooks and statistics.
    """
    loops = [_MinibatchLoop(j.model, batch, j.r, j.st, _event_callbacks(j), j.learner) for j, batch, _ in jobs]
    batches = [batch for _, batch, _ in jobs]
    L = len(loops)
    stopped, epochs_done = [False] * L, [0] * L
    perm_once = [torch.randperm(len(b), generator=lp.st.generator) if lp.r.update.shuffle == "once" else None
                 for lp, b in zip(loops, batches)]
    for epoch in range(max(lp.epochs for lp in loops)):
        live = [i for i in range(L) if not stopped[i] and epoch < loops[i].epochs]
        if not live:
            break
        shuffled, first = {}, {}
        for i in live:
            perm = perm_once[i] if perm_once[i] is not None else torch.randperm(len(batches[i]), generator=loops[i].st.generator)
            shuffled[i] = batches[i].index(perm)  # one gather per epoch; minibatches are then contiguous views
            first[i] = len(loops[i].rec["approx_kl"])
        for k in range(max(loops[i].steps_per_epoch for i in live)):
            group = [i for i in live if not stopped[i] and k < loops[i].steps_per_epoch]
            mbs = [shuffled[i].slice(k * loops[i].size, (k + 1) * loops[i].size) for i in group]
            if fused and len(group) > 1:
                stops = _fused_step([loops[i] for i in group], mbs, epoch)
            else:
                stops = [loops[i].step(mb, epoch) for i, mb in zip(group, mbs)]
            for i, stop in zip(group, stops):
                stopped[i] = stopped[i] or stop
        for i in live:
            epochs_done[i] += 1
            if stopped[i] or loops[i].hooks.end_of_epoch(loops[i].rec["approx_kl"][first[i]:]):
                stopped[i] = True
    return [_loop_stats(lp, s, e) for lp, s, e in zip(loops, stopped, epochs_done)]


def _fused_step(loops: list[_MinibatchLoop], mbs: list[Batch], epoch: int) -> list[bool]:
    """One minibatch of every loop: one stacked forward (:func:`reciperl.nn.fused.fused_forward`), each loop's
    loss and pre-step hook, one backward of their sum (each learner's gradient is its own loss's), then each
    loop's clip, step, callbacks and post-step hook (:meth:`_MinibatchLoop.finish`); True = that loop stops."""
    from reciperl.nn.fused import fused_forward

    advs = [lp.advantages(mb) for lp, mb in zip(loops, mbs)]
    outs = fused_forward([lp.model for lp in loops], [mb.obs for mb in mbs], value=loops[0].joint)
    stops = [False] * len(loops)
    losses: list[Tensor] = []
    stepping: list[int] = []
    for i, (lp, mb, a, (params, v)) in enumerate(zip(loops, mbs, advs, outs)):
        loss = lp.loss(mb, a, params, v)
        if loss is None:
            stops[i] = True
        else:
            losses.append(loss)
            stepping.append(i)
    if not losses:
        return stops
    for i in stepping:
        loops[i].st.zero_grad("joint")
    torch.stack(losses).sum().backward()  # a stopped learner's slice gets a zero gradient, added to a buffer it no longer steps
    for i in stepping:
        stops[i] = loops[i].finish(mbs[i], epoch, *loops[i].pending)
    return stops


def _loop_stats(loop: _MinibatchLoop, stopped: bool, epochs_done: int) -> dict[str, Any]:
    rec, gns = loop.rec, loop.rec["grad_norm"]
    # losses are checked once per iteration (a per-minibatch check costs a sync each time); a
    # NaN anywhere poisons the parameters, which update() checks before anything is saved
    for name, xs in (("the policy loss", rec["policy"]), ("the value loss", rec["value"])):
        if xs:
            _check_finite(name, torch.stack(xs))
    mean = lambda xs: [float(torch.stack(xs).mean())] if xs else []  # noqa: E731
    return {"policy": mean(rec["policy"]), "value": mean(rec["value"]), "entropy": mean(rec["entropy"]),
            "approx_kl": mean(rec["approx_kl"]), "clipfrac": mean(rec["clipfrac"]),
            "grad_norm": [float(sum(gns) / len(gns))] if gns else [],  # the iteration's one read of the norms
            "early_stopped": [1.0 if stopped else 0.0], "epochs_done": [float(epochs_done)],
            "optimizer_steps": [float(loop.steps)]}


def _gradients(st: UpdateState, *which: str) -> dict[str, Tensor]:
    """Copies of the flat gradients the step used (before clipping), for callbacks that asked for them."""
    flats = {"policy": st.policy_flat, "value": st.value_flat}
    return {k: flats[k].grad.clone() for k in which}


def _full_batch_step(model: ActorCritic, batch: Batch, adv: Tensor, r: Recipe, st: UpdateState, step: PolicyStep,
                     cbs: CallbackList | None = None, learner: Any = None) -> dict[str, Any]:
    """A full-batch trust-region step (NPG: Kakade 2001; TRPO: Schulman et al. 2015) on the recipe's objective.

    The surrogate maximised is the objective registry's loss negated (for ``iwpg``, the conservative
    policy iteration surrogate mean(r A) of *Trust Region Policy Optimization*, eq. 14), plus the entropy bonus.
    """
    dist, obj, ent = model.dist, r.objective, r.code_level.entropy_coef
    objective = SURROGATES[obj.kind]
    beta = st.kl_beta.beta if st.kl_beta is not None else 0.0
    sub = slice(None, None, r.trust_region.fvp_subsample)

    def loss(params: Tensor) -> Tensor:
        """The objective's loss (to minimise) on the whole batch at these distribution parameters."""
        kl_at = lambda: dist.kl(batch.dist_params, params).mean()  # noqa: E731
        return objective(SurrogateInputs(dist.log_prob(params, batch.actions), batch.logp, adv, kl_at, obj.clip_eps, beta))[0]

    bounds = _bounds(r, st)

    def surrogate() -> Tensor:
        params = model.dist_params(batch.obs)
        s = -loss(params)
        if bounds is not None:
            s = s - r.code_level.bounds_loss_coef * bounds.loss(dist.mode(params))
        return s + ent * dist.entropy(params).mean() if ent > 0 else s

    def kl() -> Tensor:
        return dist.kl(batch.dist_params, model.dist_params(batch.obs)).mean()

    def kl_fvp() -> Tensor:
        return dist.kl(batch.dist_params[sub], model.dist_params(batch.obs[sub])).mean()

    params_list = [p for p in model.policy_parameters() if p.requires_grad]
    res = step(PolicyStepInputs(params_list, surrogate, kl, kl_fvp, r.trust_region))
    with torch.no_grad():
        params = model.dist_params(batch.obs)
        pg = float(loss(params))
        entropy = float(dist.entropy(params).mean())
    out: dict[str, Any] = {"policy": [pg], "entropy": [entropy], "approx_kl": [res.get("kl", float("nan"))],
                           "grad_norm": [res.get("grad_norm", float("nan"))]}
    if cbs is not None:
        # the natural step's gradient is the surrogate's (computed inside the step, never clipped)
        st_stats = {k: torch.as_tensor(float(v)) for k, v in res.items()}
        st_stats.update(policy=torch.as_tensor(pg), entropy=torch.as_tensor(entropy))
        cbs.on_optimizer_step(OptimizerStep(learner, model, batch, "natural", 0, 0, st_stats, None, 1, 1))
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
            if st.parallel is not None:
                st.parallel.mean_(st.value_flat.grad)
            grads = _gradients(st, "value") if cbs is not None and cbs.wants_gradients else None
            if r.code_level.grad_clip > 0 and r.code_level.grad_clip_scope == "per_module":
                for m in model.value_modules():
                    torch.nn.utils.clip_grad_norm_(m.parameters(), r.code_level.grad_clip)
            st.value_optimizer.step()
            losses.append(float(loss.detach()))
            if cbs is not None:
                cbs.on_optimizer_step(OptimizerStep(learner, model, batch.index(idx), "value", epoch, k, {"value": loss.detach()}, grads,
                                                    math.ceil(n / size), vc.epochs))
            k += 1
    return losses
