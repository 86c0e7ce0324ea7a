"""The action-bounds penalty on a Gaussian policy's mean (rl_games' ``bounds_loss``).

A Gaussian policy whose actions the env clips to ``[low, high]`` can push its mean far outside the
box: every action beyond a bound does the same thing, so nothing in the surrogate pulls the mean
back, the policy turns bang-bang, and exploration noise around a saturated mean explores nothing.
rl_games' PPO (the trainer of the IsaacGymEnvs tasks) adds ``Σ_i relu(μ_i − b)² + relu(−b − μ_i)²`` with a soft
bound ``b = 1.1`` on actions in ``[−1, 1]`` to the loss, times ``bounds_loss_coef`` (1e-4 there). Here the soft
bound is ``margin`` half-ranges beyond each side of any finite Box, so ``margin = 0.1`` on ``[−1, 1]`` is
rl_games' 1.1, and the penalty is measured in half-ranges (the same number on ``[−1, 1]``).
"""

from __future__ import annotations

import gymnasium as gym
import torch
from torch import Tensor


class ActionBounds:
    """The soft bounds ``[low − m h, high + m h]`` (``h`` the half-range) of a finite Box action space."""

    def __init__(self, space: gym.Space, margin: float, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32) -> None:
        if not isinstance(space, gym.spaces.Box):
            raise ValueError(f"code_level.bounds_loss_coef penalises a Gaussian mean beyond Box action bounds; this env's "
                             f"actions are {type(space).__name__}: set code_level.bounds_loss_coef=0")
        low, high = torch.as_tensor(space.low, dtype=dtype, device=device), torch.as_tensor(space.high, dtype=dtype, device=device)
        if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
            raise ValueError("code_level.bounds_loss_coef needs finite action bounds; this env's Box is unbounded: "
                             "set code_level.bounds_loss_coef=0")
        half = (high - low) / 2
        self.half = torch.where(half > 0, half, torch.ones_like(half)).reshape(-1)
        self.low = low.reshape(-1) - margin * self.half
        self.high = high.reshape(-1) + margin * self.half

    def loss(self, mean: Tensor) -> Tensor:
        """``mean over the batch of Σ_i (excess_i / h_i)²``, the excess beyond the soft bound of each action dimension."""
        over = torch.relu(mean - self.high) + torch.relu(self.low - mean)
        return (over / self.half).square().sum(-1).mean()
