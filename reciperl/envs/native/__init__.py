"""Native batched torch environments, registered with Gymnasium and with reciperl's env registry.

``import reciperl`` registers them (the Gymnasium ids: :mod:`reciperl.envs.gym_ids`; importing
:mod:`reciperl.envs.registry` registers the batched envs here): ``gymnasium.make("reciperl/CartPole-v1")`` (single env with
Gymnasium's TimeLimit), ``gymnasium.make_vec("reciperl/CartPole-v1", num_envs=N)`` (the batched
numpy VectorEnv), and ``reciperl train ppo --env reciperl/CartPole-v1`` (the torch env directly).

Every id has a ``vector_entry_point``, which ``gymnasium.make_vec`` uses by default (and with
``vectorization_mode="vector_entry_point"``): one ``vector_view.BatchedVectorEnv`` over the batched
torch env that ``reciperl.envs.registry`` builds for the id, not a ``SyncVectorEnv`` of single-env
views. For the drone ids ``make_vec``'s extra kwargs go to that env's constructor, besides ``device``
(default ``"cpu"``) and ``render_mode`` (``"rgb_array"`` renders env 0), e.g.
``gym.make_vec("reciperl/NavSpikes-v0", num_envs=64, config=NavConfig(episode_length_s=5.0))``;
CartPole's takes ``max_episode_steps`` and ``render_mode``.
"""

from __future__ import annotations

import gymnasium as gym
import torch

from reciperl.envs.drones.combat import COMBAT_ATTACKER_ID, COMBAT_DEFENDER_ID
from reciperl.envs.gym_ids import register_gym_ids
from reciperl.envs.native.cartpole import BatchedCartPole, CartPoleParams
from reciperl.envs.native.vector_view import BatchedVectorEnv
from reciperl.envs.registry import register_native

_ID = "reciperl/CartPole-v1"
HOVER_ID = "reciperl/QuadcopterHover-v0"


def _hover(n: int, device: torch.device, **kwargs):  # noqa: ANN202
    from reciperl.envs.drones.hover import BatchedHover

    return BatchedHover(n, device=device, **kwargs)


def make_hover_view(render_mode: str | None = None) -> gym.Env:
    """Single-env view of the hover task (no random episode start: that is for batched training)."""
    from reciperl.envs.drones.hover import BatchedHover, HoverConfig
    from reciperl.envs.native.gym_view import SingleEnvView

    return SingleEnvView(lambda n: BatchedHover(n, config=HoverConfig(randomize_episode_start=False)), render_mode)


NAV_ID = "reciperl/NavSpikes-v0"
NAV_LIDAR_ID = "reciperl/NavSpikesLidar-v0"
NAV_CAMERA_ID = "reciperl/NavSpikesCamera-v0"
NAV_DISTILL_ID = "reciperl/NavSpikesDistill-v0"  # privileged and LiDAR groups in one observation (distillation)


def _nav(obs: str):  # noqa: ANN202
    def make(n: int, device: torch.device, **kwargs):  # noqa: ANN202
        from reciperl.envs.drones.nav import BatchedNav

        return BatchedNav(n, obs=obs, device=device, **kwargs)

    return make


def make_nav_view(render_mode: str | None = None, obs: str = "privileged") -> gym.Env:
    """Single-env view of spike navigation (no random episode start: that is for batched training)."""
    from reciperl.envs.drones.nav import BatchedNav, NavConfig
    from reciperl.envs.native.gym_view import SingleEnvView

    return SingleEnvView(lambda n: BatchedNav(n, obs=obs, config=NavConfig(randomize_episode_start=False)), render_mode)


def make_nav_lidar_view(render_mode: str | None = None) -> gym.Env:
    return make_nav_view(render_mode, obs="lidar")


def make_nav_camera_view(render_mode: str | None = None) -> gym.Env:
    return make_nav_view(render_mode, obs="camera")


def make_nav_distill_view(render_mode: str | None = None) -> gym.Env:
    return make_nav_view(render_mode, obs="privileged_lidar")


