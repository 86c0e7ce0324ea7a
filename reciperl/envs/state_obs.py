"""The env's global state as an observation group: ``network.critic_obs: [state]`` (or the actor's).

An env with a global state (``env.state()`` ``[N, S]``, and ``info["final_state"]`` on steps where
episodes end, as the combat task and its fixed-opponent views give) can feed it to either network:
:class:`WithState` appends it to the observation, so storage stays one flat tensor and the groups
are ``obs`` (the env's own observation, ``[0, D)``), ``state`` (``[D, D + S)``) and the env's own
``obs_layout`` groups. A critic on ``state`` next to an actor on ``obs`` is the centralised critic
of MAPPO ("The Surprising Effectiveness of PPO in Cooperative Multi-Agent Games", Yu et al. 2022).
The actor of such a run reads only ``[0, D)``, so its trained policy acts on the env's plain
observations (see :meth:`reciperl.nn.actor_critic.ActorCritic.normalize`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

STATE_GROUP = "state"
OBS_GROUP = "obs"


class _StateWrapper:
    """What both state wrappers pass through to the env they wrap: evaluation mode, state, checkpoints, rendering."""

    env: Any

    @property
    def evaluation(self) -> bool:
        return bool(getattr(self.env, "evaluation", False))

    @evaluation.setter
    def evaluation(self, value: bool) -> None:
        self.env.evaluation = value

    def state(self) -> Tensor:
        return self.env.state()

    def state_dict(self) -> dict[str, Any]:
        return self.env.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> bool:
        return bool(self.env.load_state_dict(state))

    def render(self, index: int = 0) -> np.ndarray:
        return self.env.render(index)

    def close(self) -> None:
        self.env.close()


class WithState(_StateWrapper):
    """A batched env (the :class:`~reciperl.envs.vector.VecEnv` protocol) whose observations end with ``state()``."""

    def __init__(self, env: Any) -> None:
        if not callable(getattr(env, "state", None)):
            raise ValueError(f"{getattr(env, 'env_id', type(env).__name__)} has no global state (no state() method); "
                             "network.actor_obs / critic_obs can name 'state' only for envs that have one, e.g. the combat task")
        self.env = env
        self.num_envs, self.device = env.num_envs, env.device
        self.env_id = getattr(env, "env_id", type(env).__name__)
        self.single_action_space = env.single_action_space
        self.obs_shapes = dict(getattr(env, "obs_shapes", {}) or {})
        self.obs_periodic = dict(getattr(env, "obs_periodic", {}) or {})
        space = env.single_observation_space
        D = int(space.shape[0])
        try:
            S = int(env.state().shape[-1])
        except Exception:  # noqa: BLE001 - a state defined only after a reset (the runner resets with its seed next)
            env.reset(seed=0)
            S = int(env.state().shape[-1])
        low = np.concatenate([np.broadcast_to(space.low, (D,)), np.full(S, -np.inf)]).astype(np.float32)
        high = np.concatenate([np.broadcast_to(space.high, (D,)), np.full(S, np.inf)]).astype(np.float32)
        self.single_observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.obs_layout = {**dict(getattr(env, "obs_layout", {}) or {}), OBS_GROUP: slice(0, D), STATE_GROUP: slice(D, D + S)}


    def _with_state(self, obs: Tensor) -> Tensor:
        return torch.cat([obs, self.env.state().to(obs.dtype)], -1)

    def reset(self, seed: int | None = None) -> Tensor:
        return self._with_state(self.env.reset(seed=seed))

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Any]]:
        obs, rew, term, trunc, info = self.env.step(actions)
        if "final_obs" in info:
            if "final_state" not in info:
                raise ValueError(f"{self.env_id} reports no info['final_state'] when episodes end; a critic on 'state' "
                                 "needs it to bootstrap truncated episodes")
            info = dict(info)
            info["final_obs"] = torch.cat([info["final_obs"], info["final_state"].to(info["final_obs"].dtype)], -1)
        return self._with_state(obs), rew, term, trunc, info



class MultiAgentWithState(_StateWrapper):
    """A :class:`~reciperl.envs.multiagent.MultiAgentVecEnv` whose every agent's observation ends with ``state()``.

    MAPPO's centralised critic in self-play: each agent's groups are ``obs`` (its own observation),
    ``state`` (the global state) and the env's own ``obs_layout`` groups; ``final_obs`` gets
    ``info["final_state"]`` appended, which the env must report where episodes end.
    """

    def __init__(self, env: Any) -> None:
        if not callable(getattr(env, "state", None)):
            raise ValueError(f"{getattr(env, 'env_id', type(env).__name__)} has no global state (no state() method); "
                             "network.actor_obs / critic_obs can name 'state' only for envs that have one")
        self.env = env
        self.possible_agents = self.agents = tuple(env.possible_agents)
        self.num_envs, self.device = env.num_envs, env.device
        self.env_id = getattr(env, "env_id", type(env).__name__)
        self.state_space = env.state_space
        S = int(env.state_space.shape[0])
        self.observation_spaces: dict[str, gym.Space] = {}
        self.obs_layouts: dict[str, dict[str, slice]] = {}
        for a in self.possible_agents:
            space = env.observation_space(a)
            D = int(space.shape[0])
            self.observation_spaces[a] = gym.spaces.Box(
                np.concatenate([np.broadcast_to(space.low, (D,)), np.full(S, -np.inf)]).astype(np.float32),
                np.concatenate([np.broadcast_to(space.high, (D,)), np.full(S, np.inf)]).astype(np.float32), dtype=np.float32)
            self.obs_layouts[a] = {**dict(getattr(env, "obs_layout", {}) or {}), OBS_GROUP: slice(0, D), STATE_GROUP: slice(D, D + S)}
        self.action_spaces = {a: env.action_space(a) for a in self.possible_agents}

    def observation_space(self, agent: str) -> gym.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gym.Space:
        return self.action_spaces[agent]


    def _with_state(self, obs: dict[str, Tensor], state: Tensor) -> dict[str, Tensor]:
        return {a: torch.cat([obs[a], state.to(obs[a].dtype)], -1) for a in self.possible_agents}

    def reset(self, seed: int | None = None) -> dict[str, Tensor]:
        obs = self.env.reset(seed=seed)
        return self._with_state(obs, self.env.state())

    def step(self, actions: dict[str, Tensor]) -> tuple[dict[str, Tensor], dict[str, Tensor], Tensor, Tensor, dict[str, Any]]:
        obs, rew, term, trunc, info = self.env.step(actions)
        obs = self._with_state(obs, self.env.state())
        if "final_obs" in info:
            if "final_state" not in info:
                raise ValueError(f"{self.env_id} reports no info['final_state'] when episodes end; "
                                 "a network on 'state' needs it to bootstrap truncated episodes")
            info = dict(info)
            info["final_obs"] = self._with_state(info["final_obs"], info["final_state"])
        return obs, rew, term, trunc, info



def uses_state(actor_obs: tuple[str, ...], critic_obs: tuple[str, ...]) -> bool:
    return STATE_GROUP in actor_obs or STATE_GROUP in critic_obs


__all__ = ["MultiAgentWithState", "OBS_GROUP", "STATE_GROUP", "WithState", "uses_state"]
