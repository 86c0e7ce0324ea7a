"""Environment ids -> VecEnv. Gymnasium ids go through the adapter; native batched envs register here."""

from __future__ import annotations

from typing import Any, Callable

import torch

from reciperl.envs.gym_adapter import GymVecEnv
from reciperl.envs.vector import VecEnv

#: native batched torch environments: id -> factory(num_envs, device, **options) -> VecEnv
NATIVE: dict[str, Callable[..., VecEnv]] = {}
#: id -> (a callable giving the constructor whose signature defines the id's options, options the id fixes)
NATIVE_OPTIONS: dict[str, tuple[Callable[[], Callable[..., Any]], frozenset[str]]] = {}


def register_native(env_id: str, factory: Callable[..., VecEnv], options: Callable[[], Callable[..., Any]] | None = None,
                    fixed: frozenset[str] | set[str] = frozenset()) -> None:
    """Register a batched torch env; ``options()`` returns the constructor its ``env.*`` options are checked against."""
    NATIVE[env_id] = factory
    if options is not None:
        NATIVE_OPTIONS[env_id] = (options, frozenset(fixed))


def env_kwargs(env_id: str, options: dict[str, Any] | None) -> dict[str, Any]:
    """A recipe's ``env:`` options for ``env_id`` as checked constructor kwargs (see :mod:`reciperl.envs.options`)."""
    from reciperl.envs.options import EnvOptionError, gym_target, resolve_options

    if not options:
        return {}
    if env_id in NATIVE:
        if env_id not in NATIVE_OPTIONS:
            raise EnvOptionError(f"{env_id} takes no env options (got {', '.join('env.' + k for k in options)})")
        target, fixed = NATIVE_OPTIONS[env_id]
        return resolve_options(target(), options, env_id, fixed)
    target = gym_target(env_id)
    return resolve_options(target, options, env_id) if target is not None else dict(options)


def make_vec_env(env_id: str, num_envs: int, device: str | torch.device = "cpu", options: dict[str, Any] | None = None) -> VecEnv:
    kwargs = env_kwargs(env_id, options)
    if env_id in NATIVE:
        return NATIVE[env_id](num_envs, torch.device(device), **kwargs)
    return GymVecEnv(env_id, num_envs, device=device, env_kwargs=kwargs)