def _combat(side: str):  # noqa: ANN202
    """Task B seen by one side: the other flies its scripted controller (``envs/multiagent.FixedOpponentEnv``)."""

    def make(n: int, device: torch.device, **kwargs):  # noqa: ANN202
        from reciperl.envs.drones import combat

        return (combat.make_combat_defender if side == "defender" else combat.make_combat_attacker)(n, device, **kwargs)

    return make


#: the batched torch env of each drone id: factory(num_envs, device, **constructor kwargs); registered
#: with ``register_native`` and behind each id's Gymnasium ``vector_entry_point``
_DRONE_FACTORIES = {
    HOVER_ID: _hover,
    NAV_ID: _nav("privileged"),
    NAV_LIDAR_ID: _nav("lidar"),
    NAV_CAMERA_ID: _nav("camera"),
    NAV_DISTILL_ID: _nav("privileged_lidar"),
    COMBAT_DEFENDER_ID: _combat("defender"),
    COMBAT_ATTACKER_ID: _combat("attacker"),
}


def _vector_entry(env_id: str, name: str):  # noqa: ANN202
    def make(num_envs: int = 1, render_mode: str | None = None, device: str | torch.device = "cpu", **kwargs) -> BatchedVectorEnv:
        return BatchedVectorEnv(_DRONE_FACTORIES[env_id](num_envs, torch.device(device), **kwargs), render_mode=render_mode)

    make.__name__ = make.__qualname__ = name
    make.__doc__ = (f"``gymnasium.make_vec({env_id!r}, num_envs=N, **kwargs)``: the batched env as one numpy VectorEnv "
                    "(kwargs go to its constructor).")
    return make


make_hover_vec = _vector_entry(HOVER_ID, "make_hover_vec")
make_nav_vec = _vector_entry(NAV_ID, "make_nav_vec")
make_nav_lidar_vec = _vector_entry(NAV_LIDAR_ID, "make_nav_lidar_vec")
make_nav_camera_vec = _vector_entry(NAV_CAMERA_ID, "make_nav_camera_vec")
make_nav_distill_vec = _vector_entry(NAV_DISTILL_ID, "make_nav_distill_vec")
make_combat_defender_vec = _vector_entry(COMBAT_DEFENDER_ID, "make_combat_defender_vec")
make_combat_attacker_vec = _vector_entry(COMBAT_ATTACKER_ID, "make_combat_attacker_vec")

def register_all() -> None:
    """Register every native id with Gymnasium (:func:`~reciperl.envs.gym_ids.register_gym_ids`) and
    its batched torch env with reciperl's registry (idempotent)."""
    register_gym_ids()
    register_native(_ID, lambda n, device, **kw: BatchedCartPole(n, device=device, **kw), options=lambda: BatchedCartPole)
    for env_id, factory in _DRONE_FACTORIES.items():
        target, fixed = _OPTION_TARGETS[env_id]
        register_native(env_id, factory, options=target, fixed=fixed)


def _hover_cls():  # noqa: ANN202
    from reciperl.envs.drones.hover import BatchedHover

    return BatchedHover


def _nav_cls():  # noqa: ANN202
    from reciperl.envs.drones.nav import BatchedNav

    return BatchedNav


def _combat_fn(side: str):  # noqa: ANN202
    def get():  # noqa: ANN202
        from reciperl.envs.drones import combat

        return combat.make_combat_defender if side == "defender" else combat.make_combat_attacker

    return get


#: what a recipe's env.* options are checked against per id (constructor, options the id fixes)
_OPTION_TARGETS = {
    HOVER_ID: (_hover_cls, frozenset()),
    NAV_ID: (_nav_cls, frozenset({"obs"})),
    NAV_LIDAR_ID: (_nav_cls, frozenset({"obs"})),
    NAV_CAMERA_ID: (_nav_cls, frozenset({"obs"})),
    NAV_DISTILL_ID: (_nav_cls, frozenset({"obs"})),
    COMBAT_DEFENDER_ID: (_combat_fn("defender"), frozenset()),
    COMBAT_ATTACKER_ID: (_combat_fn("attacker"), frozenset()),
}


register_all()

__all__ = ["BatchedCartPole", "BatchedVectorEnv", "CartPoleParams", "register_all"]
