"""A new ingredient of every axis is one registered function: the recipe accepts its name and training calls it.

Each test registers a small real implementation (GAE with lambda fixed, a steepest-ascent KL trust
region, a cosine schedule, an L1 value loss, Nesterov SGD), trains one iteration with it, checks it
was called, and the fixture removes it again so no other test sees it.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterator

import pytest
import torch
from torch import Tensor

from reciperl.estimators import ESTIMATORS, EstimatorInputs, gae, register_estimator
from reciperl.learn.runner import Trainer
from reciperl.objectives.value import VALUE_LOSS_FNS, ValueInputs, register_value_loss
from reciperl.optim.factory import OPTIMIZERS, OptimizerSettings, register_optimizer
from reciperl.optim.schedules import LR_SCHEDULES, LRSchedule, register_schedule
from reciperl.recipe.overrides import RecipeError
from reciperl.recipe.registry import load_recipe
from reciperl.trust_region import TRUST_REGIONS, PolicyStepInputs, TrustRegion, register_trust_region
from reciperl.trust_region.natural import flat_grad, flat_params, make_fvp, set_flat_params

ENV = "reciperl/CartPole-v1"
TINY = ["rollout.num_envs=4", "rollout.steps_per_env=32", "train.total_steps=256", "update.epochs=2",
        "update.minibatches=2", "value.epochs=1", "value.minibatches=2"]


@pytest.fixture
def registered() -> Iterator[Callable[[dict[str, Any], str, Any, Callable[[str, Any], None]], None]]:
    """``add(registry, name, entry, register)`` registers through ``register``; every name is removed afterwards."""
    added: list[tuple[dict[str, Any], str]] = []

    def add(registry: dict[str, Any], name: str, entry: Any, register: Callable[[str, Any], None]) -> None:
        register(name, entry)
        added.append((registry, name))

    yield add
    for registry, name in added:
        del registry[name]


def _train_one_iteration(preset: str, overrides: list[str]) -> Trainer:
    t = Trainer(load_recipe(preset, TINY + overrides), ENV, seed=0)
    t.learn(stop_after_iterations=1)
    return t


# ---------------------------------------------------------------- the toy ingredients

def toy_gae_half(calls: list[EstimatorInputs]) -> Callable[[EstimatorInputs], tuple[Tensor, Tensor]]:
    """GAE with lambda fixed at 0.5 whatever advantage.lam says."""
    def fn(x: EstimatorInputs) -> tuple[Tensor, Tensor]:
        calls.append(x)
        return gae(x.rewards, x.values, x.next_values, x.terminated, x.dones, x.gamma, 0.5)
    return fn


def toy_steepest_kl(calls: list[PolicyStepInputs]) -> Callable[[PolicyStepInputs], dict[str, float]]:
    """Steepest ascent on the surrogate, scaled so the quadratic KL model equals delta (no CG)."""
    def step(x: PolicyStepInputs) -> dict[str, float]:
        calls.append(x)
        surrogate = x.surrogate()
        g = flat_grad(surrogate, x.params)
        gFg = float(torch.dot(g, make_fvp(x.fvp_kl, x.params, x.config.damping)(g)))
        alpha = math.sqrt(2.0 * x.config.delta / gFg)  # 1/2 (a g)^T F (a g) = delta
        set_flat_params(x.params, flat_params(x.params) + alpha * g)
        with torch.no_grad():
            kl, improvement = float(x.kl()), float(x.surrogate()) - float(surrogate)
        return {"cg_residual": 0.0, "step_size": alpha, "accepted": 1.0, "backtracks": 0.0, "kl": kl,
                "surrogate_improvement": improvement, "grad_norm": float(g.norm())}
    return step


def toy_cosine(calls: list[float]) -> Callable[[float, float, float], float]:
    """Cosine annealing from the initial to the final rate (SGDR without restarts)."""
    def at(initial: float, final: float, progress: float) -> float:
        calls.append(progress)
        return final + (initial - final) * 0.5 * (1.0 + math.cos(math.pi * progress))
    return at


def toy_l1(calls: list[ValueInputs]) -> Callable[[ValueInputs], Tensor]:
    """Mean absolute error of the value prediction."""
    def fn(x: ValueInputs) -> Tensor:
        calls.append(x)
        return (x.v - x.returns.detach()).abs().mean()
    return fn


def toy_nesterov(calls: list[OptimizerSettings]) -> Callable[[Any, OptimizerSettings], torch.optim.Optimizer]:
    """torch SGD with Nesterov momentum 0.9."""
    def factory(params: Any, s: OptimizerSettings) -> torch.optim.Optimizer:
        calls.append(s)
        return torch.optim.SGD(params, lr=s.lr, momentum=0.9, nesterov=True)
    return factory


# ---------------------------------------------------------------- one test per axis

def test_a_registered_estimator_is_a_recipe_value_and_estimates_the_advantages(registered):
    calls: list[EstimatorInputs] = []
    registered(ESTIMATORS, "gae_half", toy_gae_half(calls), register_estimator)
    t = _train_one_iteration("ppo", ["advantage.kind=gae_half"])
    assert len(calls) == 1 and calls[0].rewards.shape == (32, 4)
    b = t.learner.batch
    assert b is not None and torch.isfinite(b.advantages).all()


def test_a_registered_trust_region_takes_the_policy_step(registered):
    calls: list[PolicyStepInputs] = []
    registered(TRUST_REGIONS, "steepest_kl", TrustRegion(step=toy_steepest_kl(calls)), register_trust_region)
    t = _train_one_iteration("npg", ["trust_region.kind=steepest_kl"])
    assert len(calls) == 1 and calls[0].config.kind == "steepest_kl"
    assert t.learner.state.optimizer is None  # a full-batch step replaces the policy optimiser


def test_a_registered_schedule_sets_the_learning_rate(registered):
    calls: list[float] = []
    registered(LR_SCHEDULES, "cosine", LRSchedule(per_iteration=toy_cosine(calls)), register_schedule)
    t = _train_one_iteration("ppo", ["lr.schedule=cosine", "lr.final=1e-5"])
    assert calls == [0.0]
    assert t.learner.state.optimizer.param_groups[0]["lr"] == pytest.approx(t.recipe.lr.lr)
    assert t.learner.apply_schedules(1.0) == pytest.approx(1e-5)  # the end of the cosine


def test_a_registered_value_loss_trains_the_critic(registered):
    calls: list[ValueInputs] = []
    registered(VALUE_LOSS_FNS, "l1", toy_l1(calls), register_value_loss)
    _train_one_iteration("ppo", ["value.loss=l1"])
    assert len(calls) == 2 * 2  # epochs x minibatches of the joint loss
    _train_one_iteration("sipga-ppo", ["value.loss=l1"])
    assert len(calls) == 4 + 1 * 2  # and the separate value optimiser: value.epochs x value.minibatches


def test_a_registered_optimizer_steps_the_policy(registered):
    calls: list[OptimizerSettings] = []
    registered(OPTIMIZERS, "nesterov", toy_nesterov(calls), register_optimizer)
    t = _train_one_iteration("ppo", ["optimizer.kind=nesterov"])
    opt = t.learner.state.optimizer
    assert len(calls) == 1 and isinstance(opt, torch.optim.SGD) and opt.param_groups[0]["nesterov"]
    assert all(opt.state[p] for g in opt.param_groups for p in g["params"])  # it has stepped (momentum buffers)


# ---------------------------------------------------------------- validation reads the registries

@pytest.mark.parametrize("key, registry", [("advantage.kind", ESTIMATORS), ("trust_region.kind", TRUST_REGIONS),
                                           ("lr.schedule", LR_SCHEDULES), ("value.loss", VALUE_LOSS_FNS),
                                           ("optimizer.kind", OPTIMIZERS)])
def test_an_unknown_name_is_refused_naming_the_registered_ones(key, registry):
    with pytest.raises(RecipeError, match="choose one of " + ", ".join(registry)):
        load_recipe("ppo", [f"{key}=no_such_ingredient"])


def test_recipe_show_lists_a_registered_name_and_forgets_it_when_removed(registered, capsys):
    from reciperl.cli import main

    registered(ESTIMATORS, "gae_half", toy_gae_half([]), register_estimator)
    main(["recipe", "show", "ppo"])
    assert "[mc|td|gae|vtrace|gae_half]" in capsys.readouterr().out
    del ESTIMATORS["gae_half"]
    with pytest.raises(RecipeError, match=r"'gae_half' is not valid; choose one of mc, td, gae, vtrace\."):
        load_recipe("ppo", ["advantage.kind=gae_half"])
    ESTIMATORS["gae_half"] = toy_gae_half([])  # the fixture removes it


def test_registering_a_taken_name_is_refused():
    with pytest.raises(ValueError, match="already registered"):
        register_estimator("gae", toy_gae_half([]))
    with pytest.raises(ValueError, match="set one"):
        register_trust_region("both", TrustRegion(step=toy_steepest_kl([]), early_stop=lambda c: None))  # type: ignore[arg-type, return-value]
    assert "both" not in TRUST_REGIONS


# ---------------------------------------------------------------- truncation

def test_a_registered_truncation_rule_trains(registered: Callable[..., None]) -> None:
    """A rule that bootstraps a truncation with half of V(final obs): a real (if odd) convention, one entry."""
    from reciperl.estimators import TRUNCATIONS, register_truncation

    calls: list[int] = []

    def half_bootstrap(values: Tensor, next_values: Tensor, terminated: Tensor, trunc: Tensor) -> tuple[Tensor, Tensor]:
        calls.append(int(trunc.sum()))
        return torch.where(trunc, 0.5 * next_values, next_values), terminated

    registered(TRUNCATIONS, "half_bootstrap", half_bootstrap, register_truncation)
    _train_one_iteration("ppo", ["advantage.truncation=half_bootstrap"])
    assert calls  # the estimator's truncation went through the entry
    with pytest.raises(ValueError, match="already registered"):
        register_truncation("final_obs", half_bootstrap)
