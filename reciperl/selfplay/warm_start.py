"""Warm start of a self-play run: each side imitates its scripted expert, both critics are pre-fitted, then self-play.

``train.learner: warm_start`` on a two-player env (the presets ``ippo-engage-warm`` and
``s-ippo-engage-warm``) makes one run of three phases, the self-play form of the single-agent warm start
(:mod:`reciperl.imitation.warm_start`):

1. **imitation, one side at a time**: side ``s`` learns from its expert ``multiagent.experts``
   (``s=expert`` pairs, e.g. ``attacker=builtin:combat-attacker``) by the recipe's ``imitation``
   section (BC or DAgger rounds), on the single-agent view of ``s`` (``reciperl/CombatAttacker-v0`` /
   ``reciperl/CombatDefender-v0``) whose fixed opponent is the *other* side's expert, so the states it
   is taught on are the ones of a game between the two scripts. Its run directory is
   ``<run>/<side>/imitation`` (dataset, rounds, the best round's policy); the imitated weights
   (actor, critic, observation normaliser) become the side's self-play learner's, bit for bit;
2. **value pre-fit**: ``imitation.value_prefit`` rollouts of the two imitated policies playing each
   other on the self-play env; each side's critic alone is fitted to its returns
   (:func:`reciperl.imitation.warm_start.fit_critic`, one Adam per side for the whole pre-fit). The rollouts count in the step budget (and in the
   first chunk); no callback sees them;
3. **self-play**: the recipe's learners train on from there (:class:`~reciperl.selfplay.runner.SelfPlayRunner`).

A weakened expert keeps either side from starting at a 100 % win rate: the engage presets pair the
attacker script with ``builtin:combat-defender-balanced`` (the pursuit at the attacker script's lateral
limit), against which the attacker script still reaches its target in 7.8 % of 256 games.
An interruption before phase 3 has written its first checkpoint leaves no self-play checkpoint: the
command starts again (each imitation phase's own checkpoints and datasets are kept in its directory).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from reciperl.recipe.config import Recipe
from reciperl.recipe.overrides import RecipeError, apply_overrides
from reciperl.recipe.side_overrides import side_items
from reciperl.selfplay.tournament import SIDE_ENV_IDS  # the single-agent view of each side

if TYPE_CHECKING:  # pragma: no cover
    from reciperl.selfplay.runner import SelfPlayRunner



def side_experts(recipe: Recipe, sides: tuple[str, ...]) -> dict[str, str]:
    """``multiagent.experts`` as ``{side: expert}``; a RecipeError names what is missing or wrong."""
    example = ",".join(f"{s}=builtin:combat-{s}" for s in sides)
    out: dict[str, str] = {}
    for side, spec in side_items("multiagent.experts", recipe.multiagent.experts, sides, "side=expert",
                                 f"multiagent.experts={example}"):
        if side in out:
            raise RecipeError(f"multiagent.experts names the {side} twice")
        out[side] = spec
    missing = [s for s in sides if s not in out]
    if missing:
        raise RecipeError(f"train.learner=warm_start imitates an expert for every side, and multiagent.experts has none for "
                          f"the {' and '.join(missing)}; e.g. --set multiagent.experts={example}")
    return out


def check_warm_start(recipe: Recipe, env_id: str, sides: tuple[str, ...]) -> dict[str, str]:
    """The experts of a self-play warm start, after checking that this game has single-side views for it."""
    experts = side_experts(recipe, sides)
    unknown = [s for s in sides if s not in SIDE_ENV_IDS]
    if unknown:
        raise RecipeError(f"train.learner=warm_start needs a single-agent view of every side to imitate on; {env_id} has "
                          f"none for {', '.join(unknown)} (views exist for {', '.join(SIDE_ENV_IDS)})")
    if recipe.imitation.value_prefit < 0:
        raise RecipeError("imitation.value_prefit must be >= 0 rollouts")
    return experts


def side_recipe(recipe: Recipe, side: str, experts: dict[str, str]) -> Recipe:
    """The imitation-phase recipe of ``side``: the side's learner recipe (``multiagent.side_overrides``
    applied: its initial action std is the one self-play starts from), the env's options, and the other
    side's expert as the fixed opponent of the single-agent view."""
    from reciperl.imitation.warm_start import imitation_phase_recipe
    from reciperl.recipe.side_overrides import side_learner_recipe

    (other,) = [s for s in experts if s != side]
    r = apply_overrides(side_learner_recipe(recipe, side), {"env.opponent": experts[other]})
    return imitation_phase_recipe(r)


