"""Multi-agent batched torch environments as a dict of agents, and single-agent views.

A :class:`MultiAgentVecEnv` runs ``num_envs`` independent copies of a game between named agents.
``reset(seed) -> {agent: obs [N, ...]}`` and ``step({agent: actions [N, ...]}) -> (obs, rewards,
terminated, truncated, info)`` with ``obs`` / ``rewards`` dicts of ``[N, ...]`` / ``[N]`` tensors and
**one** episode-level ``terminated`` / ``truncated`` ``[N]`` per env shared by all agents (IsaacLab's
multi-agent envs reset an env only when all its agents are done; ``agents`` therefore always lists
every agent). Auto-reset happens in the same step, as in the single-agent protocol of
``reciperl.envs.vector``: where an episode ended, ``obs`` is already the next episode's first
observation and ``info`` (present only on such steps) carries ``final_obs`` ({agent: [N, ...]}),
``done``, ``episode_return`` ({agent: float64 [N]}), ``episode_length`` and ``episode_metrics``
({name: [N]} valid at the done indices); an env may add ``final_state`` (the global state at the
episode's end) and other keys. ``state() -> [N, ...]`` is the global state for a centralised critic
(``state_space`` its single-env space). An env with training-only randomisation exposes a boolean
``evaluation`` attribute, as single-agent envs do.

:class:`FixedOpponentEnv` turns one side of a two-player game into a single-agent ``VecEnv`` (the
other side played by a fixed callable on its own observation), so every single-agent recipe trains
it unchanged. The callable is any :class:`reciperl.policies.Policy` (a scripted controller, or
:func:`reciperl.policies.CheckpointPolicy` for a trained run): this module only calls it, and
resolving a checkpoint, run or population into one happens above the env layer
(:mod:`reciperl.policies`, :mod:`reciperl.selfplay.opponent_spec`).
"""

from __future__ import annotations

from typing import Any, Callable, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor


@runtime_checkable
class MultiAgentVecEnv(Protocol):
    possible_agents: tuple[str, ...]
    agents: tuple[str, ...]
    num_envs: int
    device: torch.device
    observation_spaces: dict[str, gym.Space]  # single-env spaces, one object per agent
    action_spaces: dict[str, gym.Space]
    state_space: gym.Space

    def observation_space(self, agent: str) -> gym.Space: ...

    def action_space(self, agent: str) -> gym.Space: ...

    def reset(self, seed: int | None = None) -> dict[str, Tensor]: ...

    def step(self, actions: dict[str, Tensor]) -> tuple[dict[str, Tensor], dict[str, Tensor], Tensor, Tensor, dict[str, Any]]: ...

    def state(self) -> Tensor: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> bool: ...

    def render(self, index: int = 0) -> np.ndarray: ...

    def close(self) -> None: ...


#: what a fixed opponent is: a callable from observations to actions. Structural, so that this layer
#: needs no import of :class:`reciperl.policies.Policy` (which satisfies it, as scripted controllers do)
Policy = Callable[[Tensor], Tensor]


