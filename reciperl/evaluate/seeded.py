"""Gymnasium copies that reset from one seed each, as ``gymnasium.vector`` envs do with ``reset(seed=[...])``.

:class:`~reciperl.envs.gym_adapter.GymVecEnv` seeds copy i with ``seed + i``: right for training,
where only reproducibility matters. Evaluation protocols that fix every episode's start (the
Information Plane's test stage: the Fibonacci numbers, the 100th of which exceeds 2^64) need copy i
to start exactly where Gymnasium's ``env.reset(seed=seeds[i])`` starts, so that a stage on any id is
the same set of episodes as a ``gymnasium.vector.SyncVectorEnv`` seeded with the list.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from torch import Tensor

from reciperl.envs.gym_adapter import GymVecEnv


class SeedListGymVecEnv(GymVecEnv):
    """:class:`GymVecEnv` whose ``reset`` also takes one seed per copy (integers of any size).

    Stepping, auto-reset and episode statistics are the adapter's own (this class only resets): after
    ``reset(seed=[s_0, ...])`` copy i is in Gymnasium's ``reset(seed=s_i)`` state, and its later
    auto-resets continue that seed's stream, as in a Gymnasium vector env seeded with the list.
    """

    def reset(self, seed: int | Sequence[int] | None = None) -> Tensor:
        if seed is None or isinstance(seed, (int, np.integer)):
            return super().reset(seed)
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset(seed=[...]) needs one seed per env: got {len(seeds)} for {self.num_envs} envs")
        super().reset(None)  # the adapter's counters and episode statistics
        for i, (e, s) in enumerate(zip(self.envs, seeds)):
            o, _ = e.reset(seed=int(s))  # re-seeding makes the start independent of the reset above
            e.action_space.seed(int(s))
            self._obs[i] = o
        return self._to_torch(self._obs)


__all__ = ["SeedListGymVecEnv"]
