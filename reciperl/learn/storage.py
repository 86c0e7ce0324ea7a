"""Preallocated rollout storage ``[T, N, ...]`` on the learner's device."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class Rollout:
    obs: Tensor  # [T, N, obs_dim] raw observations (the model normalises internally)
    actions: Tensor  # [T, N, *action_shape] unclipped samples
    logp: Tensor  # [T, N] log-probability under the behaviour policy
    dist_params: Tensor  # [T, N, P] behaviour distribution parameters (for analytic KL)
    values: Tensor  # [T, N] V(s_t)
    next_values: Tensor  # [T, N] V(s_{t+1}); V(final obs) on truncated steps
    rewards: Tensor  # [T, N] (scaled when reward scaling is on)
    terminated: Tensor  # [T, N] bool
    truncated: Tensor  # [T, N] bool
    final_obs: Tensor  # [T, N, obs_dim] last observation of episodes that ended at t (valid where done)
    agent: str = "agent"  # the learner's key in its runner (one side of a multi-agent run)

    @classmethod
    def allocate(
        cls, T: int, N: int, obs_shape: tuple[int, ...], action_shape: tuple[int, ...], param_dim: int,
        discrete: bool, device: torch.device, dtype: torch.dtype = torch.float32,
    ) -> "Rollout":
        z = lambda *s, dt=dtype: torch.zeros(*s, device=device, dtype=dt)  # noqa: E731
        return cls(
            obs=z(T, N, *obs_shape),
            actions=z(T, N, *action_shape, dt=torch.long if discrete else dtype),
            logp=z(T, N),
            dist_params=z(T, N, param_dim),
            values=z(T, N),
            next_values=z(T, N),
            rewards=z(T, N),
            terminated=z(T, N, dt=torch.bool),
            truncated=z(T, N, dt=torch.bool),
            final_obs=z(T, N, *obs_shape),
        )

    @property
    def dones(self) -> Tensor:
        return self.terminated | self.truncated


@dataclass
class Batch:
    """A flattened rollout with its estimates: what the update consumes."""

    obs: Tensor
    actions: Tensor
    logp: Tensor
    dist_params: Tensor
    values: Tensor
    advantages: Tensor
    returns: Tensor

    def __len__(self) -> int:
        return self.obs.shape[0]

    _FIELDS = ("obs", "actions", "logp", "dist_params", "values", "advantages", "returns")

    def index(self, idx: Tensor) -> "Batch":
        return Batch(*(getattr(self, k)[idx] for k in self._FIELDS))

    def slice(self, start: int, stop: int) -> "Batch":
        return Batch(*(getattr(self, k)[start:stop] for k in self._FIELDS))
