"""How a time-limit truncation is bootstrapped: the correct rule and the anchors' variants.

Pardo et al. 2018 ("Time Limits in Reinforcement Learning") show that a time limit is not part of
the MDP: at a truncation the remaining return must be estimated as γ·V(final observation), neither
zero (treating it as terminal) nor V of the reset observation.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

#: A truncation rule: ``(values, next_values, terminated, truncated as bool) -> (next_values, terminated)``.
Truncation = Callable[[Tensor, Tensor, Tensor, Tensor], "tuple[Tensor, Tensor]"]


def _final_obs(values: Tensor, next_values: Tensor, terminated: Tensor, trunc: Tensor) -> tuple[Tensor, Tensor]:
    """Bootstrap from V(final observation before the reset): what ``next_values`` already holds."""
    return next_values, terminated


def _terminal(values: Tensor, next_values: Tensor, terminated: Tensor, trunc: Tensor) -> tuple[Tensor, Tensor]:
    """CleanRL's behaviour (a known bias): a truncation is a termination, the bootstrap is dropped."""
    # keep the caller's flag dtype (bool or 0/1 float) so downstream code sees what it passed
    return next_values, (terminated.to(torch.bool) | trunc).to(terminated.dtype)


def _current_value(values: Tensor, next_values: Tensor, terminated: Tensor, trunc: Tensor) -> tuple[Tensor, Tensor]:
    """rsl_rl's ``r += γ·V(s_t)·timeout``: bootstrap with V(s_t); a step both terminated and truncated stays terminal."""
    return torch.where(trunc.to(next_values.device), values, next_values), terminated


#: ``advantage.truncation`` -> its rule; the recipe's choices are this dict (a registered name is valid)
TRUNCATIONS: dict[str, Truncation] = {"final_obs": _final_obs, "terminal": _terminal, "current_value": _current_value}

#: the built-in kinds; the first is the default and the correct one
TRUNCATION_KINDS: tuple[str, ...] = tuple(TRUNCATIONS)


def register_truncation(name: str, fn: Truncation) -> None:
    """Make ``fn`` the truncation rule ``advantage.truncation=name`` (the recipe accepts the name from now on).

    Raises:
        ValueError: if ``name`` is taken.
    """
    if name in TRUNCATIONS:
        raise ValueError(f"truncation {name!r} is already registered; pick another name or del TRUNCATIONS[{name!r}] first")
    TRUNCATIONS[name] = fn


def apply_truncation(kind: str, values: Tensor, next_values: Tensor, terminated: Tensor,
                     truncated: Tensor) -> tuple[Tensor, Tensor]:
    """Adjust ``(next_values, terminated)`` so an estimator reproduces a truncation convention.

    * ``"final_obs"`` (default, correct; SB3 and the paper's code): bootstrap from V(final
      observation before the reset), which is what ``next_values`` already holds: unchanged.
    * ``"terminal"`` (CleanRL's behaviour, a known bias): treat truncation as termination, i.e.
      ``terminated | truncated``, so the bootstrap is dropped.
    * ``"current_value"`` (rsl_rl: ``r += γ·V(s_t)·timeout``): bootstrap with V(s_t) instead of
      V(final obs), i.e. ``next_values = where(truncated, values, next_values)``.
    * any name added with :func:`register_truncation`.

    The episode-boundary flags (``dones``) are not touched: every variant still stops the recursion
    at the truncation. Inputs are never modified in place.

    Raises:
        ValueError: for an unknown ``kind``.
    """
    rule = TRUNCATIONS.get(kind)
    if rule is None:
        raise ValueError(f"unknown truncation kind {kind!r}; valid kinds: {', '.join(TRUNCATIONS)}")
    return rule(values, next_values, terminated, truncated.to(device=terminated.device, dtype=torch.bool))
