"""Warm start: imitation rounds, a value pre-fit, then policy-gradient training from the imitated actor.

``train.learner: warm_start`` (the preset ``dagger-ppo``) makes one run of three phases on one
recipe and one env:

1. **imitation**: the recipe's ``imitation`` section (BC or DAgger rounds from the expert) fits the
   recipe's own network on the expert's labels, as ``reciperl imitate`` does; its run directory is
   ``<run>/imitation`` (dataset, rounds, the best round's policy);
2. **value pre-fit**: the imitated policy collects ``imitation.value_prefit`` rollouts on the
   training env and the critic alone is fitted to their returns (the recipe's advantage estimator's
   targets; a fresh Adam at ``value.lr`` over the critic's parameters, the recipe's epochs and
   minibatches), so the first policy-gradient steps are not taken against an untrained baseline;
   these rollouts are the run's first iterations and count in its step budget (an interruption
   during them leaves the imitation phase's checkpoint; the pre-fit starts again);
3. **policy gradient**: the recipe's ingredients train on from the imitated weights (actor,
   normaliser, pre-fitted critic) to ``train.total_steps``; ``<run>`` is an ordinary run directory.

The actor keeps the imitated weights bit for bit at the start of phase 3 (tested; the observation
normaliser goes on from the dataset's moments with the pre-fit's states, as in any rollout), and the
whole run is deterministic given its seed.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Callable, Iterable

import torch

from reciperl.imitation.run import ImitationRun
from reciperl.learn.callbacks import Callback
from reciperl.learn.runner import Trainer
from reciperl.recipe.config import Recipe


def imitation_phase_recipe(recipe: Recipe) -> Recipe:
    """The recipe of the imitation phase: the same network and imitation section, ``train.learner=imitation``."""
    return dataclasses.replace(recipe, train=dataclasses.replace(recipe.train, learner="imitation"))


@torch.no_grad()
def _copy_weights(dst: torch.nn.Module, src: torch.nn.Module) -> None:
    """``src``'s parameters and buffers into ``dst`` in place (the flat optimiser buffers stay ``dst``'s)."""
    for (k, d), s in zip(dst.state_dict().items(), src.state_dict().values()):
        d.copy_(s)


def critic_optimizer(learner: Any, recipe: Recipe) -> torch.optim.Optimizer:
    """The pre-fit's own optimiser over ``learner``'s critic alone: a fresh Adam at ``value.lr``."""
    return torch.optim.Adam([learner.state.value_flat.param], lr=recipe.value.lr)


def fit_critic(learner: Any, recipe: Recipe, opt: torch.optim.Optimizer) -> float:
    """Fit ``learner``'s critic alone to the returns of its filled rollout (the recipe's advantage estimator's
    targets, the recipe's epochs and minibatches, ``opt`` from :func:`critic_optimizer`, kept across the
    pre-fit's rollouts); the mean value loss."""
    model, r = learner.model, recipe
    flat = learner.state.value_flat
    batch = learner.estimate()
    returns = batch.returns
    if model.value_norm is not None:  # the critic predicts standardised values
        model.value_norm.update(returns)
        returns = model.value_norm(returns)
    n = len(batch)
    size = math.ceil(n / max(1, r.update.minibatches))
    total, steps = 0.0, 0
    for _epoch in range(r.update.epochs):
        perm = torch.randperm(n, generator=learner.generator)
        for i in range(0, n, size):
            idx = perm[i:i + size]
            loss = (model.value_raw(batch.obs[idx]) - returns[idx]).pow(2).mean()
            flat.zero_grad()
            loss.backward()
            opt.step()
            total, steps = total + float(loss.detach()), steps + 1
    flat.zero_grad()
    return total / max(1, steps)


def prefit_value(trainer: Trainer, rollouts: int) -> list[float]:
    """Fit the critic alone to the returns of ``rollouts`` rollouts of the current policy (phase 2 above).

    Each rollout is one iteration of the trainer (its steps count); returns the mean value loss per rollout.
    The rollouts run on the trainer's env and learner through a runner of their own, so the trainer's
    callbacks see only its policy-gradient iterations (which then start at iteration ``rollouts``).
    """
    from reciperl.learn.runner import Runner

    learner = trainer.learner
    pre = Runner(trainer.env, learner, total_steps=trainer.total_steps, seed=trainer.seed, env_id=trainer.env_id)
    opt = critic_optimizer(learner, trainer.recipe)
    losses: list[float] = []
    for _ in range(rollouts):
        pre.collect()
        losses.append(fit_critic(learner, trainer.recipe, opt))
    trainer.obs, trainer.global_step = pre.obs, trainer.global_step + pre.global_step
    trainer.iteration += rollouts
    trainer.episode_stats.load_state_dict(pre.episode_stats.state_dict())
    return losses


def warm_start_trainer(recipe: Recipe, env: str | Callable[..., Any], expert: Any, seed: int = 0,
                       run_dir: str | Path | None = None, progress: bool = False, env_id: str | None = None,
                       callbacks: Iterable[Callback] = (), dataset: Any = None) -> tuple[Trainer, dict[str, Any]]:
    """Phases 1 and 2 (see the module docstring); returns the policy-gradient trainer ready for phase 3
    and the imitation phase's summary (``rounds``, ``labels``, ``best_round``, ``best_return``, ``prefit_loss``)."""
    if expert is None and dataset is None:
        raise ValueError(f"train.learner=warm_start ({recipe.name}) imitates an expert first: pass expert= "
                         "(Python) or --expert (CLI), e.g. expert='lqr' on CartPole")
    sub = Path(run_dir) / "imitation" if run_dir is not None else None
    im = ImitationRun(imitation_phase_recipe(recipe), env, expert, seed=seed, run_dir=sub, env_id=env_id,
                      dataset=dataset, progress=progress)
    out = im.learn()
    im.close_logger()
    im.env.close()
    trainer = Trainer(recipe, env, seed=seed, run_dir=run_dir, progress=progress, env_id=env_id, callbacks=callbacks)
    _copy_weights(trainer.learner.model, im.model)
    losses = prefit_value(trainer, recipe.imitation.value_prefit) if recipe.imitation.value_prefit else []
    return trainer, {**out, "prefit_loss": losses}


__all__ = ["critic_optimizer", "fit_critic", "imitation_phase_recipe", "prefit_value", "warm_start_trainer"]
