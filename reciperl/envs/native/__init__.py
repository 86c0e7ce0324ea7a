"""Native batched torch environments, registered with Gymnasium and with reciperl's env registry.

``import reciperl`` registers them: ``gymnasium.make("reciperl/CartPole-v1")`` (single env with
Gymnasium's TimeLimit), ``gymnasium.make_vec("reciperl/CartPole-v1", num_envs=N)`` (the batched
numpy VectorEnv), and ``reciperl train ppo --env reciperl/CartPole-v1`` (the torch env directly).
"""

from __future__ import annotations

import gymnasium as gym

from reciperl.envs.native.cartpole import BatchedCartPole, CartPoleParams
from reciperl.envs.registry import register_native

_ID = "reciperl/CartPole-v1"


def register_all() -> None:
    if _ID not in gym.registry:
        gym.register(
            id=_ID,
            entry_point="reciperl.envs.native.cartpole:CartPoleTwinEnv",
            vector_entry_point="reciperl.envs.native.cartpole:CartPoleTwinVectorEnv",
            max_episode_steps=500,
        )
    register_native(_ID, lambda n, device: BatchedCartPole(n, device=device))


register_all()

__all__ = ["BatchedCartPole", "CartPoleParams", "register_all"]
