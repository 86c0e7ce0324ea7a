"""How a time-limit truncation is bootstrapped: the correct rule and the anchors' variants.

Pardo et al. 2018 ("Time Limits in Reinforcement Learning") show that a time limit is not part of
the MDP: at a truncation the remaining return must be estimated as γ·V(final observation), neither
zero (treating it as terminal) nor V of the reset observation.
"""

from __future__ import annotations

import torch
from torch import Tensor

#: Valid ``kind`` values; the first is the default and the correct one.
TRUNCATION_KINDS: tuple[str, ...] = ("final_obs", "terminal", "current_value")


def apply_truncation(kind: str, values: Tensor, next_values: Tensor, terminated: Tensor,
                     truncated: Tensor) -> tuple[Tensor, Tensor]:
    """Adjust ``(next_values, terminated)`` so an estimator reproduces a truncation convention.

    * ``"final_obs"`` (default, correct; SB3 and the paper's code): bootstrap from V(final
      observation before the reset), which is what ``next_values`` already holds: unchanged.
    * ``"terminal"`` (CleanRL's behaviour, a known bias): treat truncation as termination, i.e.
      ``terminated | truncated``, so the bootstrap is dropped.
    * ``"current_value"`` (rsl_rl: ``r += γ·V(s_t)·timeout``): bootstrap with V(s_t) instead of
      V(final obs), i.e. ``next_values = where(truncated, values, next_values)``.

    The episode-boundary flags (``dones``) are not touched: every variant still stops the recursion
    at the truncation. Inputs are never modified in place.

    Raises:
        ValueError: for an unknown ``kind``.
    """
    if kind not in TRUNCATION_KINDS:
        raise ValueError(f"unknown truncation kind {kind!r}; valid kinds: {', '.join(TRUNCATION_KINDS)}")
    trunc = truncated.to(device=terminated.device, dtype=torch.bool)
    if kind == "final_obs":
        return next_values, terminated
    if kind == "terminal":
        # Keep the caller's flag dtype (bool or 0/1 float) so downstream code sees what it passed.
        return next_values, (terminated.to(torch.bool) | trunc).to(terminated.dtype)
    # current_value; a step both terminated and truncated stays terminal (terminated is unchanged).
    return torch.where(trunc.to(next_values.device), values, next_values), terminated
