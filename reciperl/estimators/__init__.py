"""Advantage estimators: Monte-Carlo, one-step TD, GAE and V-trace, plus truncation handling.

All estimators share one calling convention on ``[T, N]`` tensors (time, environment):
``rewards[t]``, ``values[t] = V(s_t)``, ``next_values[t] = V(s_{t+1})`` of the TRUE next observation
(V(final obs) on a truncated step, V(obs_T) on the last row), ``terminated[t]`` (true terminal: no
bootstrap) and ``dones[t]`` (terminated or truncated: an episode boundary never crossed). Each returns
``(advantages, returns)`` where ``returns`` is the value-function target.

The estimator registry :data:`ESTIMATORS` maps ``advantage.kind`` to a function of one
:class:`EstimatorInputs`; :func:`register_estimator` adds one, and the recipe accepts its name.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from reciperl.estimators.gae import gae
from reciperl.estimators.mc import monte_carlo
from reciperl.estimators.td import plain_td
from reciperl.estimators.truncation import TRUNCATION_KINDS, TRUNCATIONS, apply_truncation, register_truncation
from reciperl.estimators.vtrace import vtrace


@dataclass(frozen=True)
class EstimatorInputs:
    """What one rollout hands an advantage estimator (``advantage.kind``); each reads only its own parameters."""

    rewards: Tensor  # [T, N] rewards (scaled when the recipe says so)
    values: Tensor  # [T, N] V(s_t) at rollout time
    next_values: Tensor  # [T, N] V(s_{t+1}) of the true next observation (after the truncation rule)
    terminated: Tensor  # [T, N] true terminals: no bootstrap
    dones: Tensor  # [T, N] terminated or truncated: an episode boundary no trace crosses
    gamma: float  # discount factor
    lam: float  # GAE's lambda (advantage.lam)
    rho_bar: float  # V-trace's importance-weight clip
    c_bar: float  # V-trace's trace-cutting clip
    baseline: bool  # Monte-Carlo: subtract V(s) from the return
    log_rhos: Tensor | None = None  # log pi/mu of off-policy data; None = on-policy (all ratios 1)
    bootstrap: bool = True  # Monte-Carlo: bootstrap V at the rollout's end instead of a zero tail
    vtrace_lam: float = 1.0  # V-trace's trace lambda (IMPALA's setting), separate from GAE's lambda


#: An advantage estimator: ``inputs -> (advantages, returns)``, both ``[T, N]``.
Estimator = Callable[[EstimatorInputs], tuple[Tensor, Tensor]]


def _mc(x: EstimatorInputs) -> tuple[Tensor, Tensor]:
    return monte_carlo(x.rewards, x.values, x.next_values, x.terminated, x.dones, x.gamma,
                       baseline=x.baseline, bootstrap=x.bootstrap)


def _td(x: EstimatorInputs) -> tuple[Tensor, Tensor]:
    return plain_td(x.rewards, x.values, x.next_values, x.terminated, x.dones, x.gamma)


def _gae(x: EstimatorInputs) -> tuple[Tensor, Tensor]:
    return gae(x.rewards, x.values, x.next_values, x.terminated, x.dones, x.gamma, x.lam)


def _vtrace(x: EstimatorInputs) -> tuple[Tensor, Tensor]:
    log_rhos = torch.zeros_like(x.rewards) if x.log_rhos is None else x.log_rhos
    return vtrace(x.rewards, x.values, x.next_values, x.terminated, x.dones, log_rhos, x.gamma,
                  rho_bar=x.rho_bar, c_bar=x.c_bar, lam=x.vtrace_lam)


#: The estimator registry: ``advantage.kind`` -> estimator. A new estimator is its module, one
#: :func:`register_estimator` call (or entry here) and its test; the recipe's choices read this dict.
ESTIMATORS: dict[str, Estimator] = {
    "mc": _mc,
    "td": _td,
    "gae": _gae,
    "vtrace": _vtrace,
}


def register_estimator(name: str, fn: Estimator) -> None:
    """Make ``fn`` the estimator ``advantage.kind=name`` (the recipe accepts the name from now on).

    Raises:
        ValueError: if ``name`` is taken (an existing estimator would silently change meaning).
    """
    if name in ESTIMATORS:
        raise ValueError(f"advantage estimator {name!r} is already registered; pick another name or del ESTIMATORS[{name!r}] first")
    ESTIMATORS[name] = fn


def estimate(kind: str, rewards: Tensor, values: Tensor, next_values: Tensor, terminated: Tensor,
             dones: Tensor, gamma: float, lam: float, rho_bar: float, c_bar: float, baseline: bool,
             log_rhos: Tensor | None = None, *, bootstrap: bool = True,
             vtrace_lam: float = 1.0) -> tuple[Tensor, Tensor]:
    """Run the estimator registered as ``kind`` and return ``(advantages, returns)``.

    Each estimator reads only its own parameters: ``lam`` is GAE's λ; ``baseline``/``bootstrap``
    are Monte-Carlo's; ``rho_bar``/``c_bar``/``vtrace_lam`` are V-trace's. V-trace's trace λ is a
    separate keyword defaulting to 1 (IMPALA's ρ̄ = c̄ = 1 setting) because on-policy V-trace with
    trace λ has the GAE(λ) returns as value targets: reusing GAE's λ would make the two estimators
    nearly identical in the study, which compares V-trace(λ=1) with GAE(λ).
    ``log_rhos=None`` means on-policy data (all ratios 1, i.e. zeros).

    Raises:
        ValueError: for an unknown ``kind``.
    """
    fn = ESTIMATORS.get(kind)
    if fn is None:
        raise ValueError(f"unknown advantage estimator {kind!r}; valid kinds: {', '.join(ESTIMATORS)}")
    return fn(EstimatorInputs(rewards, values, next_values, terminated, dones, gamma, lam, rho_bar, c_bar,
                              baseline, log_rhos, bootstrap, vtrace_lam))


__all__ = [
    "ESTIMATORS",
    "Estimator",
    "EstimatorInputs",
    "TRUNCATION_KINDS",
    "TRUNCATIONS",
    "register_truncation",
    "apply_truncation",
    "estimate",
    "gae",
    "monte_carlo",
    "plain_td",
    "register_estimator",
    "vtrace",
]
