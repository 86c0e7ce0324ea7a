"""Environment ids -> VecEnv. Gymnasium ids go through the adapter; native batched envs register here."""

from __future__ import annotations

from typing import Callable

import torch

from reciperl.envs.gym_adapter import GymVecEnv
from reciperl.envs.vector import VecEnv

#: native batched torch environments: id -> factory(num_envs, device) -> VecEnv
NATIVE: dict[str, Callable[[int, torch.device], VecEnv]] = {}


def register_native(env_id: str, factory: Callable[[int, torch.device], VecEnv]) -> None:
    NATIVE[env_id] = factory


def make_vec_env(env_id: str, num_envs: int, device: str | torch.device = "cpu") -> VecEnv:
    if env_id in NATIVE:
        return NATIVE[env_id](num_envs, torch.device(device))
    return GymVecEnv(env_id, num_envs, device=device)
