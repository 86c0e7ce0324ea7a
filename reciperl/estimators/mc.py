"""Monte-Carlo discounted returns (REINFORCE, Williams 1992), with an optional baseline."""

from __future__ import annotations

import torch
from torch import Tensor

from reciperl.estimators.scan import reverse_scan

from reciperl.estimators.gae import check_inputs, episode_boundaries, not_mask


@torch.no_grad()  # targets only
def monte_carlo(rewards: Tensor, values: Tensor, next_values: Tensor, terminated: Tensor,
                dones: Tensor, gamma: float, baseline: bool = True,
                bootstrap: bool = True) -> tuple[Tensor, Tensor]:
    r"""Discounted reward-to-go :math:`G_t` and the REINFORCE advantage.

    Backward recursion (Williams 1992; Sutton & Barto 2018, eq. 3.9)

    .. math::
        G_t = r_t + \gamma\big[(1-\mathrm{done}_t)\,G_{t+1}
              + (\mathrm{done}_t \wedge \lnot\mathrm{term}_t)\,V(s_{t+1})\big],

    i.e. the return stops at terminals, bootstraps from V(final observation) at a truncation (a time
    limit is not part of the MDP, so the remaining return is estimated, not assumed zero), and past
    the rollout cut uses :math:`G_T = V(s_T)` = ``next_values[T-1]`` when ``bootstrap`` else 0.
    To drop the truncation bootstrap too, preprocess with ``apply_truncation("terminal", ...)``.

    With ``baseline=True`` the advantage is :math:`G_t - V(s_t)` (variance reduction; equal to
    GAE(λ=1) when ``next_values[t] == values[t+1]`` inside episodes); otherwise :math:`G_t` itself.

    Returns:
        ``(advantages, G)``.
    """
    check_inputs(rewards, values, next_values, terminated, dones)
    boundary = episode_boundaries(terminated, dones)
    not_done = not_mask(boundary, rewards)
    # (done and not term): the truncation steps, which bootstrap from V(final obs).
    trunc = (boundary & ~terminated.to(device=boundary.device, dtype=torch.bool)).to(rewards.dtype)
    # G_t = [r_t + γ·trunc_t·V(final obs)] + γ(1 − done_t)·G_{t+1}, a reverse scan; the rollout cut
    # contributes γ(1 − done_{T−1})·G_T with G_T = V(obs_T) (or nothing for pure REINFORCE).
    x = rewards + gamma * trunc * next_values
    if bootstrap:
        x = x.clone()
        x[-1] += gamma * not_done[-1] * next_values[-1]
    returns = reverse_scan(x, gamma * not_done)
    advantages = returns - values if baseline else returns.clone()
    return advantages, returns
