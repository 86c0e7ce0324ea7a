"""What makes a policy an expert: a name and the spaces it acts in, checked against the env's."""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
from torch import Tensor

from reciperl.policies import FunctionPolicy


class ExpertError(ValueError):
    """An expert that cannot label this env (unknown name, other spaces); the message names the fix."""


class Expert(FunctionPolicy):
    """A scripted controller as a named :class:`~reciperl.policies.Policy` with its spaces.

    ``expert(obs)`` maps a batch ``[B, D]`` to the expert's deterministic actions (the labels).
    """

    def __init__(self, fn: Callable[[Tensor], Tensor], name: str, observation_space: gym.Space,
                 action_space: gym.Space) -> None:
        super().__init__(fn, name=name, obs_dim=int(observation_space.shape[0]))
        self.observation_space, self.action_space = observation_space, action_space

    def __repr__(self) -> str:
        return f"Expert({self.name}: obs {self.observation_space.shape}, actions {self.action_space})"


def _describe(space: gym.Space | None) -> str:
    if space is None:
        return "unknown"
    if isinstance(space, gym.spaces.Discrete):
        return f"Discrete({int(space.n)})"
    if isinstance(space, gym.spaces.Box):
        return f"Box{tuple(int(d) for d in space.shape)}"
    return str(space)


def expert_spaces(expert: Any) -> tuple[gym.Space | None, gym.Space | None, tuple[int, ...]]:
    """(observation space, action space, accepted observation sizes) an expert declares."""
    obs_space = getattr(expert, "observation_space", None)
    act_space = getattr(expert, "action_space", None)
    dims = getattr(expert, "accepted_dims", None)
    if dims is None and obs_space is not None:
        dims = (int(obs_space.shape[0]),)
    if dims is None and getattr(expert, "obs_dim", None) is not None:
        dims = (int(expert.obs_dim),)
    return obs_space, act_space, tuple(dims or ())


def check_expert(expert: Any, observation_dim: int, action_space: gym.Space, env_name: str, what: str = "expert") -> None:
    """Refuse, in one line naming both, an expert whose spaces are not the env's.

    ``observation_dim`` is the size of what the expert will be given (the env's observation, or the
    observation group it reads); ``action_space`` the env's.
    """
    obs_space, act_space, dims = expert_spaces(expert)
    name = getattr(expert, "name", None) or repr(expert)
    env_obs = f"Box({observation_dim},)"
    if dims and observation_dim not in dims:
        have = " or ".join(f"Box({d},)" for d in dims)
        raise ExpertError(f"the {what} {name} acts on observations {have} and actions {_describe(act_space)}, but {env_name} has "
                          f"observations {env_obs} and actions {_describe(action_space)}; choose an {what} of this env")
    if act_space is None:
        return
    from reciperl.envs.registry import space_key

    mine, theirs = space_key(act_space), space_key(action_space)
    same = mine is not None and mine == theirs
    if not same:
        have = " or ".join(f"Box({d},)" for d in dims) if dims else "?"
        raise ExpertError(f"the {what} {name} acts on observations {have} and actions {_describe(act_space)}, but {env_name} has "
                          f"observations {env_obs} and actions {_describe(action_space)}; choose an {what} of this env")


__all__ = ["Expert", "ExpertError", "check_expert", "expert_spaces"]
