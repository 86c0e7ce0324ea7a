"""Who plays where in self-play: the per-env-row opponent map of a two-player run.

Each side's learner plays a fixed block of env rows (``learner_rows``); the rest of that side
(``other_rows``) and, in an S-IPPO pooled chunk, the whole paused side are played by frozen policies:

- **pooled chunk** (S-IPPO, ``multiagent.pool_prob``): ``pooled_side`` learns against one member of
  the opponent's population (``pooled_member``), drawn at the chunk end; the live opponent is paused
  (neither acts nor learns) for the chunk.
- **per-env mixing** (``multiagent.pool_envs_fraction`` f): a block of ``round(f · num_envs)`` envs
  has the pooled side live against frozen members, one member drawn uniformly per env per rollout
  (:meth:`SelfPlayOpponents.begin_rollout`), all members in one batched forward
  (:class:`~reciperl.selfplay.stacked.StackedPolicies`). Until the opponent's population has its
  first member, those envs' opponent is the live opponent's deterministic policy.

:class:`SelfPlayOpponents` is the :class:`~reciperl.learn.runner.Opponents` of
:class:`~reciperl.selfplay.runner.SelfPlayRunner`; its draws come from its own generator (saved in
checkpoints by the chunk callback, :class:`~reciperl.selfplay.chunks.ChunkSchedule`).

Both kinds draw from the opponent's **pool** (:func:`pool_members`): every member so far (the
thesis), or, beyond it, only the ``multiagent.pool_size`` M newest ones (oldest out) and/or all but
the member added at the latest chunk end (``multiagent.pool_exclude_latest``: the live opponent's
own copy). With both, the latest member is left out first, then the M newest of the rest are kept.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import Tensor

from reciperl.io.checkpoint import CheckpointError
from reciperl.learn.learner import Learner
from reciperl.learn.runner import Opponents
from reciperl.recipe.config import MultiAgentConfig
from reciperl.selfplay.population import Member, Population
from reciperl.selfplay.stacked import StackedPolicies


def pool_members(members: Sequence[Member], size: int = 0, exclude: str | None = None) -> list[Member]:
    """The members a frozen-opponent draw may pick, in population order.

    ``exclude``: a member's name left out (``multiagent.pool_exclude_latest``: the one added at this
    chunk end); then ``size`` > 0 keeps only the ``size`` newest of the rest (``multiagent.pool_size``,
    oldest out). ``size`` 0 and no ``exclude``: every member, the same list (the thesis's S-IPPO pool).
    """
    out = [m for m in members if m.name != exclude] if exclude is not None else list(members)
    return out[-size:] if size > 0 else out


class SelfPlayOpponents(Opponents):
    """The opponent map of a two-player self-play run (see the module docstring).

    Args:
        sides: the env's two agents, in its order.
        num_envs: env rows.
        cfg: the recipe's ``multiagent`` section (pooled sides, mixing fraction).
        generator: the run's pool generator (chunk-end draws and per-rollout member draws).
        env_id: how errors name the env.
    """

    def __init__(self, sides: tuple[str, str], num_envs: int, cfg: MultiAgentConfig, generator: torch.Generator,
                 env_id: str = "the env") -> None:
        a, d = sides
        N = num_envs
        self.sides, self.generator = sides, generator
        self.pool_size, self.pool_exclude_latest = cfg.pool_size, cfg.pool_exclude_latest
        self.opponent = {a: d, d: a}
        pooled = set(sides) if cfg.pool_sides == "both" else {cfg.pool_sides}
        if not pooled <= set(sides):
            raise ValueError(f"multiagent.pool_sides={cfg.pool_sides} is not a side of {env_id} (its sides: {', '.join(sides)})")
        if cfg.pool_prob > 0 and cfg.pool_envs_fraction > 0:
            raise ValueError("multiagent.pool_prob (S-IPPO: whole chunks against a frozen opponent) and "
                             "multiagent.pool_envs_fraction (per-env mixing) are alternatives; set one of them to 0")
        if cfg.pool_sides == "both" and cfg.pool_prob > 0.5:
            raise ValueError(f"multiagent.pool_sides=both pools each side with probability multiagent.pool_prob "
                             f"and never both, so pool_prob must be <= 0.5 (got {cfg.pool_prob:g})")
        # per-env mixing: block[s] = envs where s is live against frozen opponents (sides[1]'s block first)
        k = {s: (round(cfg.pool_envs_fraction * N) if s in pooled else 0) for s in sides}
        if cfg.pool_envs_fraction > 0 and any(k[s] == 0 for s in pooled):
            raise ValueError(f"multiagent.pool_envs_fraction={cfg.pool_envs_fraction:g} of rollout.num_envs={N} is no env; "
                             "raise one of them")
        if k[a] + k[d] > N or any(N - k[s] < 1 for s in sides):
            raise ValueError(f"multiagent.pool_envs_fraction={cfg.pool_envs_fraction:g} leaves a side no env to learn in "
                             f"(rollout.num_envs={N}); lower it")
        self.pooled_sides = pooled
        self.mix = k
        self.live_rows = {a: slice(k[d], N), d: slice(0, N - k[a])}  # the opponent's block is where a side is frozen
        self.frozen_rows = {a: slice(0, k[d]), d: slice(N - k[a], N)}
        self.num_live = {s: N - k[self.opponent[s]] for s in sides}
        self.pooled_side: str | None = None  # the side playing this chunk against a frozen opponent
        self.pooled_member: str | None = None  # ... and that opponent's member name
        self.mixed_counts: dict[str, dict[str, int]] = {s: {} for s in sides}
        self.populations: dict[str, Population] = {}
        self.learners: dict[str, Learner] = {}
        self.device = torch.device("cpu")
        self._frozen: dict[str, Any] = {}  # "side:member" -> its policy (loaded once)
        self._stacked: dict[str, StackedPolicies | None] = {}  # side -> its frozen members stacked (mixing)
        self._stacked_names: dict[str, list[str]] = {}  # side -> the names of those members (its pool)

    def bind(self, learners: dict[str, Learner], populations: dict[str, Population]) -> None:
        """The run's learners (the live policies) and populations (the frozen members)."""
        self.learners, self.populations = learners, populations
        self.device = next(iter(learners.values())).device

    # ------------------------------------------------------------------ the Opponents protocol
    def active(self, learners: tuple[str, ...]) -> tuple[str, ...]:
        """Both sides, or the pooled side alone (the live opponent of a pooled chunk is paused)."""
        return learners if self.pooled_side is None else (self.pooled_side,)

    def learner_rows(self, agent: str, num_envs: int) -> slice:
        return self.live_rows[agent]

    def other_rows(self, agent: str, num_envs: int) -> slice:
        return self.frozen_rows[agent]

    def begin_rollout(self) -> None:
        """Per rollout (per-env mixing only): a uniformly drawn frozen member for every env of each mixing block."""
        if self.pooled_side is not None:
            return
        for s in self.sides:
            k = self.mix[self.opponent[s]]
            st = self._stacked.get(s)
            if k == 0 or st is None:
                continue
            idx = torch.randint(len(st), (k,), generator=self.generator)
            st.assign(idx)
            names = self._stacked_names[s]
            counts = self.mixed_counts[s]
            for i, c in enumerate(torch.bincount(idx, minlength=len(st)).tolist()):
                if c:
                    counts[names[i]] = counts.get(names[i], 0) + int(c)

    def act(self, agent: str, obs: Tensor) -> Tensor:
        """``agent`` played by frozen policies on ``obs`` (its frozen rows, or all rows in a chunk it is paused)."""
        if self.pooled_side is not None:  # a pooled chunk: one frozen member everywhere
            return self.frozen_policy(agent, self.pooled_member)(obs)  # type: ignore[arg-type]
        stacked = self._stacked.get(agent)
        if stacked is None:  # no member yet: the live policy, deterministic, not learning here
            return self.learners[agent].model.act_deterministic(obs)
        return stacked(obs)

    # ------------------------------------------------------------------ frozen members
    def member(self, side: str, name: str) -> Member:
        for m in self.populations[side].members:
            if m.name == name:
                return m
        raise CheckpointError(f"the {side} population {self.populations[side].directory} has no member {name}")

    def frozen_policy(self, side: str, name: str) -> Any:
        key = f"{side}:{name}"
        if key not in self._frozen:
            self._frozen[key] = self.populations[side].policy(self.member(side, name), device=str(self.device))
        return self._frozen[key]

    def rebuild(self) -> None:
        """Stack each mixed-against side's frozen pool (after a chunk end or a resume): every member by default."""
        for s in self.sides:
            if self.mix[self.opponent[s]] == 0:
                continue
            pool = self.pool(s)
            names = [m.name for m in pool]
            self._stacked_names[s] = names
            # legacy_numerics: baddbmm and F.elu, as the runner's former StackedActors (runs stay bit-identical)
            self._stacked[s] = (StackedPolicies([self.frozen_policy(s, m.name) for m in pool], s,
                                                names=names, device=self.device, obs_dim=self.learners[s].obs_shape[0],
                                                one_architecture=True, legacy_numerics=True)
                                if pool else None)

    def pool(self, side: str, exclude: str | None = None) -> list[Member]:
        """``side``'s frozen pool now (:func:`pool_members` under the recipe's ``pool_size`` /
        ``pool_exclude_latest``; the excluded member is ``exclude``, or the latest one)."""
        pop = self.populations[side]
        if self.pool_exclude_latest and exclude is None and len(pop):
            exclude = pop.members[-1].name
        return pool_members(pop.members, self.pool_size, exclude if self.pool_exclude_latest else None)

    def reset_cache(self) -> None:
        """Forget loaded members (a resume cut the populations back)."""
        self._frozen, self._stacked, self._stacked_names = {}, {}, {}

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        return {"pool_generator": self.generator.get_state(), "pooled_side": self.pooled_side,
                "pooled_member": self.pooled_member, "mixed_counts": {s: dict(c) for s, c in self.mixed_counts.items()}}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.generator.set_state(sd["pool_generator"])
        self.pooled_side, self.pooled_member = sd["pooled_side"], sd["pooled_member"]
        self.mixed_counts = {s: dict(c) for s, c in sd["mixed_counts"].items()}


__all__ = ["SelfPlayOpponents", "pool_members"]
