"""Generalised Advantage Estimation (Schulman, Moritz, Levine, Jordan, Abbeel 2016, eq. 16).

Also holds the input checks shared by every estimator in this package.
"""

from __future__ import annotations

import torch
from torch import Tensor

from reciperl.estimators.scan import reverse_scan

# Input helpers shared by all estimators (td, mc, vtrace import them from here).


def check_inputs(rewards: Tensor, values: Tensor, next_values: Tensor, terminated: Tensor,
                 dones: Tensor) -> None:
    """Raise ``ValueError`` unless all inputs share one shape with a time dimension first.

    Why: a ``[T, N, 1]`` value tensor against ``[T, N]`` rewards would broadcast silently into a
    ``[T, N, N]`` mess and the advantages would still "look" plausible.
    """
    shape = rewards.shape
    if rewards.dim() < 1:
        raise ValueError("rewards must have a leading time dimension, got a scalar")
    for name, x in (("values", values), ("next_values", next_values),
                    ("terminated", terminated), ("dones", dones)):
        if x.shape != shape:
            raise ValueError(f"{name} has shape {tuple(x.shape)}, expected {tuple(shape)} "
                             "(the shape of rewards)")


def not_mask(flags: Tensor, like: Tensor) -> Tensor:
    """``1 - flags`` as a float tensor of ``like``'s dtype/device.

    Accepts bool or 0/1 numeric flags: converting through ``bool`` first makes ``1.0`` and ``True``
    mean the same, and the multiplicative mask keeps the recursion branch-free (no per-env loops).
    """
    return (~flags.to(device=like.device, dtype=torch.bool)).to(like.dtype)


def episode_boundaries(terminated: Tensor, dones: Tensor) -> Tensor:
    """``dones | terminated`` as bool.

    Why: a terminal step is by definition an episode boundary; OR-ing defends against a caller that
    passes only the truncation flags as ``dones``, which would otherwise let the recursion cross a
    terminal state into the next episode.
    """
    return dones.to(torch.bool) | terminated.to(device=dones.device, dtype=torch.bool)


@torch.no_grad()  # advantages/returns are regression targets: no gradient may flow through them
def gae(rewards: Tensor, values: Tensor, next_values: Tensor, terminated: Tensor, dones: Tensor,
        gamma: float, lam: float) -> tuple[Tensor, Tensor]:
    r"""GAE(γ, λ) advantages and λ-returns.

    Schulman et al. 2016, "High-Dimensional Continuous Control Using Generalized Advantage
    Estimation", eq. 16: :math:`\hat A_t = \sum_{l\ge 0} (\gamma\lambda)^l \delta_{t+l}`, computed by
    the backward recursion

    .. math::
        \delta_t = r_t + \gamma (1-\mathrm{term}_t) V(s_{t+1}) - V(s_t), \qquad
        \hat A_t = \delta_t + \gamma\lambda (1-\mathrm{done}_t) \hat A_{t+1}, \quad \hat A_T = 0.

    The bootstrap uses ``next_values`` (V of the true next observation), so truncated steps bootstrap
    from the final observation and the rollout cut from ``V(obs_T)``; ``(1-done_t)`` stops the sum at
    every episode boundary. ``λ=0`` gives the one-step TD error, ``λ=1`` the Monte-Carlo return minus
    the baseline.

    Args:
        rewards, values, next_values: ``[T, N]`` float tensors.
        terminated, dones: ``[T, N]`` bool (or 0/1) flags; see :mod:`reciperl.estimators`.
        gamma: discount γ.
        lam: GAE λ ∈ [0, 1].

    Returns:
        ``(advantages, returns)`` with ``returns = advantages + values`` (the λ-return value target).
    """
    check_inputs(rewards, values, next_values, terminated, dones)
    not_term = not_mask(terminated, rewards)
    not_done = not_mask(episode_boundaries(terminated, dones), rewards)
    deltas = rewards + gamma * not_term * next_values - values
    # A_T = 0: beyond the rollout the bootstrap already sits inside delta_{T-1} via next_values.
    advantages = reverse_scan(deltas, (gamma * lam) * not_done)
    return advantages, advantages + values
