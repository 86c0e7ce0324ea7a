"""The KL-driven ingredients at their documented points of the first-order update loop.

Two ingredients read the KL between the behaviour policy and the policy being optimised: KL early
stopping (``trust_region.kind=early_stop``) and the KL-adaptive learning rate
(``lr.schedule=kl_adaptive``). Each anchor applies them at a different point, and the point
changes the result, so each scope is one hook of :class:`KLHooks`:

* :meth:`KLHooks.before_step` (scope ``minibatch``): the KL of this minibatch's forward pass,
  before its step. rsl_rl's adaptive rate sets the rate this very step uses (rsl_rl
  ``algorithms/ppo.py``); SB3's early stop skips the step that would exceed ``threshold x
  target_kl`` and ends the loop (SB3 ``ppo.py``).
* :meth:`KLHooks.after_step` (scope ``step``): the full-batch analytic KL after each step; the
  ESC criterion of the sipga code ends the loop once it exceeds the target.
* :meth:`KLHooks.end_of_epoch` (scope ``epoch``): skrl's ``KLAdaptiveLR`` with the epoch's mean k3
  KL; CleanRL's early stop with the last minibatch's k3 KL.
"""

from __future__ import annotations

from torch import Tensor

import torch

from reciperl.learn.storage import Batch
from reciperl.nn.actor_critic import ActorCritic
from reciperl.optim.schedules import get_lr, set_lr
from reciperl.recipe.config import Recipe
from reciperl.trust_region.kl import k3_kl


class KLHooks:
    """The recipe's early stop and KL-adaptive rate, bound to one update's model, batch and optimiser."""

    def __init__(self, model: ActorCritic, batch: Batch, recipe: Recipe, state: object) -> None:
        self.model, self.batch, self.tr = model, batch, recipe.trust_region
        self.optimizer = state.optimizer  # type: ignore[attr-defined]
        self.kl_lr, self.early_stop = state.kl_lr, state.early_stop  # type: ignore[attr-defined]
        self.scope_lr = self.kl_lr.scope if self.kl_lr is not None else None
        self.scope_stop = self.early_stop.scope if self.early_stop is not None else None
        # which hooks have work: the loop skips the others (a call per minibatch is not free here)
        self.has_before = "minibatch" in (self.scope_lr, self.scope_stop)
        self.has_after = self.scope_stop == "step"
        # a data-parallel run measures every KL over all ranks' data (each rank holds an equal share), so
        # every rank makes the same decision; one process reads its own measure
        ctx = getattr(state, "parallel", None)
        self.reduce = ctx.mean if ctx is not None else (lambda t: t)

    @torch.no_grad()
    def before_step(self, mb: Batch, params: Tensor, approx_kl: Tensor) -> bool:
        """Minibatch scope, on this minibatch's pre-step KL; True = do not step, end the loop."""
        if self.scope_lr == "minibatch":
            kl = float(self.reduce(self.model.dist.kl(mb.dist_params, params).mean()))
            set_lr(self.optimizer, self.kl_lr.step(kl, get_lr(self.optimizer)))
        if self.scope_stop == "minibatch":
            kl = float(self.reduce(approx_kl if self.tr.kl_estimator == "k3" else self.model.dist.kl(mb.dist_params, params).mean()))
            return self.early_stop.should_stop(kl, "minibatch")
        return False

    @torch.no_grad()
    def after_step(self) -> bool:
        """Step scope: KL(pi_old || pi_new) over the whole batch after the step; True = end the loop."""
        if self.scope_stop != "step":
            return False
        m, b = self.model, self.batch
        params = m.dist_params(b.obs)
        if self.tr.kl_estimator == "k3":
            kl = float(self.reduce(k3_kl(b.logp, m.dist.log_prob(params, b.actions)).mean()))
        else:
            kl = float(self.reduce(m.dist.kl(b.dist_params, params).mean()))
        return self.early_stop.should_stop(kl, "step")

    def end_of_epoch(self, epoch_kls: list[Tensor]) -> bool:
        """Epoch scope, on the epoch's k3 KLs (one per minibatch step); True = end the loop."""
        if not epoch_kls or (self.scope_lr != "epoch" and self.scope_stop != "epoch"):
            return False
        kls = self.reduce(torch.stack(epoch_kls))
        if self.scope_lr == "epoch":
            set_lr(self.optimizer, self.kl_lr.step(float(kls.mean()), get_lr(self.optimizer)))
        return self.scope_stop == "epoch" and self.early_stop.should_stop(float(kls[-1]), "epoch")


__all__ = ["KLHooks"]
