"""Self-play training of a two-player multi-agent env: IPPO, MAPPO and S-IPPO are recipes, not classes.

:class:`SelfPlayRunner` drives one :class:`~reciperl.learn.learner.Learner` per side of a
:class:`~reciperl.envs.multiagent.MultiAgentVecEnv` (the combat task ``reciperl/Combat-v0`` of chapter
5 of "Autonomous Drone Control: A Reinforcement Learning Approach" (Hansen)): no parameter sharing,
each side's actor and critic on that side's own observation (IPPO, eqs. 15–18 of that chapter;
de Witt et al. 2020, "Is Independent Learning All You Need in the StarCraft Multi-Agent
Challenge?"). One iteration::

    for t in range(steps_per_env):
        actions = {side: learner[side].act(obs[side][live rows]) (+ frozen opponents' actions)}
        obs, rewards, terminated, truncated, info = env.step(actions)
        learner[side].observe(rewards[side][live rows], ..., info["final_obs"][side][live rows])
    learner[side].finish_rollout(obs[side][live rows]); learner[side].update()   # every live side

**MAPPO** (Yu et al. 2022, "The Surprising Effectiveness of PPO in Cooperative Multi-Agent Games")
is the same loop with ``network.actor_obs: [obs]`` and ``network.critic_obs: [state]``: every side's
observation gets the env's global ``state()`` appended as the group ``state`` (and
``info["final_state"]`` appended to ``final_obs``), as :class:`reciperl.envs.state_obs.WithState` does
for single-agent envs, so the actor reads the side's own observation and the critic the global state.
With ``env.observation=state`` (the thesis: everyone observes the 35-value state) MAPPO and IPPO coincide.

**Chunks and populations.** Training runs in chunks of ``multiagent.chunk_steps`` env steps (rounded up
to whole iterations). At every chunk end each side's current policy joins its population,
``<run>/<side>/population`` (:class:`~reciperl.selfplay.population.Population`), as member
``<side>@<env steps of the run>`` (the two sides' members of one chunk share the step, so the
population index is the training stage), and each side plays a deterministic evaluation against the
scripted opponent (``combat-attacker`` / ``combat-defender``) in a separate evaluation env: an absolute
yardstick, logged per chunk (``<side>/eval/win_rate``, ...).

**S-IPPO** (``multiagent.pool_prob`` p > 0, the thesis: p = 0.2 on the defender side): at each chunk
end, with probability p, the pooled side plays the whole next chunk against an opponent drawn uniformly
from the opponent's frozen population (every member so far, the one just added included), acting
deterministically in evaluation mode, instead of against the live opponent. **The live opponent is
paused during such a chunk**: it neither acts nor learns (its learner, normaliser, optimiser and RNG
stream are untouched; its population still gets a member at the chunk end, equal in weights to its
previous one). With ``pool_sides: both`` (beyond the thesis, symmetric) one draw per chunk picks the
defender with probability p and the attacker with probability p (never both; p <= 0.5). The pool
decision and the member draw come from the run's own generator (saved in checkpoints); which opponent
each chunk was played against is logged in ``<run>/chunks.json`` (and ``chunk/pooled`` in the metrics).

**Per-env opponent mixing** (``multiagent.pool_envs_fraction`` f > 0, beyond the thesis; an alternative
to chunk pooling, not combined with it): in every rollout a fixed block of ``round(f · num_envs)`` envs
has the pooled side live against frozen opponents, one member drawn uniformly per env per rollout,
all frozen members in one batched forward (their stacked weights,
:class:`~reciperl.selfplay.stacked.StackedPolicies`, assigned once per rollout). The live
opponent learns from the other envs only (its learner holds ``num_envs − k`` envs). Until the opponent's
population has its first member (the end of chunk 0) those envs' opponent is the live opponent's
deterministic policy (it acts there but does not learn from them). The chunk log counts which members
played: ``mixed_opponents: {frozen side: {member: envs x rollouts}}``.

**Run directory.** ``<run>/recipe.yaml``; ``<run>/metrics.csv`` (one row per iteration, keys
``<side>/charts/...``, ``<side>/losses/...``, ``<side>/eval/...`` (chunk ends), ``outcome_rate/<flag>``
(over the episodes that ended this iteration, all envs), ``chunk/...``, ``charts/sps``); one sub-run
per side ``<run>/<side>/`` with its own ``metrics.csv`` and TensorBoard events (the same keys without
the ``<side>/`` prefix, so TensorBoard overlays the sides), ``curve.png``, ``population/`` and
``checkpoints/last.pt`` (the side's latest policy: ``reciperl.load("<run>/<side>")``);
``<run>/chunks.json`` (the per-chunk log); ``<run>/checkpoints/last.pt`` (both learners, RNG states,
env state, counters, chunk index, pool state, the per-chunk log); ``<run>/eval.json`` at the end.

**Interruptions** work as in :class:`~reciperl.learn.runner.Runner` (it inherits
:class:`~reciperl.learn.interrupts.SignalGuard`): the state after every completed iteration (its chunk
end included) is kept in memory, and Ctrl-C, SIGTERM, SIGHUP, a raising callback or a divergence write
it as ``checkpoints/last.pt``; :meth:`SelfPlayRunner.from_checkpoint` continues bit for bit on CPU
(populations and metrics are cut back to the checkpoint first).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.envs.multiagent import COMBAT_ID, make_multiagent_env
from reciperl.envs.state_obs import OBS_GROUP, STATE_GROUP, uses_state
from reciperl.io.checkpoint import CheckpointError, load_checkpoint, save_checkpoint, write_atomic
from reciperl.io.rundir import RunLock, checkpoint_path
from reciperl.learn.callbacks import Callback, CallbackList, StepData
from reciperl.learn.interrupts import SignalGuard
from reciperl.learn.learner import Learner
from reciperl.learn.monitors import EpisodeStats
from reciperl.learn.rng import global_rng_state, restore_global_rng_state, seed_everything
from reciperl.learn.runner import library_version
from reciperl.recipe.config import Recipe, env_options
from reciperl.recipe.overrides import from_dict, to_dict
from reciperl.selfplay.population import POPULATION_FILE, Member, Population
from reciperl.selfplay.stacked import StackedPolicies

#: the scripted opponent each side is measured against at chunk ends (built-in experts)
SCRIPTED_OPPONENT = {"attacker": "combat-defender", "defender": "combat-attacker"}
CHUNKS_FILE = "chunks.json"
#: the outcome flag of a side's win in ``info["episode_metrics"]`` (the combat task's)
WIN_FLAG = "outcome/{side}_win"
DRAW_FLAG = "outcome/draw"


# ---------------------------------------------------------------------- pool decisions
def draw_pool_side(generator: torch.Generator, prob: float, pool_sides: str, sides: tuple[str, str]) -> str | None:
    """The side that plays the next chunk against a frozen opponent, or None (live against live).

    One uniform draw ``u`` per chunk end (drawn whatever ``prob`` is, so the stream does not depend on
    it). ``pool_sides`` a side: that side when ``u < prob``. ``both``: ``sides[1]`` (the defender) when
    ``u < prob``, ``sides[0]`` when ``prob <= u < 2 prob``: each side with probability ``prob``, never both.
    """
    u = float(torch.rand((), generator=generator, dtype=torch.float64))
    if pool_sides == "both":
        return sides[1] if u < prob else sides[0] if u < 2 * prob else None
    return pool_sides if u < prob else None


def draw_member(generator: torch.Generator, n: int) -> int:
    """A uniform index into a population of ``n`` members."""
    return int(torch.randint(n, (), generator=generator))


# ---------------------------------------------------------------------- the runner
class SelfPlayRunner(SignalGuard):
    """Both sides of a two-player multi-agent env learning at once (see the module docstring).

    Args:
        recipe: a validated recipe with a ``multiagent`` section (presets ``ippo``, ``mappo``, ``s-ippo``).
        env_id: a multi-agent env id (``reciperl/Combat-v0``); the recipe's ``env:`` section gives its options.
        seed: seeds the global RNGs (the networks' initialisation), each learner's generator, the
            pool generator and the env's resets.
        run_dir: where the run writes (see the module docstring); None writes nothing.
        progress: one progress line every few seconds on stderr.
        callbacks: :class:`~reciperl.learn.callbacks.Callback` objects; they get ``on_training_start``,
            ``on_step`` (a :class:`~reciperl.learn.callbacks.StepData` whose fields are dicts per side
            where the env's are), ``on_optimizer_step`` (``event.learner`` is the side's learner),
            ``on_iteration_end`` (the root metrics row), ``on_checkpoint`` and ``on_training_end``.
    """

    def __init__(self, recipe: Recipe, env_id: str = COMBAT_ID, seed: int = 0, run_dir: str | Path | None = None,
                 progress: bool = False, callbacks: Iterable[Callback] = ()) -> None:
        r = self.recipe = recipe
        ma = r.multiagent
        torch.set_num_threads(r.train.torch_threads)
        seed_everything(seed)
        self.seed, self.env_id = seed, env_id
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.device = torch.device(r.train.device)
        env = self.env = make_multiagent_env(env_id, r.rollout.num_envs, device=self.device, options=env_options(r))
        self.sides: tuple[str, str] = tuple(env.possible_agents)  # type: ignore[assignment]
        if len(self.sides) != 2:
            raise ValueError(f"{env_id} has agents {', '.join(self.sides)}; self-play needs a two-player env")
        a, d = self.sides
        self.opponent = {a: d, d: a}
        N, T = r.rollout.num_envs, r.rollout.steps_per_env
        self.num_envs, self.steps_per_env = N, T
        pooled = set(self.sides) if ma.pool_sides == "both" else {ma.pool_sides}
        if not pooled <= set(self.sides):
            raise ValueError(f"multiagent.pool_sides={ma.pool_sides} is not a side of {env_id} (its sides: {', '.join(self.sides)})")
        self.pooled_sides = pooled
        if ma.pool_prob > 0 and ma.pool_envs_fraction > 0:
            raise ValueError("multiagent.pool_prob (S-IPPO: whole chunks against a frozen opponent) and "
                             "multiagent.pool_envs_fraction (per-env mixing) are alternatives; set one of them to 0")
        if ma.pool_sides == "both" and ma.pool_prob > 0.5:
            raise ValueError(f"multiagent.pool_sides=both pools each side with probability multiagent.pool_prob "
                             f"and never both, so pool_prob must be <= 0.5 (got {ma.pool_prob:g})")
        # per-env mixing: block[s] = envs where s is live against frozen opponents (sides[1]'s block first)
        k = {s: (round(ma.pool_envs_fraction * N) if s in pooled else 0) for s in self.sides}
        if ma.pool_envs_fraction > 0 and any(k[s] == 0 for s in pooled):
            raise ValueError(f"multiagent.pool_envs_fraction={ma.pool_envs_fraction:g} of rollout.num_envs={N} is no env; "
                             "raise one of them")
        if k[a] + k[d] > N or any(N - k[s] < 1 for s in self.sides):
            raise ValueError(f"multiagent.pool_envs_fraction={ma.pool_envs_fraction:g} leaves a side no env to learn in "
                             f"(rollout.num_envs={N}); lower it")
        self.mix = k
        self.live_rows = {a: slice(k[d], N), d: slice(0, N - k[a])}  # the opponent's block is where a side is frozen
        self.frozen_rows = {a: slice(0, k[d]), d: slice(N - k[a], N)}
        self.num_live = {s: N - k[self.opponent[s]] for s in self.sides}
        for s in self.sides:
            if r.update.minibatches > self.num_live[s] * T:
                raise ValueError(f"update.minibatches={r.update.minibatches} exceeds the {s}'s batch of "
                                 f"{self.num_live[s] * T} samples; lower it")
        self.chunk_iters = max(1, math.ceil(ma.chunk_steps / (N * T)))
        # observations: the side's own, plus the global state as group `state` when a network reads it
        self.use_state = uses_state(r.network.actor_obs, r.network.critic_obs)
        self.obs_spaces: dict[str, gym.Space] = {}
        self.layouts: dict[str, dict[str, slice]] = {}
        for s in self.sides:
            space = env.observation_space(s)
            layout = dict(getattr(env, "obs_layout", {}) or {})
            if self.use_state:
                D, S = int(space.shape[0]), int(env.state_space.shape[0])
                space = gym.spaces.Box(np.concatenate([np.broadcast_to(space.low, (D,)), np.full(S, -np.inf)]).astype(np.float32),
                                       np.concatenate([np.broadcast_to(space.high, (D,)), np.full(S, np.inf)]).astype(np.float32),
                                       dtype=np.float32)
                layout.update({OBS_GROUP: slice(0, D), STATE_GROUP: slice(D, D + S)})
            self.obs_spaces[s], self.layouts[s] = space, layout
        streams = np.random.SeedSequence(seed).generate_state(len(self.sides) + 1)
        self.learners: dict[str, Learner] = {}
        for i, s in enumerate(self.sides):  # built in order from the seeded global RNG: distinct initial weights
            g = torch.Generator(device=self.device)
            g.manual_seed(int(streams[i]))
            self.learners[s] = Learner(r, self.obs_spaces[s], env.action_space(s), self.num_live[s], device=self.device,
                                       generator=g, layout=self.layouts[s], name=f"{env_id} ({s})")
        self.pool_generator = torch.Generator()
        self.pool_generator.manual_seed(int(streams[-1]))
        self.populations = {s: Population(self._side_dir(s) / "population" if self.run_dir else Path("."), s, env_id)
                            for s in self.sides}
        self.episode_stats = {s: EpisodeStats() for s in self.sides}
        self.callbacks = CallbackList(callbacks)
        self.progress = progress
        # counters and chunk state
        self.global_step = self.iteration = 0
        self.total_steps = r.train.total_steps
        self.wall_time = 0.0
        self.side_steps = {s: 0 for s in self.sides}
        self.chunk = self.chunk_iteration = self.chunk_start_step = 0
        self.pooled_side: str | None = None  # the side playing this chunk against a frozen opponent
        self.pooled_member: str | None = None  # ... and that opponent's member name
        self.chunks: list[dict[str, Any]] = []
        self.mixed_counts: dict[str, dict[str, int]] = {s: {} for s in self.sides}
        self.last_eval: dict[str, dict[str, Any]] = {}
        self._frozen: dict[str, Any] = {}  # member name -> TrainedPolicy (loaded once)
        self._stacked: dict[str, StackedPolicies | None] = {}  # side -> its frozen members stacked (mixing)
        self._mix_members: dict[str, Tensor] = {}
        self._eval_envs: dict[str, Any] = {}
        self._snapshot: dict[str, Any] | None = None
        self._loggers: dict[str, Any] = {}
        self._outcomes: dict[str, Tensor] = {}
        self._outcome_n = 0
        self.obs = self._observe(env.reset(seed=seed))
        SignalGuard.__init__(self)

    # ------------------------------------------------------------------ shapes and views
    @property
    def batch_size(self) -> int:
        """Env steps per iteration (every env steps once per rollout step)."""
        return self.num_envs * self.steps_per_env

    @property
    def num_iterations(self) -> int:
        return math.ceil(self.total_steps / self.batch_size)

    def _side_dir(self, side: str) -> Path:
        return self.run_dir / side  # type: ignore[operator]

    def _observe(self, obs: dict[str, Tensor], final_state: Tensor | None = None) -> dict[str, Tensor]:
        """The sides' observations, with the global state appended when a network reads it."""
        if not self.use_state:
            return dict(obs)
        st = self.env.state() if final_state is None else final_state
        return {s: torch.cat([obs[s], st.to(obs[s].dtype)], -1) for s in self.sides}

    def active_sides(self) -> tuple[str, ...]:
        """The sides whose learners collect and learn this chunk (the live opponent of a pooled chunk is paused)."""
        if self.pooled_side is None:
            return self.sides
        return (self.pooled_side,)

    # ------------------------------------------------------------------ frozen opponents
    def _member(self, side: str, name: str) -> Member:
        for m in self.populations[side].members:
            if m.name == name:
                return m
        raise CheckpointError(f"the {side} population {self.populations[side].directory} has no member {name}")

    def _frozen_policy(self, side: str, name: str) -> Any:
        key = f"{side}:{name}"
        if key not in self._frozen:
            self._frozen[key] = self.populations[side].policy(self._member(side, name), device=str(self.device))
        return self._frozen[key]

    def _rebuild_stacked(self) -> None:
        """Stack each mixed-against side's frozen members (after a chunk end or a resume)."""
        for s in self.sides:
            if self.mix[self.opponent[s]] == 0:
                continue
            pop = self.populations[s]
            # legacy_numerics: baddbmm and F.elu, as the runner's former StackedActors (runs stay bit-identical)
            self._stacked[s] = (StackedPolicies([self._frozen_policy(s, m.name) for m in pop.members], s,
                                                names=pop.names, device=self.device, obs_dim=self.learners[s].obs_shape[0],
                                                one_architecture=True, legacy_numerics=True)
                                if len(pop) else None)

    def _frozen_actions(self, side: str, obs: Tensor) -> Tensor:
        """``side`` played by frozen policies on ``obs`` (its frozen rows, or all rows in a chunk it is paused)."""
        if self.pooled_side is not None:  # a pooled chunk: one frozen member everywhere
            return self._frozen_policy(side, self.pooled_member)(obs)  # type: ignore[arg-type]
        stacked = self._stacked.get(side)
        if stacked is None:  # no member yet: the live policy, deterministic, not learning here
            return self.learners[side].model.act_deterministic(obs)
        return stacked(obs)

    def _assign_mixed(self) -> None:
        """Per rollout: a uniformly drawn frozen member for every env of each mixing block."""
        for s in self.sides:
            k = self.mix[self.opponent[s]]
            st = self._stacked.get(s)
            if k == 0 or st is None:
                continue
            idx = torch.randint(len(st), (k,), generator=self.pool_generator)
            st.assign(idx)
            names = self.populations[s].names
            counts = self.mixed_counts[s]
            for i, c in enumerate(torch.bincount(idx, minlength=len(st)).tolist()):
                if c:
                    counts[names[i]] = counts.get(names[i], 0) + int(c)

    # ------------------------------------------------------------------ one iteration
    def _actions(self, obs: dict[str, Tensor], active: tuple[str, ...]) -> dict[str, Tensor]:
        out: dict[str, Tensor] = {}
        for s in self.sides:
            if s not in active:
                out[s] = self._frozen_actions(s, obs[s])
                continue
            live = self.learners[s].act(obs[s][self.live_rows[s]])
            fr = self.frozen_rows[s]
            if fr.stop - fr.start == 0:
                out[s] = live
            else:
                frozen = self._frozen_actions(s, obs[s][fr])
                out[s] = torch.cat((frozen, live) if fr.start == 0 else (live, frozen))
        return out

    @torch.no_grad()
    def collect(self, active: tuple[str, ...]) -> None:
        """One rollout of every active learner (each on its live rows)."""
        env, cbs = self.env, self.callbacks
        on_step = cbs.has("on_step")
        rows = self.live_rows  # all rows in a pooled chunk (chunk pooling and per-env mixing are exclusive)
        obs = self.obs
        for t in range(self.steps_per_env):
            actions = self._actions(obs, active)
            nobs, rew, term, trunc, info = env.step(actions)
            nobs = self._observe(nobs)
            final = None
            if "final_obs" in info:
                if self.use_state and "final_state" not in info:
                    raise ValueError(f"{self.env_id} reports no info['final_state'] when episodes end; "
                                     "a network on 'state' needs it to bootstrap truncated episodes")
                final = self._observe(info["final_obs"], info.get("final_state"))
            for s in active:
                sl = rows[s]
                self.learners[s].observe(rew[s][sl], term[sl], trunc[sl], None if final is None else final[s][sl])
            if final is not None:
                self._record(info, active, rows)
            if on_step:
                cbs.on_step(self, StepData(t, obs, actions, rew, term, trunc, info))  # type: ignore[arg-type]
            obs = nobs
        self.obs = obs
        for s in active:
            self.learners[s].finish_rollout(obs[s][rows[s]])

    def _record(self, info: dict[str, Any], active: tuple[str, ...], rows: dict[str, slice]) -> None:
        done = info["done"]
        metrics = info.get("episode_metrics", {})
        for k, v in metrics.items():
            if k.startswith("outcome/"):
                x = v[done].to(torch.float64).sum()
                self._outcomes[k] = self._outcomes[k] + x if k in self._outcomes else x
        self._outcome_n += int(done.sum())
        for s in active:
            sl = rows[s]
            self.episode_stats[s].record({"done": done[sl], "episode_return": info["episode_return"][s][sl],
                                          "episode_length": info["episode_length"][sl],
                                          "episode_metrics": {k: v[sl] for k, v in metrics.items()}})

    def iterate(self) -> dict[str, float]:
        """One iteration (schedules, rollout, updates; the chunk end when it is due); returns the root metrics row."""
        t0 = time.perf_counter()
        active = self.active_sides()
        progress = self.iteration / max(1, self.num_iterations)
        lrs = {s: self.learners[s].apply_schedules(progress) for s in active}
        if self.pooled_side is None:
            self._assign_mixed()
        self._outcomes, self._outcome_n = {}, 0
        self.collect(active)
        t1 = time.perf_counter()
        upd = {s: self.learners[s].update(self.callbacks) for s in active}
        t2 = time.perf_counter()
        self.iteration += 1
        self.chunk_iteration += 1
        self.global_step += self.batch_size
        self.wall_time += t2 - t0
        stats: dict[str, float] = {}
        for s in self.sides:
            if s not in active:
                stats[f"{s}/charts/paused"] = 1.0
                continue
            lr = self.learners[s]
            n = self.num_live[s] * self.steps_per_env
            self.side_steps[s] += n
            side = dict(upd[s])
            side["charts/learning_rate"] = lrs[s]
            side["charts/paused"] = 0.0
            side["charts/env_steps"] = float(self.side_steps[s])
            if not lr.dist.discrete:
                side["charts/action_std"] = float(lr.model.log_std.detach().exp().mean())
            self.episode_stats[s].on_iteration_end(self, side)  # type: ignore[arg-type]
            stats.update({f"{s}/{k}": v for k, v in side.items()})
        if self._outcome_n:
            stats["outcome_rate/episodes"] = float(self._outcome_n)
            stats.update({f"outcome_rate/{k[len('outcome/'):]}": float(v) / self._outcome_n for k, v in self._outcomes.items()})
        stats["chunk/index"] = float(self.chunk)
        stats["chunk/pooled"] = float(self.pooled_side is not None)
        stats["charts/sps"] = self.batch_size / (t2 - t0)
        stats["time/rollout_s"] = t1 - t0
        stats["time/update_s"] = t2 - t1
        if self.chunk_iteration >= self.chunk_iters:
            self._end_chunk(stats)
        return stats

    # ------------------------------------------------------------------ chunks
    def policy_state(self, side: str) -> dict[str, Any]:
        """A policy checkpoint of ``side``'s current policy (what ``reciperl.load`` and populations read)."""
        from reciperl.policies import policy_spec

        lr = self.learners[side]
        return {"recipe": to_dict(self.recipe), "env_id": self.env_id, "seed": self.seed,
                "policy": policy_spec(lr.observation_space, lr.action_space, None, lr.layout),
                "learner": {"model": lr.model.state_dict()}, "side": side, "step": self.global_step,
                "version": library_version()}

    def _end_chunk(self, stats: dict[str, float]) -> None:
        entry: dict[str, Any] = {
            "chunk": self.chunk, "start_step": self.chunk_start_step, "end_step": self.global_step,
            "iterations": self.chunk_iteration, "pooled_side": self.pooled_side, "opponent": self.pooled_member,
            "paused": self.opponent[self.pooled_side] if self.pooled_side is not None else None, "members": {},
        }
        if any(self.mix.values()):
            entry["mixed_opponents"] = {s: dict(c) for s, c in self.mixed_counts.items() if c}
        if self.run_dir is not None:
            for s in self.sides:
                entry["members"][s] = self.populations[s].add_checkpoint(self.policy_state(s), self.global_step).name
                save_checkpoint(self.policy_state(s), checkpoint_path(self._side_dir(s)))
        if self.recipe.multiagent.eval_episodes > 0:
            entry["yardstick"] = {}
            for s in self.sides:
                ev = self.yardstick(s)
                if ev is None:
                    continue
                entry["yardstick"][s] = ev
                stats.update({f"{s}/eval/{k}": v for k, v in ev.items()})
        self.chunks.append(entry)
        self._write_chunks()
        # the next chunk
        self.chunk += 1
        self.chunk_iteration = 0
        self.chunk_start_step = self.global_step
        self.mixed_counts = {s: {} for s in self.sides}
        ma = self.recipe.multiagent
        side = draw_pool_side(self.pool_generator, ma.pool_prob, ma.pool_sides, self.sides)
        self.pooled_side = self.pooled_member = None
        if side is not None and self.run_dir is not None:
            pop = self.populations[self.opponent[side]]
            self.pooled_side, self.pooled_member = side, pop.members[draw_member(self.pool_generator, len(pop))].name
        self._rebuild_stacked()

    def _write_chunks(self) -> None:
        if self.run_dir is not None:
            write_atomic(self.run_dir / CHUNKS_FILE, json.dumps(self.chunks, indent=1, default=float).encode(), what="chunk log")

    # ------------------------------------------------------------------ the yardstick
    def yardstick(self, side: str, episodes: int | None = None) -> dict[str, float] | None:
        """``side``'s deterministic policy against the scripted opponent in a separate evaluation env.

        The same start states every time (a fixed seed), so chunks compare on common episodes; the
        training env, the learners and every RNG stream are untouched. None when the env has no
        scripted opponent for ``side``.
        """
        from reciperl.envs.multiagent import FixedOpponentEnv
        from reciperl.envs.state_obs import WithState
        from reciperl.evaluate.evaluation import evaluate_policy
        from reciperl.experts import builtin_expert

        episodes = episodes or self.recipe.multiagent.eval_episodes
        if side not in SCRIPTED_OPPONENT or episodes <= 0:
            return None
        n = min(episodes, 64)
        key = f"{side}:{n}"
        if key not in self._eval_envs:
            inner = make_multiagent_env(self.env_id, n, device=self.device, options=env_options(self.recipe))
            env: Any = FixedOpponentEnv(inner, side, builtin_expert(SCRIPTED_OPPONENT[side]))
            self._eval_envs[key] = WithState(env) if self.use_state else env
        ev = evaluate_policy(self.learners[side].model, self._eval_envs[key], episodes, self.seed + 1_000_003)
        m = ev["metrics"]
        out = {"mean_return": ev["mean_return"], "std_return": ev["std_return"], "episodes": float(ev["episodes"])}
        win = m.get(WIN_FLAG.format(side=side))
        if win is not None:
            draw = m.get(DRAW_FLAG, 0.0)
            out.update({"win_rate": win, "draw_rate": draw, "loss_rate": 1.0 - win - draw})
        out.update({k: v for k, v in m.items() if k.startswith("outcome/")})
        return out

    # ------------------------------------------------------------------ the loop
    def learn(self, total_steps: int | None = None, stop_after_iterations: int | None = None) -> dict[str, Any]:
        """Train to ``total_steps`` env steps (or for ``stop_after_iterations`` more iterations).

        A trailing partial chunk (``total_steps`` not a multiple of the chunk) is not added to the
        populations; every side's latest policy is in ``<run>/<side>/checkpoints/last.pt`` at the end.
        """
        if total_steps is not None:
            self.total_steps = total_steps
        keep = self.run_dir is not None
        lock = RunLock(self.run_dir).acquire() if keep else None
        restore = lambda: None  # noqa: E731
        try:
            if keep:
                self._open_loggers()
                self._take_snapshot()
            restore = self._install_signal_handlers()
            self.callbacks.on_training_start(self)  # type: ignore[arg-type]
            done_here, last_line = 0, time.perf_counter()
            every = self.recipe.train.checkpoint_every
            while self.iteration < self.num_iterations:
                if stop_after_iterations is not None and done_here >= stop_after_iterations:
                    break
                stats = self.iterate()
                done_here += 1
                self._log(stats)
                if keep:
                    self._take_snapshot()  # the iteration (and its chunk end) is complete: what an interruption keeps
                self.callbacks.on_iteration_end(self, stats)  # type: ignore[arg-type]
                if keep and every and self.iteration % every == 0:
                    self.save()
                if self.progress and (time.perf_counter() - last_line >= 5.0 or self.iteration == self.num_iterations):
                    last_line = time.perf_counter()
                    self._progress_line(stats)
            if keep:
                self.save()
                for s in self.sides:
                    save_checkpoint(self.policy_state(s), checkpoint_path(self._side_dir(s)))
            self.callbacks.on_training_end(self)  # type: ignore[arg-type]
        except BaseException as e:
            if keep and self._snapshot is not None:
                path = self._guarded(lambda: save_checkpoint(self._snapshot, checkpoint_path(self.run_dir)))
                if isinstance(e, KeyboardInterrupt):
                    e.run_dir = self.run_dir  # type: ignore[attr-defined]
                self.callbacks.on_checkpoint(self, path)  # type: ignore[arg-type]
            raise
        finally:
            restore()
            self._close_loggers()
            if lock is not None:
                lock.release()
        return {"global_step": self.global_step, "iterations": self.iteration, "wall_time": self.wall_time}

    def _progress_line(self, stats: dict[str, float]) -> None:
        import sys

        total = self.num_iterations * self.batch_size
        rets = " | ".join(f"{s} {stats[f'{s}/charts/episodic_return']:.1f}" for s in self.sides
                          if f"{s}/charts/episodic_return" in stats)
        pooled = f" | vs {self.pooled_member}" if self.pooled_side is not None else ""
        print(f"[selfplay {self.env_id}] step {self.global_step:,}/{total:,} ({100 * self.global_step / max(1, total):.0f}%)"
              f" | {stats['charts/sps']:,.0f} SPS | chunk {self.chunk} | return {rets or '-'}{pooled}",
              file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ metrics
    def _open_loggers(self) -> None:
        from reciperl.io.logging import MetricLogger

        if self._loggers:
            return
        self._loggers[""] = MetricLogger(self.run_dir, tensorboard=False)  # type: ignore[arg-type]
        for s in self.sides:
            self._side_dir(s).mkdir(parents=True, exist_ok=True)
            self._loggers[s] = MetricLogger(self._side_dir(s))
        for lg in self._loggers.values():
            lg.truncate_after(self.global_step)  # a resumed run repeats nothing it logged

    def _log(self, stats: dict[str, float]) -> None:
        if not self._loggers:
            return
        self._loggers[""].log(self.global_step, stats)
        shared = {k: v for k, v in stats.items() if not any(k.startswith(f"{s}/") for s in self.sides)}
        for s in self.sides:
            p = f"{s}/"
            self._loggers[s].log(self.global_step, {**{k[len(p):]: v for k, v in stats.items() if k.startswith(p)}, **shared})

    def _close_loggers(self) -> None:
        for lg in self._loggers.values():
            lg.close()
        self._loggers = {}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The whole training state: recipe, both learners, pool state, chunk log, RNG streams, env, counters."""
        from reciperl.policies import policy_spec

        return {
            "recipe": to_dict(self.recipe),
            "env_id": self.env_id,
            "seed": self.seed,
            "selfplay": {
                "sides": list(self.sides),
                "learners": {s: lr.state_dict() for s, lr in self.learners.items()},
                "policies": {s: policy_spec(lr.observation_space, lr.action_space, None, lr.layout) for s, lr in self.learners.items()},
                "pool_generator": self.pool_generator.get_state(),
                "chunk": self.chunk, "chunk_iteration": self.chunk_iteration, "chunk_start_step": self.chunk_start_step,
                "pooled_side": self.pooled_side, "pooled_member": self.pooled_member,
                "population_sizes": {s: len(p) for s, p in self.populations.items()},
                "side_steps": dict(self.side_steps),
                "mixed_counts": {s: dict(c) for s, c in self.mixed_counts.items()},
                "chunks": json.loads(json.dumps(self.chunks, default=float)),
                "episode_stats": {s: e.state_dict() for s, e in self.episode_stats.items()},
            },
            "runner": {
                "rng": global_rng_state(),
                "env": self.env.state_dict(),
                "obs": {s: o.detach().cpu().clone() for s, o in self.obs.items()},
                "counters": {"global_step": self.global_step, "iteration": self.iteration,
                             "total_steps": self.total_steps, "wall_time": self.wall_time},
            },
            "version": library_version(),
        }

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        sp, rs = sd["selfplay"], sd["runner"]
        if tuple(sp["sides"]) != self.sides:
            raise ValueError(f"the checkpoint's sides {sp['sides']} are not this env's {list(self.sides)}")
        for s, lr in self.learners.items():
            lr.load_state_dict(sp["learners"][s])
        self.pool_generator.set_state(sp["pool_generator"])
        self.chunk, self.chunk_iteration, self.chunk_start_step = sp["chunk"], sp["chunk_iteration"], sp["chunk_start_step"]
        self.pooled_side, self.pooled_member = sp["pooled_side"], sp["pooled_member"]
        self.side_steps = dict(sp["side_steps"])
        self.mixed_counts = {s: dict(c) for s, c in sp["mixed_counts"].items()}
        self.chunks = list(sp["chunks"])
        for s, e in self.episode_stats.items():
            e.load_state_dict(sp["episode_stats"][s])
        c = rs["counters"]
        self.global_step, self.iteration = c["global_step"], c["iteration"]
        self.total_steps, self.wall_time = c["total_steps"], c["wall_time"]
        if not self.env.load_state_dict(rs["env"]):
            raise ValueError(f"{self.env_id} cannot restore its state; a self-play run resumes only on an env that can")
        self.obs = {s: o.to(self.device) for s, o in rs["obs"].items()}
        restore_global_rng_state(rs["rng"])
        if self.run_dir is not None:
            for s in self.sides:  # members written after the checkpoint (a kill during a chunk end) are dropped
                self.populations[s] = _open_population(self._side_dir(s) / "population", s, self.env_id,
                                                       int(sp["population_sizes"][s]))
            self._write_chunks()
        self._frozen, self._stacked = {}, {}
        self._rebuild_stacked()

    def save(self, path: str | Path | None = None) -> Path:
        """Write the current state (``checkpoints/last.pt`` of the run directory by default)."""
        if path is None:
            if self.run_dir is None:
                raise ValueError("no run directory: pass a path to save()")
            path = checkpoint_path(self.run_dir)
        out = self._guarded(lambda: save_checkpoint(self.state_dict(), path))
        self.callbacks.on_checkpoint(self, out)  # type: ignore[arg-type]
        self._raise_pending()
        return out

    @classmethod
    def from_checkpoint(cls, run_dir: str | Path, progress: bool = False, callbacks: Iterable[Callback] = (),
                        env_id: str | None = None) -> "SelfPlayRunner":
        """Continue the self-play run in ``run_dir`` from its ``checkpoints/last.pt``, bit for bit on CPU."""
        run_dir = Path(run_dir)
        path = checkpoint_path(run_dir)
        sd = load_checkpoint(path)
        if "selfplay" not in sd:
            raise CheckpointError(f"checkpoint {path} is not a self-play run's (continue it with `reciperl resume {run_dir}`)")
        try:
            recipe = from_dict(sd["recipe"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"checkpoint {path} holds a recipe this reciperl cannot read ({e})") from None
        runner = cls(recipe, env_id or sd["env_id"], seed=int(sd["seed"]), run_dir=run_dir, progress=progress, callbacks=callbacks)
        try:
            runner.load_state_dict(sd)
        except CheckpointError:
            raise
        except (KeyError, TypeError, RuntimeError, ValueError) as e:
            raise CheckpointError(f"checkpoint {path} does not match this reciperl's self-play state ({e})") from None
        return runner

    def close(self) -> None:
        self.env.close()
        for e in self._eval_envs.values():
            e.close()
        self._eval_envs = {}


def _open_population(directory: Path, side: str, env_id: str, keep: int) -> Population:
    """The side's population as the checkpoint knew it: its first ``keep`` members."""
    if not (directory / POPULATION_FILE).exists():
        if keep:
            raise CheckpointError(f"the {side} population {directory} is missing; the checkpoint records {keep} members")
        return Population(directory, side, env_id)
    pop = Population.load(directory)
    pop.check(side, env_id)
    if len(pop) < keep:
        raise CheckpointError(f"the {side} population {directory} has {len(pop)} members; the checkpoint records {keep}")
    if len(pop) > keep:
        pop.members = pop.members[:keep]
        if keep:
            pop.save()
        else:
            (directory / POPULATION_FILE).unlink()
    return pop


# ---------------------------------------------------------------------- one whole run
@dataclass
class SelfPlayResult:
    """What a finished self-play run hands back."""

    runner: SelfPlayRunner
    run_dir: Path | None
    eval: dict[str, dict[str, float]]  # side -> its final yardstick against the scripted opponent
    steps: int
    wall_time: float

    @property
    def sps(self) -> float:
        return self.steps / self.wall_time if self.wall_time > 0 else float("nan")


def finish_selfplay(runner: SelfPlayRunner, eval_episodes: int | None = None, steps: int | None = None) -> SelfPlayResult:
    """Run (or continue) training to its budget, evaluate both sides against the scripted opponents,
    write ``eval.json`` and each side's ``curve.png``."""
    out = runner.learn(steps)
    episodes = runner.recipe.multiagent.eval_episodes if eval_episodes is None else eval_episodes
    ev: dict[str, dict[str, float]] = {}
    last = runner.chunks[-1] if runner.chunks else None
    for s in runner.sides:
        if last is not None and last["end_step"] == runner.global_step and s in last.get("yardstick", {}) \
                and (eval_episodes is None or eval_episodes == runner.recipe.multiagent.eval_episodes):
            ev[s] = last["yardstick"][s]  # the last chunk end measured these very policies
        elif episodes > 0:
            y = runner.yardstick(s, episodes)
            if y is not None:
                ev[s] = y
    if runner.run_dir is not None:
        (runner.run_dir / "eval.json").write_text(json.dumps(ev, indent=2))
        from reciperl.evaluate.plots import plot_curve

        for s in runner.sides:
            d = runner._side_dir(s)
            plot_curve(d / "metrics.csv", d / "curve.png", title=f"{runner.recipe.name} on {runner.env_id}: {s}")
    runner.close()
    return SelfPlayResult(runner, runner.run_dir, ev, out["global_step"], out["wall_time"])


def selfplay(recipe: str | Recipe = "ippo", env: str = COMBAT_ID, steps: int | None = None, seed: int = 0,
             name: str | None = None, overrides: dict[str, Any] | list[str] | None = None,
             runs_dir: str | Path | None = "runs", progress: bool = False, eval_episodes: int | None = None,
             callbacks: Iterable[Callback] = ()) -> SelfPlayResult:
    """Train both sides of ``env`` with ``recipe`` (a preset: ``ippo``, ``mappo``, ``s-ippo``, or a YAML file).

    Writes ``<runs_dir>/<name>/`` (``runs_dir=None`` writes nothing: no populations, so no pooled chunks).
    """
    from reciperl.io.rundir import create_run_dir, default_name
    from reciperl.recipe.overrides import apply_overrides, save_yaml
    from reciperl.recipe.registry import load_recipe

    r = load_recipe(recipe, overrides)
    if steps is not None:
        r = apply_overrides(r, {"train.total_steps": steps})
    make_multiagent_env(env, 1, options=env_options(r)).close()  # a wrong id or option fails before the run dir exists
    run_dir = None
    if runs_dir is not None:
        run_dir = create_run_dir(name or default_name(r.name, env, seed), runs_dir)
        save_yaml(r, run_dir / "recipe.yaml")
    try:
        runner = SelfPlayRunner(r, env, seed=seed, run_dir=run_dir, progress=progress, callbacks=callbacks)
    except Exception:
        if run_dir is not None:  # refused before anything was learned: leave no empty run behind
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    return finish_selfplay(runner, eval_episodes)


def execute_selfplay_run(run: Any, recipe: dict[str, Any], runs_root: Path, callbacks: Iterable[Callback] = ()) -> dict[str, Any]:
    """A sweep run (``reciperl.experiments``) on a multi-agent env: train (or resume) and report.

    The score is the defender's final deterministic return against the scripted attacker (the
    yardstick; the second side of other envs); the curve summarises ``<side>/charts/episodic_return``.
    """
    from reciperl.experiments.backends import curve_summary
    from reciperl.io.rundir import create_run_dir
    from reciperl.recipe.overrides import save_yaml

    t0 = time.perf_counter()
    run_dir = Path(runs_root) / run.run_id
    runner = None
    resumed_from = 0
    if checkpoint_path(run_dir).exists():
        try:
            runner = SelfPlayRunner.from_checkpoint(run_dir, callbacks=callbacks, env_id=run.env)
            resumed_from = runner.global_step
        except CheckpointError:
            runner = None  # unreadable: start over (the run is deterministic)
    if runner is None:
        if run_dir.exists():
            shutil.rmtree(run_dir)
        r = from_dict(recipe)
        run_dir = create_run_dir(run.run_id, runs_root)
        save_yaml(r, run_dir / "recipe.yaml")
        (run_dir / "run.json").write_text(json.dumps(run.to_dict(), indent=2, default=str))
        runner = SelfPlayRunner(r, run.env, seed=run.seed, run_dir=run_dir, callbacks=callbacks)
    score_side = runner.sides[-1]
    res = finish_selfplay(runner, run.eval_episodes)
    ev = res.eval.get(score_side, {})
    return {
        "run_id": run.run_id,
        "status": "done",
        "score_mean": float(ev.get("mean_return", float("nan"))),
        "score_std": float(ev.get("std_return", float("nan"))),
        "score_episodes": int(ev.get("episodes", 0)),
        "curve": curve_summary(run_dir / "metrics.csv", key=f"{score_side}/charts/episodic_return"),
        "wall_time": time.perf_counter() - t0,
        "train_time": res.wall_time,
        "steps": res.steps,
        "run_dir": str(run_dir),
        "resumed_from": resumed_from,
        "eval": res.eval,
    }


__all__ = ["SCRIPTED_OPPONENT", "SelfPlayResult", "SelfPlayRunner", "draw_member", "draw_pool_side",
           "execute_selfplay_run", "finish_selfplay", "selfplay"]
