"""Monte-Carlo discounted returns (REINFORCE, Williams 1992), with an optional baseline."""

from __future__ import annotations

import torch
from torch import Tensor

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
    T = rewards.shape[0]
    returns = torch.empty_like(rewards)
    # G_T: value of obs_T past the rollout cut (or nothing at all for pure REINFORCE).
    running = next_values[T - 1].clone() if bootstrap else torch.zeros_like(rewards[0])
    for t in range(T - 1, -1, -1):
        running = rewards[t] + gamma * (not_done[t] * running + trunc[t] * next_values[t])
        returns[t] = running
    advantages = returns - values if baseline else returns.clone()
    return advantages, returns
