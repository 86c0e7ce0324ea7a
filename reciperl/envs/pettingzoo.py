"""PettingZoo ``ParallelEnv`` view of a batched multi-agent torch env (env 0 of a one-env batch).

``ParallelEnvAdapter(make_batched)`` builds ``make_batched(1)`` (a ``reciperl.envs.multiagent.
MultiAgentVecEnv``) and speaks PettingZoo's parallel API over it: numpy float32 observations, python
float rewards, ``terminations`` / ``truncations`` dicts with the env's single episode-level done copied
to every agent, ``infos`` per agent (empty during an episode; on its last step the episode's
metrics as floats, ``episode_return`` / ``episode_length`` and the ``outcome`` code where the env
reports one). ``agents`` lists every agent during an episode and is emptied on the step that ends it
(all agents end together in these envs); ``step`` after that raises until ``reset``. The step that
ends an episode returns the finished episode's last observation (``final_obs``), not the batched
env's auto-reset one, and ``state()`` / ``render()`` show that final state where the env can draw a
state (``render_state``). ``observation_space(agent)`` / ``action_space(agent)`` return the same
objects every call.

``pettingzoo`` is imported on first use of :class:`ParallelEnvAdapter` (this module's
``__getattr__``), so ``reciperl`` imports without it; install ``pip install "pettingzoo>=1.24,<2"``.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import torch

from reciperl.envs.multiagent import MultiAgentVecEnv

_PIP = 'pip install "pettingzoo>=1.24,<2"'


def _adapter_class() -> type:
    cls = globals().get("ParallelEnvAdapter")
    if cls is not None:
        return cls
    try:
        from pettingzoo import ParallelEnv
    except ImportError:
        raise ImportError(f"the PettingZoo adapter needs pettingzoo: {_PIP}") from None

    class ParallelEnvAdapter(ParallelEnv):
        """PettingZoo ``ParallelEnv`` over env 0 of ``make_batched(1)``; see the module docstring."""

        metadata = {"render_modes": ["rgb_array"], "name": "reciperl_multiagent_v0", "render_fps": 50}

        def __init__(self, make_batched: Callable[[int], MultiAgentVecEnv], render_mode: str | None = None,
                     name: str | None = None) -> None:
            if render_mode not in (None, "rgb_array"):
                raise ValueError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
            self.vec = make_batched(1)
            if self.vec.num_envs != 1:
                raise ValueError(f"make_batched(1) built {self.vec.num_envs} envs; the adapter drives exactly one")
            if name is not None:
                self.metadata = {**type(self).metadata, "name": name}
            self.render_mode = render_mode
            self.possible_agents = list(self.vec.possible_agents)
            self.agents: list[str] = []
            self.observation_spaces = {a: self.vec.observation_space(a) for a in self.possible_agents}
            self.action_spaces = {a: self.vec.action_space(a) for a in self.possible_agents}
            self.state_space = self.vec.state_space
            self._final_state: np.ndarray | None = None  # the global state of a just-finished episode

        def observation_space(self, agent: str) -> Any:
            return self.observation_spaces[agent]

        def action_space(self, agent: str) -> Any:
            return self.action_spaces[agent]

        def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
            # seed=None continues the batched env's own generator (a fresh, different episode)
            obs = self.vec.reset(seed=seed)
            self.agents = list(self.possible_agents)
            self._final_state = None
            return {a: _np(obs[a][0]) for a in self.agents}, {a: {} for a in self.agents}

        def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
            if not self.agents:
                raise RuntimeError("the episode is over (agents is empty): call reset() first")
            missing = [a for a in self.agents if a not in actions]
            if missing:
                raise ValueError(f"step needs an action for every live agent; missing {', '.join(missing)}")
            acts = {a: torch.as_tensor(np.asarray(actions[a], dtype=np.float32), device=self.vec.device).reshape(1, -1)
                    for a in self.agents}
            obs, rew, term, trunc, info = self.vec.step(acts)
            te, tr = bool(term[0]), bool(trunc[0])
            agents = self.agents
            infos: dict[str, dict] = {a: {} for a in agents}
            if te or tr:
                obs = info["final_obs"]
                extra: dict[str, Any] = {k: float(v[0]) for k, v in info.get("episode_metrics", {}).items()}
                if "outcome" in info:
                    extra["outcome"] = int(info["outcome"][0])
                extra["episode_length"] = int(info["episode_length"][0])
                for a in agents:
                    infos[a] = {**extra, "episode_return": float(info["episode_return"][a][0])}
                fs = info.get("final_state")
                self._final_state = _np(fs[0]) if fs is not None else None
                self.agents = []
            out = ({a: _np(obs[a][0]) for a in agents}, {a: float(rew[a][0]) for a in agents},
                   {a: te for a in agents}, {a: tr for a in agents}, infos)
            return out

        def state(self) -> np.ndarray:
            if self._final_state is not None:
                return self._final_state.copy()
            return _np(self.vec.state()[0])

        def render(self) -> np.ndarray | None:
            if self.render_mode != "rgb_array":
                return None
            draw = getattr(self.vec, "render_state", None)
            if self._final_state is not None and draw is not None:
                return draw(self._final_state)
            return self.vec.render(0)

        def close(self) -> None:
            self.vec.close()

    ParallelEnvAdapter.__module__ = __name__
    ParallelEnvAdapter.__qualname__ = "ParallelEnvAdapter"
    globals()["ParallelEnvAdapter"] = ParallelEnvAdapter  # later lookups skip __getattr__
    return ParallelEnvAdapter


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy().astype(np.float32, copy=True)


def __getattr__(name: str) -> Any:
    if name == "ParallelEnvAdapter":
        return _adapter_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def combat_parallel_env(render_mode: str | None = None) -> Any:
    """Task B (1-vs-1 combat) as a PettingZoo ``ParallelEnv`` (no random episode start)."""
    from reciperl.envs.drones.combat import BatchedCombat, CombatConfig

    cfg = CombatConfig(randomize_episode_start=False)
    return _adapter_class()(lambda n: BatchedCombat(n, config=cfg), render_mode=render_mode, name="reciperl_combat_v0")


__all__ = ["ParallelEnvAdapter", "combat_parallel_env"]