class FixedOpponentEnv:
    """One agent of a two-player ``MultiAgentVecEnv`` behind the single-agent ``VecEnv`` protocol.

    Each step the opponent's actions are ``opponent(its own last observation)`` (under ``no_grad``);
    the learner sees its own observation and reward, ``final_obs`` / ``episode_return`` of its own,
    and the env's ``episode_metrics`` (both sides' reward terms, outcomes) unchanged; the shared
    episode-level done is the learner's. Other ``info`` keys of the wrapped env (``final_state``,
    ``outcome``, ...) are passed through. ``evaluation`` reads and writes the wrapped env's flag.
    """

    def __init__(self, env: MultiAgentVecEnv, learner: str, opponent: Policy, env_id: str | None = None) -> None:
        agents = tuple(env.possible_agents)
        if learner not in agents:
            raise ValueError(f"unknown learner {learner!r}; the agents of this env are {', '.join(agents)}")
        others = [a for a in agents if a != learner]
        if len(others) != 1:
            raise ValueError(f"FixedOpponentEnv needs a two-player env, this one has agents {', '.join(agents)}")
        if not callable(opponent):
            raise TypeError(f"opponent must be a callable obs -> actions, got {type(opponent).__name__}")
        self.env, self.learner, self.opponent_agent, self.opponent = env, learner, others[0], opponent
        self.num_envs = env.num_envs
        self.device = env.device
        self.single_observation_space = env.observation_space(learner)
        self.single_action_space = env.action_space(learner)
        self.env_id = env_id or f"{getattr(env, 'env_id', type(env).__name__)}:{learner}"
        self._opp_obs: Tensor | None = None  # the opponent's latest observation (it acts on it next step)

    @property
    def evaluation(self) -> bool:
        return bool(getattr(self.env, "evaluation", False))

    @evaluation.setter
    def evaluation(self, value: bool) -> None:
        self.env.evaluation = value

    def reset(self, seed: int | None = None) -> Tensor:
        obs = self.env.reset(seed=seed)
        self._opp_obs = obs[self.opponent_agent]
        return obs[self.learner]

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Any]]:
        if self._opp_obs is None:
            raise RuntimeError("call reset() before step()")
        with torch.no_grad():
            opp = self.opponent(self._opp_obs)
        obs, rew, terminated, truncated, info = self.env.step({self.learner: actions, self.opponent_agent: opp})
        self._opp_obs = obs[self.opponent_agent]
        if info:
            info = dict(info)
            for k in ("final_obs", "episode_return"):
                if k in info:
                    info[k] = info[k][self.learner]
        return obs[self.learner], rew[self.learner], terminated, truncated, info

    def state(self) -> Tensor:
        return self.env.state()

    def state_dict(self) -> dict[str, Any]:
        opp = None if self._opp_obs is None else self._opp_obs.detach().cpu().clone()
        return {"supported": True, "env": self.env.state_dict(), "opponent_obs": opp}

    def load_state_dict(self, state: dict[str, Any]) -> bool:
        ok = bool(self.env.load_state_dict(state["env"]))
        opp = state.get("opponent_obs")
        self._opp_obs = None if opp is None else opp.to(self.device)
        return ok

    def render(self, index: int = 0) -> np.ndarray:
        return self.env.render(index)

    def close(self) -> None:
        self.env.close()


# ---------------------------------------------------------------------- multi-agent ids
#: the multi-agent combat game (both sides learn); Gymnasium ids stay single-agent (CombatDefender-v0, ...)
COMBAT_ID = "reciperl/Combat-v0"


def _combat_cls() -> Callable[..., Any]:
    from reciperl.envs.drones.combat import BatchedCombat

    return BatchedCombat


#: multi-agent env id -> the class whose constructor (and config dataclass fields) take its options
MULTIAGENT_ENVS: dict[str, Callable[[], Callable[..., Any]]] = {COMBAT_ID: _combat_cls}


def make_multiagent_env(env_id: str, num_envs: int, device: str | torch.device = "cpu",
                        options: dict[str, Any] | None = None) -> MultiAgentVecEnv:
    """A registered multi-agent env (``reciperl/Combat-v0``), with a recipe's ``env:`` options checked."""
    from reciperl.envs.gym_adapter import EnvError
    from reciperl.envs.options import resolve_options

    if env_id not in MULTIAGENT_ENVS:
        raise EnvError(f"{env_id!r} is not a multi-agent env; multi-agent ids: {', '.join(MULTIAGENT_ENVS)} "
                       "(single-agent views such as reciperl/CombatDefender-v0 train with `reciperl train`)")
    cls = MULTIAGENT_ENVS[env_id]()
    env = cls(num_envs, device=torch.device(device), **resolve_options(cls, dict(options or {}), env_id))
    env.env_id = env_id
    return env


__all__ = ["COMBAT_ID", "FixedOpponentEnv", "MULTIAGENT_ENVS", "MultiAgentVecEnv", "Policy",
           "make_multiagent_env"]
