"""The torch vectorised-environment protocol every learner speaks.

``reset(seed) -> obs`` and ``step(actions) -> (obs, reward, terminated, truncated, info)`` on
``[N, ...]`` tensors of one device. Environments auto-reset in the same step: ``obs`` is already the
first observation of the next episode where ``terminated | truncated``, and ``info["final_obs"]``
holds the last observation of the finished episode (needed to bootstrap truncations correctly).
``info["episode_return"]`` / ``info["episode_length"]`` carry the finished episodes' statistics at
the done indices (``info["done"]`` is the mask). These four keys are present only on steps where at
least one episode ended, so the common step allocates nothing for them. An env may add
``info["episode_metrics"]``: ``{name: [N] tensor}`` valid at the done indices (per-term reward sums
``reward_terms/*``, success flags, final distances); the runner logs the mean over recent episodes. An env with training-only randomisation (e.g. random
initial episode counters) exposes a boolean attribute ``evaluation``; evaluation sets it to True
before resetting, so every evaluated episode is a whole one.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import torch
from torch import Tensor


@runtime_checkable
class VecEnv(Protocol):
    num_envs: int
    single_observation_space: gym.Space
    single_action_space: gym.Space
    device: torch.device

    def reset(self, seed: int | None = None) -> Tensor: ...

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Any]]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> bool: ...

    def close(self) -> None: ...
