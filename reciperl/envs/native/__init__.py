"""Native batched torch environments, registered with Gymnasium and with reciperl's env registry.

``import reciperl`` registers them: ``gymnasium.make("reciperl/CartPole-v1")`` (single env with
Gymnasium's TimeLimit), ``gymnasium.make_vec("reciperl/CartPole-v1", num_envs=N)`` (the batched
numpy VectorEnv), and ``reciperl train ppo --env reciperl/CartPole-v1`` (the torch env directly).
"""

from __future__ import annotations

import gymnasium as gym
import torch

from reciperl.envs.drones.combat import COMBAT_ATTACKER_ID, COMBAT_DEFENDER_ID
from reciperl.envs.native.cartpole import BatchedCartPole, CartPoleParams
from reciperl.envs.registry import register_native

_ID = "reciperl/CartPole-v1"
HOVER_ID = "reciperl/QuadcopterHover-v0"


def _hover(n: int, device: torch.device):  # noqa: ANN202
    from reciperl.envs.drones.hover import BatchedHover

    return BatchedHover(n, device=device)


def make_hover_view(render_mode: str | None = None) -> gym.Env:
    """Single-env view of the hover task (no random episode start: that is for batched training)."""
    from reciperl.envs.drones.hover import BatchedHover, HoverConfig
    from reciperl.envs.native.gym_view import SingleEnvView

    return SingleEnvView(lambda n: BatchedHover(n, config=HoverConfig(randomize_episode_start=False)), render_mode)


NAV_ID = "reciperl/NavSpikes-v0"
NAV_LIDAR_ID = "reciperl/NavSpikesLidar-v0"
NAV_CAMERA_ID = "reciperl/NavSpikesCamera-v0"


def _nav(obs: str):  # noqa: ANN202
    def make(n: int, device: torch.device):  # noqa: ANN202
        from reciperl.envs.drones.nav import BatchedNav

        return BatchedNav(n, obs=obs, device=device)

    return make


def make_nav_view(render_mode: str | None = None, obs: str = "state") -> gym.Env:
    """Single-env view of spike navigation (no random episode start: that is for batched training)."""
    from reciperl.envs.drones.nav import BatchedNav, NavConfig
    from reciperl.envs.native.gym_view import SingleEnvView

    return SingleEnvView(lambda n: BatchedNav(n, obs=obs, config=NavConfig(randomize_episode_start=False)), render_mode)


def make_nav_lidar_view(render_mode: str | None = None) -> gym.Env:
    return make_nav_view(render_mode, obs="lidar")


def make_nav_camera_view(render_mode: str | None = None) -> gym.Env:
    return make_nav_view(render_mode, obs="camera")


def _combat(side: str):  # noqa: ANN202
    """Task B seen by one side: the other flies its scripted controller (``envs/multiagent.FixedOpponentEnv``)."""

    def make(n: int, device: torch.device):  # noqa: ANN202
        from reciperl.envs.drones import combat

        return (combat.make_combat_defender if side == "defender" else combat.make_combat_attacker)(n, device)

    return make


def register_all() -> None:
    if _ID not in gym.registry:
        gym.register(
            id=_ID,
            entry_point="reciperl.envs.native.cartpole:CartPoleTwinEnv",
            vector_entry_point="reciperl.envs.native.cartpole:CartPoleTwinVectorEnv",
            max_episode_steps=500,
        )
    if HOVER_ID not in gym.registry:
        gym.register(id=HOVER_ID, entry_point="reciperl.envs.native:make_hover_view")
    register_native(_ID, lambda n, device: BatchedCartPole(n, device=device))
    register_native(HOVER_ID, _hover)
    if NAV_ID not in gym.registry:
        gym.register(id=NAV_ID, entry_point="reciperl.envs.native:make_nav_view")
    if NAV_LIDAR_ID not in gym.registry:
        gym.register(id=NAV_LIDAR_ID, entry_point="reciperl.envs.native:make_nav_lidar_view")
    register_native(NAV_ID, _nav("state"))
    register_native(NAV_LIDAR_ID, _nav("lidar"))
    if NAV_CAMERA_ID not in gym.registry:
        gym.register(id=NAV_CAMERA_ID, entry_point="reciperl.envs.native:make_nav_camera_view")
    register_native(NAV_CAMERA_ID, _nav("camera"))
    if COMBAT_DEFENDER_ID not in gym.registry:
        gym.register(id=COMBAT_DEFENDER_ID, entry_point="reciperl.envs.drones.combat:make_combat_defender_view")
    if COMBAT_ATTACKER_ID not in gym.registry:
        gym.register(id=COMBAT_ATTACKER_ID, entry_point="reciperl.envs.drones.combat:make_combat_attacker_view")
    register_native(COMBAT_DEFENDER_ID, _combat("defender"))
    register_native(COMBAT_ATTACKER_ID, _combat("attacker"))


register_all()

__all__ = ["BatchedCartPole", "CartPoleParams", "register_all"]
