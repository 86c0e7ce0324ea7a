"""A single-env Gymnasium view of any native batched env (for ``gymnasium.make`` and ``check_env``)."""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch

from reciperl.envs.vector import VecEnv


class SingleEnvView(gym.Env):
    """``factory(1)`` behind the Gymnasium single-env API; the last step of an episode returns its final obs."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, factory: Callable[[int], VecEnv], render_mode: str | None = None) -> None:
        self.vec = factory(1)
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space
        self.render_mode = render_mode

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        # the batched env has its own torch generator: seed it from Gymnasium's np_random
        obs = self.vec.reset(int(self.np_random.integers(2**31)))
        return obs[0].cpu().numpy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = torch.as_tensor(np.asarray(action))[None]
        obs, rew, term, trunc, info = self.vec.step(a)
        o = info["final_obs"][0] if "final_obs" in info else obs[0]
        out: dict[str, Any] = {}
        for k, v in info.get("episode_metrics", {}).items():
            out[k] = float(v[0])
        return o.cpu().numpy(), float(rew[0]), bool(term[0]), bool(trunc[0]), out

    def render(self) -> np.ndarray | None:
        return self.vec.render(0) if self.render_mode == "rgb_array" else None
