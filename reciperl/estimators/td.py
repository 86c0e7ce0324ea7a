"""One-step temporal-difference advantage ("plain" advantage)."""

from __future__ import annotations

import torch
from torch import Tensor

from reciperl.estimators.gae import check_inputs, not_mask


@torch.no_grad()  # targets only
def plain_td(rewards: Tensor, values: Tensor, next_values: Tensor, terminated: Tensor,
             dones: Tensor, gamma: float) -> tuple[Tensor, Tensor]:
    r"""The one-step TD error as the advantage: :math:`A_t = \delta_t = r_t + \gamma(1-\mathrm{term}_t)V(s_{t+1}) - V(s_t)`.

    This is GAE with λ = 0 (Schulman et al. 2016, eq. 11/16) and the "plain" estimator of the study.
    No recursion is needed, so ``dones`` is accepted only for a uniform signature: a one-step target
    cannot cross an episode boundary, and the truncation bootstrap is already in ``next_values``.

    Returns:
        ``(advantages, returns)`` with ``returns = advantages + values = r_t + γ(1-term_t) V(s_{t+1})``
        (the TD(0) value target).
    """
    check_inputs(rewards, values, next_values, terminated, dones)
    deltas = rewards + gamma * not_mask(terminated, rewards) * next_values - values
    return deltas, deltas + values
