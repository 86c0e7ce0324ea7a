"""Advantage estimators: Monte-Carlo, one-step TD, GAE and V-trace, plus truncation handling.

All estimators share one calling convention on ``[T, N]`` tensors (time, environment):
``rewards[t]``, ``values[t] = V(s_t)``, ``next_values[t] = V(s_{t+1})`` of the TRUE next observation
(V(final obs) on a truncated step, V(obs_T) on the last row), ``terminated[t]`` (true terminal: no
bootstrap) and ``dones[t]`` (terminated or truncated: an episode boundary never crossed). Each returns
``(advantages, returns)`` where ``returns`` is the value-function target.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

from reciperl.estimators.gae import gae
from reciperl.estimators.mc import monte_carlo
from reciperl.estimators.td import plain_td
from reciperl.estimators.truncation import TRUNCATION_KINDS, apply_truncation
from reciperl.estimators.vtrace import vtrace

#: Name → estimator function. Signatures differ (λ, ρ̄, ...): use :func:`estimate` for a uniform call.
ESTIMATORS: dict[str, Callable[..., tuple[Tensor, Tensor]]] = {
    "mc": monte_carlo,
    "td": plain_td,
    "gae": gae,
    "vtrace": vtrace,
}


def estimate(kind: str, rewards: Tensor, values: Tensor, next_values: Tensor, terminated: Tensor,
             dones: Tensor, gamma: float, lam: float, rho_bar: float, c_bar: float, baseline: bool,
             log_rhos: Tensor | None = None, *, bootstrap: bool = True,
             vtrace_lam: float = 1.0) -> tuple[Tensor, Tensor]:
    """Dispatch to the estimator named ``kind`` and return ``(advantages, returns)``.

    Each estimator reads only its own parameters: ``lam`` is GAE's λ; ``baseline``/``bootstrap``
    are Monte-Carlo's; ``rho_bar``/``c_bar``/``vtrace_lam`` are V-trace's. V-trace's trace λ is a
    separate keyword defaulting to 1 (IMPALA's ρ̄ = c̄ = 1 setting) because on-policy V-trace with
    trace λ has the GAE(λ) returns as value targets: reusing GAE's λ would make the two estimators
    nearly identical in the study, which compares V-trace(λ=1) with GAE(λ).
    ``log_rhos=None`` means on-policy data (all ratios 1, i.e. zeros).

    Raises:
        ValueError: for an unknown ``kind``.
    """
    if kind == "gae":
        return gae(rewards, values, next_values, terminated, dones, gamma, lam)
    if kind == "td":
        return plain_td(rewards, values, next_values, terminated, dones, gamma)
    if kind == "mc":
        return monte_carlo(rewards, values, next_values, terminated, dones, gamma,
                           baseline=baseline, bootstrap=bootstrap)
    if kind == "vtrace":
        if log_rhos is None:
            log_rhos = torch.zeros_like(rewards)
        return vtrace(rewards, values, next_values, terminated, dones, log_rhos, gamma,
                      rho_bar=rho_bar, c_bar=c_bar, lam=vtrace_lam)
    raise ValueError(f"unknown advantage estimator {kind!r}; valid kinds: {', '.join(ESTIMATORS)}")


__all__ = [
    "ESTIMATORS",
    "TRUNCATION_KINDS",
    "apply_truncation",
    "estimate",
    "gae",
    "monte_carlo",
    "plain_td",
    "vtrace",
]