@torch.no_grad()
def copy_imitated(dst: torch.nn.Module, src: torch.nn.Module, side: str) -> None:
    """``src``'s parameters and buffers into ``dst`` in place; a mismatch of names or shapes is one clear error."""
    d, s = dst.state_dict(), src.state_dict()
    bad = sorted(k for k in set(d) | set(s) if k not in d or k not in s or d[k].shape != s[k].shape)
    if bad:
        raise ValueError(f"the {side}'s imitated network does not match its self-play learner's ({', '.join(bad[:4])}"
                         f"{' ...' if len(bad) > 4 else ''}): the single-side view and the self-play env observe differently; "
                         "use the same env.observation and network.* keys for both")
    for k, v in d.items():
        v.copy_(s[k])


def imitate_sides(recipe: Recipe, env_id: str, sides: tuple[str, ...], seed: int, run_dir: Path | None,
                  progress: bool = False) -> dict[str, tuple[torch.nn.Module, dict[str, Any]]]:
    """Phase 1: ``{side: (imitated model, the imitation run's summary)}``, sides in order, side ``i`` seeded ``seed + i``."""
    from reciperl.experts import make_expert
    from reciperl.imitation.run import ImitationRun

    experts = check_warm_start(recipe, env_id, sides)
    out: dict[str, tuple[torch.nn.Module, dict[str, Any]]] = {}
    for i, side in enumerate(sides):
        r = side_recipe(recipe, side, experts)
        sub = run_dir / side / "imitation" if run_dir is not None else None
        expert = make_expert(experts[side], runs_dir=run_dir.parent if run_dir is not None else "runs")
        im = ImitationRun(r, SIDE_ENV_IDS[side], expert, seed=seed + i, run_dir=sub, env_id=SIDE_ENV_IDS[side],
                          progress=progress)
        summary = im.learn()
        im.close_logger()
        im.env.close()
        out[side] = (im.model, {k: v for k, v in summary.items() if k != "eval"} | {"expert": experts[side]})
    return out


def prefit_critics(runner: "SelfPlayRunner", rollouts: int) -> dict[str, list[float]]:
    """Phase 2: ``rollouts`` rollouts of every side's current policy; each critic fitted to its side's returns.

    The rollouts step the runner's env and count in its steps and iterations (not in the chunk's
    iteration count); the runner's callbacks are not called for them. Returns each side's mean value
    loss per rollout.
    """
    from reciperl.imitation.warm_start import critic_optimizer, fit_critic
    from reciperl.learn.callbacks import CallbackList

    sides = tuple(runner.learners)
    losses: dict[str, list[float]] = {s: [] for s in sides}
    opts = {s: critic_optimizer(runner.learners[s], runner.learners[s].recipe) for s in sides}
    saved, runner.callbacks = runner.callbacks, CallbackList()
    try:
        for _ in range(rollouts):
            runner.collect(sides)
            for s in sides:
                lr = runner.learners[s]
                losses[s].append(fit_critic(lr, lr.recipe, opts[s]))
                runner.agent_steps[s] += lr.collected  # of every rank
            runner.iteration += 1
    finally:
        runner.callbacks = saved
    return losses


def warm_start_selfplay(runner: "SelfPlayRunner", imitated: dict[str, tuple[torch.nn.Module, dict[str, Any]]]) -> dict[str, Any]:
    """Phases 1's weights into the runner's learners, then phase 2; the warm start's summary per side."""
    for side, (model, _) in imitated.items():
        copy_imitated(runner.learners[side].model, model, side)
    prefit = prefit_critics(runner, runner.recipe.imitation.value_prefit) if runner.recipe.imitation.value_prefit else {}
    runner.adopt_main_rank_learners()  # under torchrun: every rank from rank 0's pre-fitted critics (its own pre-fit saw its envs)
    summary = {side: dict(info, prefit_loss=prefit.get(side, [])) for side, (_, info) in imitated.items()}
    if runner.run_dir is not None:
        import json

        from reciperl.io.checkpoint import write_atomic

        write_atomic(runner.run_dir / "warm_start.json", json.dumps(summary, indent=1, default=float).encode(),
                     what="warm-start summary")
    return summary


__all__ = ["check_warm_start", "copy_imitated", "imitate_sides", "prefit_critics", "side_experts",
           "side_recipe", "warm_start_selfplay"]
