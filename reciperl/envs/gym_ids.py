"""The Gymnasium ids of the native envs and their registration, without importing torch.

``import reciperl`` calls :func:`register_gym_ids`: afterwards ``gymnasium.make("reciperl/CartPole-v1")``
and ``gymnasium.make_vec(...)`` work. The entry points are ``module:name`` strings, so Gymnasium
imports the env's code (and torch) only when an env is made, and the command line starts without
torch. :mod:`reciperl.envs.native` registers the batched torch envs with reciperl's own registry.
"""

from __future__ import annotations

#: Gymnasium id -> (entry_point, vector_entry_point, max_episode_steps)
GYM_IDS: dict[str, tuple[str, str, int | None]] = {
    "reciperl/CartPole-v1": ("reciperl.envs.native.cartpole:CartPoleTwinEnv",
                             "reciperl.envs.native.cartpole:CartPoleTwinVectorEnv", 500),
    "reciperl/QuadcopterHover-v0": ("reciperl.envs.native:make_hover_view", "reciperl.envs.native:make_hover_vec", None),
    "reciperl/NavSpikes-v0": ("reciperl.envs.native:make_nav_view", "reciperl.envs.native:make_nav_vec", None),
    "reciperl/NavSpikesLidar-v0": ("reciperl.envs.native:make_nav_lidar_view", "reciperl.envs.native:make_nav_lidar_vec", None),
    "reciperl/NavSpikesCamera-v0": ("reciperl.envs.native:make_nav_camera_view", "reciperl.envs.native:make_nav_camera_vec", None),
    "reciperl/NavSpikesDistill-v0": ("reciperl.envs.native:make_nav_distill_view", "reciperl.envs.native:make_nav_distill_vec", None),
    "reciperl/CombatDefender-v0": ("reciperl.envs.drones.combat:make_combat_defender_view",
                                   "reciperl.envs.native:make_combat_defender_vec", None),
    "reciperl/CombatAttacker-v0": ("reciperl.envs.drones.combat:make_combat_attacker_view",
                                   "reciperl.envs.native:make_combat_attacker_vec", None),
}


def register_gym_ids() -> None:
    """Register every native id with Gymnasium (idempotent: an id Gymnasium knows already keeps its
    spec, only gaining the vector entry point if it has none)."""
    import gymnasium as gym

    for env_id, (entry, vector_entry, max_steps) in GYM_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, vector_entry_point=vector_entry, max_episode_steps=max_steps)
        elif gym.registry[env_id].vector_entry_point is None:
            gym.registry[env_id].vector_entry_point = vector_entry


__all__ = ["GYM_IDS", "register_gym_ids"]
