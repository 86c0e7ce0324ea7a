"""A numpy Gymnasium ``VectorEnv`` view of any native batched torch env (``gymnasium.make_vec``).

``BatchedVectorEnv(env)`` wraps an env that speaks reciperl's torch VecEnv protocol
(``envs/vector.py``) without any per-env loop: actions go in as one numpy array, observations come
out as one array of the observation space's dtype (float32 for every native env), rewards as
float64, ``terminated`` / ``truncated`` as bool arrays. Autoreset is SAME_STEP, like the torch env:
where an episode ended the returned observation is already the next episode's first one, and

- ``infos["final_obs"]`` (``[N, *obs_shape]``) holds the last observation of the finished episodes,
  valid where ``infos["_final_obs"]`` (the done mask) is set; other rows hold this step's observation;
- the torch env's other per-episode entries are passed through as numpy arrays with the same mask
  under ``_<key>``: ``episode_return`` / ``episode_length``, ``episode_metrics`` (a dict of ``[N]``
  arrays, each with its own ``_<name>`` mask, as Gymnasium nests dict infos) and env-specific ones
  such as the combat tasks' ``outcome`` and ``final_state``.

All these keys are present only on steps where at least one episode ended (the torch env builds
them only then), so the common step returns ``infos == {}``. ``render_mode="rgb_array"`` renders
env 0 through the torch env's ``render(index)``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.envs.vector import VecEnv


def _numpy(x: Tensor, dtype: np.dtype | None = None) -> np.ndarray:
    """A numpy copy (on CPU ``Tensor.numpy()`` shares memory with buffers the env may update in place)."""
    a = x.detach().cpu().numpy()
    return a.astype(dtype if dtype is not None else a.dtype, copy=True)


class BatchedVectorEnv(gym.vector.VectorEnv):
    """numpy ``VectorEnv`` over a batched torch env; ``self.env`` is the torch env itself.

    ``reset(seed=s)`` reseeds the env's own generator (a list of seeds: its first one; ``None``
    continues the current stream). ``close()`` closes the torch env.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 50, "autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, env: VecEnv, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
        if render_mode is not None and not callable(getattr(env, "render", None)):
            raise ValueError(f"{type(env).__name__} has no render(index): render_mode must be None")
        self.env = env
        self.num_envs = int(env.num_envs)
        self.device = torch.device(getattr(env, "device", "cpu"))
        self.single_observation_space = env.single_observation_space
        self.single_action_space = env.single_action_space
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.render_mode = render_mode
        dt = getattr(env, "step_dt", None)
        self.metadata = {**type(self).metadata, **({"render_fps": int(round(1.0 / dt))} if dt else {})}
        self._obs_dtype = getattr(self.single_observation_space, "dtype", None)

    # ------------------------------------------------------------------ VectorEnv API
    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        if isinstance(seed, (list, tuple)):
            seed = seed[0]
        super().reset(seed=seed)  # seeds ``self.np_random`` (Gymnasium's, not the env's) when given
        return _numpy(self.env.reset(seed), self._obs_dtype), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = torch.as_tensor(np.asarray(actions), device=self.device)
        obs, rew, term, trunc, info = self.env.step(a)
        infos: dict[str, Any] = {}
        if info and "done" in info:
            done = _numpy(info["done"], np.bool_)
            infos = self._episode_infos(info, done)
        return (_numpy(obs, self._obs_dtype), _numpy(rew, np.float64), _numpy(term, np.bool_), _numpy(trunc, np.bool_), infos)

    def _episode_infos(self, info: dict[str, Any], done: np.ndarray) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in info.items():
            if k == "done":
                continue
            if k == "final_obs" and isinstance(v, Tensor):
                out[k], out["_" + k] = _numpy(v, self._obs_dtype), done
            elif isinstance(v, dict):
                out[k], out["_" + k] = self._episode_infos(v, done), done
            elif isinstance(v, Tensor):
                out[k] = _numpy(v)
                if v.ndim >= 1 and v.shape[0] == self.num_envs:
                    out["_" + k] = done
            else:
                out[k] = v
        return out

    def render(self) -> np.ndarray | None:
        return self.env.render(0) if self.render_mode == "rgb_array" else None

    def close_extras(self, **kwargs: Any) -> None:
        close = getattr(self.env, "close", None)
        if callable(close):
            close()
