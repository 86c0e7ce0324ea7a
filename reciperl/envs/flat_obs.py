"""Gymnasium observations as the flat float32 vectors of reciperl's storage.

Learners, storage and networks take flat ``[N, D]`` float tensors; named slices of them
(``obs_layout``, with ``obs_shapes`` for blocks that are images) are how networks find structure. One
rule turns an env's raw observation into that form, wherever a raw Gymnasium observation enters (the
Gym adapter, the vector-env adapter, ``play``):

* a 1-D **Box** is taken as it is (cast to float32);
* a **Dict** of Boxes is flattened in its key order (``gymnasium.spaces.flatten``), each key a named
  group of ``obs_layout`` that ``network.actor_obs`` / ``network.critic_obs`` select from;
* an **image** Box (2-D or 3-D) becomes its flat channel-first vector with one image block
  (:mod:`reciperl.envs.image_obs`: channel order and the uint8 scale);
* anything else is refused in one line naming the wrapper that fixes it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from reciperl.envs.image_obs import IMAGE_BLOCK, ImageObservation, image_observation


def dict_layout(space: gym.spaces.Dict) -> dict[str, slice]:
    """The slice of each key in ``gymnasium.spaces.flatten`` order (the key order of the Dict space)."""
    layout, start = {}, 0
    for k, sub in space.spaces.items():
        n = int(gym.spaces.flatdim(sub))
        layout[k] = slice(start, start + n)
        start += n
    return layout


@dataclass(frozen=True)
class FlatObservation:
    """How one env's raw observations map to flat float32 vectors (see the module docstring)."""

    raw_space: gym.Space  #: the env's single observation space
    space: gym.spaces.Box  #: the flat Box the learner sees
    layout: dict[str, slice] = field(default_factory=dict)  #: named slices (Dict keys, the image block)
    shapes: dict[str, tuple[int, ...]] = field(default_factory=dict)  #: the image block's (C, H, W)
    image: ImageObservation | None = None  #: the image transform, if the observation is an image

    @property
    def is_plain(self) -> bool:
        """Whether a raw observation already is the flat vector (a 1-D Box: only a cast)."""
        return self.image is None and not isinstance(self.raw_space, gym.spaces.Dict)

    def one(self, obs: Any) -> np.ndarray:
        """One raw observation to a float32 ``[D]`` vector."""
        if self.image is not None:
            return self.image.flatten(np.asarray(obs))
        if isinstance(self.raw_space, gym.spaces.Dict):
            return np.asarray(gym.spaces.flatten(self.raw_space, obs), dtype=np.float32)
        return np.asarray(obs, dtype=np.float32).reshape(self.space.shape)

    def rows(self, obs: Any, batch_space: gym.Space, n: int) -> np.ndarray:
        """A batched raw observation of ``n`` envs (a vector env's, of space ``batch_space``) to ``[n, D]``."""
        if self.image is not None:
            return self.image.flatten(np.asarray(obs))
        if isinstance(self.raw_space, gym.spaces.Dict):
            rows = gym.vector.utils.iterate(batch_space, obs)  # one env's Dict at a time (nested ones too)
            return np.stack([gym.spaces.flatten(self.raw_space, o) for o in rows]).astype(np.float32)
        return np.asarray(obs, dtype=np.float32).reshape(n, *self.space.shape)


def flat_observation(space: gym.Space, env_id: str = "the environment") -> FlatObservation:
    """The flattening of ``space``; a space that is neither a Box nor a Dict of them is refused (:class:`EnvError`)."""
    raw, layout = space, {}
    if isinstance(space, gym.spaces.Dict):
        layout = dict_layout(space)
        space = gym.spaces.flatten_space(space)
    if not isinstance(space, gym.spaces.Box):
        from reciperl.envs.gym_adapter import EnvError

        raise EnvError(f"{env_id}: observation space {space} is not a Box (nor a Dict of them); wrap the env (e.g. "
                       "gymnasium.wrappers.FlattenObservation) before training")
    image = image_observation(space, env_id)
    if image is None:
        return FlatObservation(raw, space, layout)
    return FlatObservation(raw, image.flat_space(space), {IMAGE_BLOCK: slice(0, image.dim)}, {IMAGE_BLOCK: image.shape}, image)


__all__ = ["FlatObservation", "dict_layout", "flat_observation"]
