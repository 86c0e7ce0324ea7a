"""Image observations of Gymnasium envs: a Box of shape (H, W, C), (C, H, W) or (H, W) becomes the flat,
channel-first float vector that reciperl's storage and networks take.

reciperl keeps observations as flat ``[N, D]`` float tensors and finds image-like blocks in them through
the env's ``obs_layout`` / ``obs_shapes`` (the CNN encoder, ``network.encoder=cnn``, reads its block
back as ``[N, C, H, W]``). A Gymnasium image observation is turned into that form at the env boundary:

* **channel order**: a 3-D Box is channel-last when its last dimension is the smallest (Atari's and
  most renderers' ``(H, W, C)``), else channel-first when its first one is (PyTorch's ``(C, H, W)``);
  this is Stable-Baselines3's rule (``is_image_space_channels_first``: the smallest dimension is the
  channel one; a tie is channel-first). A 2-D Box ``(H, W)`` is one channel. Channel-last images are transposed to ``(C, H, W)``;
* **scale**: ``uint8`` images are divided by 255, to [0, 1], as Stable-Baselines3 and CleanRL do before a
  CNN (``NatureCNN``'s ``x / 255``); other dtypes are taken as they are.

The same transform is stored in a trained policy's spec, so ``predict`` takes the env's raw images
(one ``(H, W, C)`` observation or a batch of them) as well as flat vectors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

#: the name of the image block of a Gymnasium image observation in ``obs_layout`` / ``obs_shapes``
IMAGE_BLOCK = "image"


@dataclass(frozen=True)
class ImageObservation:
    """How one raw image observation maps to the flat channel-first vector (see the module docstring)."""

    raw_shape: tuple[int, ...]  # the env's observation shape: (H, W, C), (C, H, W) or (H, W)
    channels_last: bool  # (H, W, C): transposed to (C, H, W)
    scale: float  # multiplies the values: 1 / 255 for uint8 images, 1 otherwise

    @property
    def shape(self) -> tuple[int, int, int]:
        """The channel-first image shape ``(C, H, W)``."""
        s = self.raw_shape
        if len(s) == 2:
            return (1, s[0], s[1])
        return (s[2], s[0], s[1]) if self.channels_last else (s[0], s[1], s[2])

    @property
    def dim(self) -> int:
        c, h, w = self.shape
        return c * h * w

    def flatten(self, x: Any) -> Any:
        """Raw images ``[..., *raw_shape]`` (numpy or torch) to float32 vectors ``[..., C·H·W]``."""
        lead = x.shape[: x.ndim - len(self.raw_shape)]
        if tuple(x.shape[len(lead):]) != self.raw_shape:
            raise ValueError(f"image observations must have shape {self.raw_shape}, got {tuple(x.shape)}")
        if self.channels_last:  # (..., H, W, C) -> (..., C, H, W)
            n = len(lead)
            order = (*range(n), n + 2, n, n + 1)
            x = x.transpose(order) if isinstance(x, np.ndarray) else x.permute(order)
        if isinstance(x, np.ndarray):
            y = x.reshape(*lead, self.dim).astype(np.float32)
        else:
            y = x.reshape(*lead, self.dim).to(torch.float32)
        return y * self.scale if self.scale != 1.0 else y

    def flat_space(self, space: gym.spaces.Box) -> gym.spaces.Box:
        """The Box of the flat vectors: the raw bounds, transformed as the values are."""
        low, high = self.flatten(np.asarray(space.low)), self.flatten(np.asarray(space.high))
        return gym.spaces.Box(low, high, (self.dim,), np.float32)

    def to_dict(self) -> dict[str, Any]:
        """Plain containers (a policy spec is loaded with ``weights_only=True``)."""
        return {"kind": "image", "raw_shape": list(self.raw_shape), "channels_last": self.channels_last, "scale": self.scale}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "ImageObservation":
        if d.get("kind") != "image":
            raise ValueError(f"unknown observation transform {d.get('kind')!r}")
        return ImageObservation(tuple(int(s) for s in d["raw_shape"]), bool(d["channels_last"]), float(d["scale"]))


def image_observation(space: gym.Space, env_id: str = "the environment") -> ImageObservation | None:
    """The transform of an image-like Box (2-D or 3-D), None for a flat Box; a Box of more dimensions is refused."""
    if not isinstance(space, gym.spaces.Box) or len(space.shape) <= 1:
        return None
    shape = tuple(int(s) for s in space.shape)
    if len(shape) > 3:
        from reciperl.envs.gym_adapter import EnvError

        raise EnvError(f"{env_id}: observation space {space} has {len(shape)} dimensions; images are (H, W, C), (C, H, W) "
                       "or (H, W): flatten or stack it (e.g. gymnasium.wrappers.FlattenObservation)")
    # Stable-Baselines3's rule: the smallest dimension is the channels' (a tie goes to channel-first)
    channels_last = len(shape) == 3 and int(np.argmin(shape)) != 0
    scale = 1.0 / 255.0 if space.dtype == np.uint8 else 1.0
    return ImageObservation(shape, channels_last, scale)


def flatten_images(transform: ImageObservation | None, x: Tensor | np.ndarray) -> Tensor | np.ndarray:
    """``transform.flatten(x)`` where ``x`` holds raw images; ``x`` unchanged otherwise (already flat)."""
    n = len(transform.raw_shape) if transform is not None else 0
    if transform is None or x.ndim < n or tuple(x.shape[x.ndim - n:]) != transform.raw_shape:
        return x
    return transform.flatten(x)


__all__ = ["IMAGE_BLOCK", "ImageObservation", "flatten_images", "image_observation"]
