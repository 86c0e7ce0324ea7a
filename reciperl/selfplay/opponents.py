"""Who plays where in self-play: the per-env-row opponent map of a two-player run.

Each side's learner plays a fixed block of env rows (``learner_rows``); the rest of that side
(``other_rows``) and, in an S-IPPO pooled chunk, the whole paused side are played by frozen policies:

- **pooled chunk** (S-IPPO, ``multiagent.pool_prob``): ``pooled_side`` learns against one member of
  the opponent's population (``pooled_member``), drawn at the chunk end; the live opponent is paused
  (neither acts nor learns) for the chunk.
- **per-env mixing** (``multiagent.pool_envs_fraction`` f): a block of ``round(f · num_envs)`` envs
  has the pooled side live against frozen members, all members in one batched forward
  (:class:`~reciperl.selfplay.stacked.StackedPolicies`). Each env keeps its member for a whole
  episode: a new one is drawn when the env's episode ends (:meth:`SelfPlayOpponents.episodes_ended`),
  so every game is played against one opponent. A chunk end keeps each env's member while it stays in
  the pool; the members that join enter at episode ends. Until the opponent's population has its
  first member, those envs' opponent is the live opponent's deterministic policy.

  The draw is uniform over the pool (``multiagent.pool_weighting=uniform``), or **prioritised
  fictitious self-play** (``pfsp``; Vinyals et al., *Grandmaster level in StarCraft II using
  multi-agent reinforcement learning*, 2019): member i with weight (1 − p_i)^p, where p_i is the
  learner's score against it (win 1, draw ½, loss 0) with a Beta(1, 1) prior,
  p_i = (score_i + 1) / (games_i + 2), over the mixing games it played, and p =
  ``multiagent.pool_pfsp_power`` (AlphaStar's f_hard). The members the learner loses to are drawn
  most, so it keeps training against what it has forgotten. The counts are halved at every chunk end
  (recent chunks weigh most) and kept per member for the whole run; ``chunks.json`` records each
  chunk's counts (``mixed_scores``).

:class:`SelfPlayOpponents` is the :class:`~reciperl.learn.runner.Opponents` of
:class:`~reciperl.selfplay.runner.SelfPlayRunner`; its draws come from its own generator (saved in
checkpoints by the chunk callback, :class:`~reciperl.selfplay.chunks.ChunkSchedule`).

**Anchors** (``multiagent.pool_anchors``, per-env mixing only, beyond the thesis): scripted controllers
that are permanent members of a side's pool, e.g. ``attacker=builtin:combat-attacker`` keeps the
straight-line attack among the attackers the defender mixes against, so that the defender does not
forget a strategy its co-evolving opponent has stopped playing (the exploiters and fixed opponents of
a league, Vinyals et al. 2019). They are drawn like the other members (uniform or pfsp, scored the
same way, named ``builtin:NAME`` in ``mixed_scores``), or with ``multiagent.pool_anchor_prob`` q > 0 a
new episode plays an anchor with probability q and a frozen member otherwise. Before the opponent's
population has a member the anchors play every mixing env.

Both kinds draw from the opponent's **pool** (:func:`pool_members`): every member so far (the
thesis), or, beyond it, only the ``multiagent.pool_size`` M newest ones (oldest out) and/or all but
the member added at the latest chunk end (``multiagent.pool_exclude_latest``: the live opponent's
own copy). With both, the latest member is left out first, then the M newest of the rest are kept.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import torch
from torch import Tensor

from reciperl.io.checkpoint import CheckpointError
from reciperl.learn.learner import Learner
from reciperl.learn.runner import Opponents
from reciperl.recipe.config import MultiAgentConfig
from reciperl.recipe.side_overrides import side_items
from reciperl.selfplay.population import Member, Population
from reciperl.selfplay.stacked import StackedPolicies

#: the outcome flags of a side's win and of a draw in ``info["episode_metrics"]`` (the combat task's)
WIN_FLAG = "outcome/{side}_win"
DRAW_FLAG = "outcome/draw"


def parse_anchors(items: Sequence[str], sides: tuple[str, str], pooled: set[str], mixing: bool) -> dict[str, list[tuple[str, Any]]]:
    """``multiagent.pool_anchors`` as ``{side: [(name, controller), ...]}``: each ``side=builtin:NAME`` item
    is a controller that plays ``side``, kept in ``side``'s pool for the opponent's per-env mixing. A bad
    item is one ``ValueError`` line naming the fix."""
    from reciperl.experts import BUILTIN_PREFIX
    from reciperl.experts.base import ExpertError
    from reciperl.experts.combat import builtin_names, combat_builtin

    out: dict[str, list[tuple[str, Any]]] = {}
    if items and not mixing:
        raise ValueError("multiagent.pool_anchors are members of the per-env mixing pool; set multiagent.pool_envs_fraction > 0")
    example = f"multiagent.pool_anchors={sides[0]}={BUILTIN_PREFIX}combat-{sides[0]}"
    for side, spec in side_items("multiagent.pool_anchors", items, sides, "side=builtin:NAME", example):
        item = f"{side}={spec}"
        opp = sides[1] if side == sides[0] else sides[0]
        if opp not in pooled:
            raise ValueError(f"multiagent.pool_anchors puts {spec} in the {side}'s pool, which only the {opp} mixes against; "
                             f"set multiagent.pool_sides={opp} or both")
        if not spec.startswith(BUILTIN_PREFIX):
            raise ValueError(f"multiagent.pool_anchors entry {item!r}: an anchor is a built-in controller, {BUILTIN_PREFIX}NAME; "
                             f"the built-in controllers: {builtin_names(side)}")
        if any(n == spec for n, _ in out.get(side, [])):
            raise ValueError(f"multiagent.pool_anchors names {side}={spec} twice")
        try:
            ctrl = combat_builtin(spec[len(BUILTIN_PREFIX):], side)
        except ExpertError as e:
            raise ValueError(f"multiagent.pool_anchors entry {item!r}: {e}") from None
        out.setdefault(side, []).append((spec, ctrl))
    return out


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
        if cfg.pool_weighting == "pfsp" and cfg.pool_envs_fraction == 0:
            raise ValueError("multiagent.pool_weighting=pfsp weights the per-env mixing draws; set multiagent.pool_envs_fraction > 0 "
                             "(S-IPPO's chunk draws stay uniform)")
        self.weighting, self.pfsp_power = cfg.pool_weighting, float(cfg.pool_pfsp_power)
        #: side -> its anchors (name, scripted controller): permanent members of its pool, after the frozen ones
        self.anchors = parse_anchors(cfg.pool_anchors, sides, pooled, cfg.pool_envs_fraction > 0)
        self.anchor_prob = float(cfg.pool_anchor_prob)
        if self.anchor_prob > 0 and not self.anchors:
            raise ValueError(f"multiagent.pool_anchor_prob={self.anchor_prob:g} is the probability of drawing an anchor, "
                             "and multiagent.pool_anchors names none; add one (e.g. attacker=builtin:combat-attacker) or set it to 0")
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
        self._stacked_names: dict[str, list[str]] = {}  # side -> the names of those members (its pool, then its anchors)
        self._num_frozen: dict[str, int] = {}  # side -> how many of them are frozen members (the rest are anchors)
        self._assigned: dict[str, Tensor] = {}  # side -> the member index of each env of its mixing block
        self._acc: dict[str, Tensor] = {}  # side -> [members, 2] games and learner's score since the last flush
        self._weights: dict[str, Tensor] = {}  # side -> the draw weights of its pool (pfsp)
        #: side -> {member: [games, the learner's score]} of the mixing games against it (halved at chunk ends)
        self.mixed_scores: dict[str, dict[str, list[float]]] = {s: {} for s in sides}
        self.chunk_scores: dict[str, dict[str, list[float]]] = {s: {} for s in sides}  # this chunk's, unhalved
        self._pending: dict[str, list[str]] | None = None  # a checkpoint's assignments, by member name
        #: sync-free per-step draws (on CUDA): on the device, from their own generator (see use_sync_free)
        self.sync_free = False
        self._step_generator: torch.Generator | None = None
        self._weights_dev: dict[str, Tensor] = {}  # side -> the pfsp weights on the device (per rollout)

    def bind(self, learners: dict[str, Learner], populations: dict[str, Population]) -> None:
        """The run's learners (the live policies) and populations (the frozen members)."""
        self.learners, self.populations = learners, populations
        self.device = next(iter(learners.values())).device
        if self.device.type == "cuda":
            self.use_sync_free()
        if self.anchors:  # the anchors play from the first step (before the first chunk end's rebuild)
            self.rebuild()

    def use_sync_free(self) -> None:
        """Score and redraw the mixing envs' members without a host sync (the default on CUDA).

        Per step, the gated path asks the device whether a mixing env's episode ended and draws on the CPU
        pool generator (the CPU's default: a CPU run's draws stay those of earlier versions). Sync-free,
        every step scores and draws for every mixing env on the device (kept where an episode ended), from
        a generator on the device seeded once from the pool generator and saved with it; the stacked
        members route rows with fixed shapes (``StackedPolicies(sync_free=True)``). Same distributions,
        other random numbers."""
        self.sync_free = True
        self._step_generator = torch.Generator(device=self.device)
        self._step_generator.manual_seed(int(torch.randint(2**62, (1,), generator=self.generator)))
        if self._stacked:
            self.rebuild()

    # ------------------------------------------------------------------ the Opponents protocol
    def active(self, learners: tuple[str, ...]) -> tuple[str, ...]:
        """Both sides, or the pooled side alone (the live opponent of a pooled chunk is paused)."""
        return learners if self.pooled_side is None else (self.pooled_side,)

    def learner_rows(self, agent: str, num_envs: int) -> slice:
        return self.live_rows[agent]

    def other_rows(self, agent: str, num_envs: int) -> slice:
        return self.frozen_rows[agent]

    def begin_rollout(self) -> None:
        """Per rollout (per-env mixing only): the pfsp weights from the scores so far, and the count of
        env-rollouts each member plays (``mixed_counts``)."""
        if self.pooled_side is not None:
            return
        for s in self.sides:
            if s not in self._assigned:
                continue
            names = self._stacked_names[s]
            if self.weighting == "pfsp":
                self._weights[s] = self._pfsp_weights(s)
                if self.sync_free:
                    self._weights_dev[s] = self._weights[s].to(self.device)
            counts = self.mixed_counts[s]
            for i, c in enumerate(torch.bincount(self._assigned[s], minlength=len(names)).tolist()):
                if c:
                    counts[names[i]] = counts.get(names[i], 0) + int(c)

    def episodes_ended(self, done: Tensor, metrics: Mapping[str, Tensor]) -> None:
        """After every env step: score the games that ended in a mixing block against their members, and draw
        each of those envs a new member for its next episode."""
        if self.pooled_side is not None or (self.sync_free and not metrics):  # (no metrics: no episode ended)
            return
        for s in self.sides:
            idx = self._assigned.get(s)
            if idx is None:
                continue
            rows = self.frozen_rows[s]
            d = done[rows]
            if not self.sync_free and not bool(d.any()):
                continue
            win = metrics.get(WIN_FLAG.format(side=self.opponent[s]))
            if win is None:
                raise ValueError(f"per-env mixing scores the learner's games, but the env reports no {WIN_FLAG.format(side=self.opponent[s])} "
                                 "in info['episode_metrics']; use a two-player env that reports wins and draws")
            draw = metrics.get(DRAW_FLAG)
            score = win[rows].to(torch.float64) + (0.5 * draw[rows].to(torch.float64) if draw is not None else 0.0)
            acc = self._acc[s]
            acc[:, 0].index_add_(0, idx, d.to(torch.float64))
            acc[:, 1].index_add_(0, idx, torch.where(d, score, 0.0))
            idx = torch.where(d, self._draw(s, idx.shape[0], on_device=self.sync_free), idx)
            self._assigned[s] = idx
            self._stacked[s].assign(idx)  # type: ignore[union-attr]

    def _draw(self, s: str, k: int, on_device: bool = False) -> Tensor:
        """``k`` members of ``s``'s stacked pool: uniform, or by the pfsp weights; with ``pool_anchor_prob`` q > 0,
        an anchor (uniform among them) with probability q and a frozen member otherwise.

        Drawn on the CPU pool generator (pfsp by ``torch.multinomial``), or with ``on_device`` (sync-free) on
        the device's step generator (pfsp by inverse-CDF sampling): the same distribution either way."""
        g, dev = (self._step_generator, self.device) if on_device else (self.generator, torch.device("cpu"))
        n = len(self._stacked_names[s])
        f = self._num_frozen.get(s, n)
        q = self.anchor_prob if f < n else 0.0  # a side without anchors draws its frozen members only
        if q > 0 and f == 0:  # no frozen member yet: the anchors alone
            return (f + torch.randint(n - f, (k,), generator=g, device=dev)).to(self.device)
        m = f if q > 0 else n  # the members the weighting draws from
        if self.weighting == "pfsp" and on_device:
            w = self._weights_dev.get(s)
            if w is None or w.shape[0] != n:  # first draw after a rebuild (not a step of the loop's steady state)
                w = self._weights_dev[s] = self._pfsp_weights(s).to(dev)
            cdf = w[:m].cumsum(0)
            u = torch.rand(k, generator=g, device=dev, dtype=cdf.dtype) * cdf[-1]
            idx = torch.searchsorted(cdf, u, right=True).clamp_(max=m - 1)
        elif self.weighting == "pfsp":
            w = self._weights.get(s)
            if w is None or w.shape[0] != n:
                w = self._weights[s] = self._pfsp_weights(s)
            idx = torch.multinomial(w[:m], k, replacement=True, generator=g)
        else:
            idx = torch.randint(m, (k,), generator=g, device=dev)
        if q > 0:
            anchor = torch.rand(k, generator=g, device=dev) < q
            idx = torch.where(anchor, f + torch.randint(n - f, (k,), generator=g, device=dev), idx)
        return idx.to(self.device)

    def _pfsp_weights(self, s: str) -> Tensor:
        """(1 − p_i)^p with p_i = (score_i + 1) / (games_i + 2), the learner's score against member i."""
        names = self._stacked_names[s]
        kept = torch.tensor([self.mixed_scores[s].get(m, [0.0, 0.0]) for m in names], dtype=torch.float64)
        games, score = (kept + self._acc[s].cpu()).unbind(1)
        p = (score + 1.0) / (games + 2.0)
        return (1.0 - p).pow(self.pfsp_power)

    def flush_scores(self) -> None:
        """Move the scores counted as tensors into ``mixed_scores`` and ``chunk_scores`` (one read)."""
        for s, acc in self._acc.items():
            if not bool(acc[:, 0].any()):
                continue
            for name, (g, x) in zip(self._stacked_names[s], acc.tolist()):
                if g:
                    for book in (self.mixed_scores[s], self.chunk_scores[s]):
                        kept = book.setdefault(name, [0.0, 0.0])
                        kept[0] += g
                        kept[1] += x
            acc.zero_()

    def end_chunk_scores(self) -> dict[str, dict[str, list[float]]]:
        """At a chunk end: this chunk's scores (for the chunk log); the run's counts are halved."""
        self.flush_scores()
        out = {s: {m: list(v) for m, v in c.items()} for s, c in self.chunk_scores.items() if c}
        self.chunk_scores = {s: {} for s in self.sides}
        for book in self.mixed_scores.values():
            for v in book.values():
                v[0] *= 0.5
                v[1] *= 0.5
        return out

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
        """Stack each mixed-against side's frozen pool (after a chunk end or a resume): every member by default.

        Each env keeps its member while that member stays in the pool; the others (and every env, the first
        time) draw one. After a resume the checkpoint's assignments are restored instead."""
        self.flush_scores()
        pending, self._pending = self._pending, None
        for s in self.sides:
            k = self.mix[self.opponent[s]]
            if k == 0:
                continue
            pool, anchors = self.pool(s), self.anchors.get(s, [])
            names = [m.name for m in pool] + [name for name, _ in anchors]
            old_names, old_idx = self._stacked_names.get(s, []), self._assigned.pop(s, None)
            self._stacked_names[s], self._num_frozen[s] = names, len(pool)
            policies = [self.frozen_policy(s, m.name) for m in pool] + [ctrl for _, ctrl in anchors]
            # legacy_numerics: baddbmm and F.elu, as the runner's former StackedActors (runs stay bit-identical)
            self._stacked[s] = (StackedPolicies(policies, s, names=names, device=self.device,
                                                obs_dim=self.learners[s].obs_shape[0], one_architecture=True,
                                                legacy_numerics=True, sync_free=self.sync_free)
                                if policies else None)
            if not policies:
                continue
            self._acc[s] = torch.zeros(len(names), 2, dtype=torch.float64, device=self.device)
            self._weights.pop(s, None)
            self._weights_dev.pop(s, None)
            where = {m: i for i, m in enumerate(names)}
            if pending is not None and s in pending:
                if any(m not in where for m in pending[s]) or len(pending[s]) != k:
                    raise CheckpointError(f"the checkpoint's {s} mixing members {sorted(set(pending[s]))} are not the "
                                          f"{k} envs' members of the pool {names}; resume from an unaltered run directory")
                idx = torch.tensor([where[m] for m in pending[s]], dtype=torch.long, device=self.device)
            else:
                kept = (torch.tensor([where.get(old_names[i], -1) for i in old_idx.tolist()], dtype=torch.long, device=self.device)
                        if old_idx is not None else torch.full((k,), -1, dtype=torch.long, device=self.device))
                idx = torch.where(kept >= 0, kept, self._draw(s, k)) if bool((kept < 0).any()) else kept
            self._assigned[s] = idx
            self._stacked[s].assign(idx)  # type: ignore[union-attr]

    def pool(self, side: str, exclude: str | None = None) -> list[Member]:
        """``side``'s frozen pool now (:func:`pool_members` under the recipe's ``pool_size`` /
        ``pool_exclude_latest``; the excluded member is ``exclude``, or the latest one)."""
        pop = self.populations[side]
        if self.pool_exclude_latest and exclude is None and len(pop):
            exclude = pop.members[-1].name
        return pool_members(pop.members, self.pool_size, exclude if self.pool_exclude_latest else None)

    def reset_cache(self) -> None:
        """Forget loaded members (a resume cut the populations back)."""
        self._frozen, self._stacked, self._stacked_names, self._assigned, self._acc, self._weights = {}, {}, {}, {}, {}, {}
        self._num_frozen, self._weights_dev = {}, {}

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        self.flush_scores()
        return {"pool_generator": self.generator.get_state(), "pooled_side": self.pooled_side,
                "pooled_member": self.pooled_member, "mixed_counts": {s: dict(c) for s, c in self.mixed_counts.items()},
                "mixed_members": {s: [self._stacked_names[s][i] for i in idx.tolist()] for s, idx in self._assigned.items()},
                "mixed_scores": {s: {m: list(v) for m, v in c.items()} for s, c in self.mixed_scores.items()},
                "chunk_scores": {s: {m: list(v) for m, v in c.items()} for s, c in self.chunk_scores.items()},
                **({"step_generator": self._step_generator.get_state()} if self._step_generator is not None else {})}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        """A checkpoint's pool state (then :meth:`rebuild` restores the envs' members). A checkpoint written before
        members were kept per episode has none: its envs draw theirs afresh."""
        self.generator.set_state(sd["pool_generator"])
        self.pooled_side, self.pooled_member = sd["pooled_side"], sd["pooled_member"]
        self.mixed_counts = {s: dict(c) for s, c in sd["mixed_counts"].items()}
        self._pending = {s: list(v) for s, v in sd["mixed_members"].items()} if "mixed_members" in sd else None
        self.mixed_scores = {s: {m: list(v) for m, v in sd.get("mixed_scores", {}).get(s, {}).items()} for s in self.sides}
        self.chunk_scores = {s: {m: list(v) for m, v in sd.get("chunk_scores", {}).get(s, {}).items()} for s in self.sides}
        if self._step_generator is not None and "step_generator" in sd:  # (a CPU checkpoint resumed on CUDA: a fresh seed)
            self._step_generator.set_state(sd["step_generator"])


__all__ = ["DRAW_FLAG", "SelfPlayOpponents", "WIN_FLAG", "parse_anchors", "pool_members"]
