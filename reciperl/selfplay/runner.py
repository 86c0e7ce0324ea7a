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
has the pooled side live against frozen opponents, one member per env for a whole episode (drawn
when the env's episode ends, uniformly or by ``multiagent.pool_weighting=pfsp``), all frozen members
in one batched forward (their stacked weights, :class:`~reciperl.selfplay.stacked.StackedPolicies`,
re-assigned on the steps where an episode of the block ends). The live
opponent learns from the other envs only (its learner holds ``num_envs − k`` envs). Until the opponent's
population has its first member (the end of chunk 0) those envs' opponent is the live opponent's
deterministic policy (it acts there but does not learn from them). The chunk log counts which members
played: ``mixed_opponents: {frozen side: {member: envs x rollouts}}``, and the learner's score against
them: ``mixed_scores: {frozen side: {member: [games, score]}}``.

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

import numpy as np
import torch

from reciperl.envs.multiagent import COMBAT_ID, make_multiagent_env
from reciperl.envs.state_obs import MultiAgentWithState, uses_state
from reciperl.io.checkpoint import CheckpointError, load_checkpoint, write_atomic
from reciperl.io.rundir import checkpoint_path, write_eval
from reciperl.learn.callbacks import Callback
from reciperl.learn.learner import Learner, fusion_blocker_of
from reciperl.learn.monitors import AgentMetricLogging, PeriodicCheckpoint, Progress
from reciperl.learn.rng import seed_everything
from reciperl.learn.runner import Runner, library_version
from reciperl.recipe.config import Recipe, env_options
from reciperl.recipe.overrides import RecipeError, from_dict, from_saved_dict, to_dict
from reciperl.recipe.side_overrides import check_side_names, side_learner_recipe
from reciperl.selfplay.chunks import CHUNKS_FILE, ChunkSchedule, draw_member, draw_pool_side
from reciperl.selfplay.opponents import DRAW_FLAG, WIN_FLAG, SelfPlayOpponents
from reciperl.selfplay.population import Population

#: the scripted opponent each side is measured against at chunk ends (built-in experts)
SCRIPTED_OPPONENT = {"attacker": "combat-defender", "defender": "combat-attacker"}


def _fuse(mode: str, learners: list[Learner], device: torch.device) -> bool:
    """``multiagent.fuse_learners``: whether the sides roll out and update as one batched computation."""
    if mode == "never":
        return False
    why = fusion_blocker_of(learners)
    if mode == "always" and why is not None:
        raise RecipeError(f"multiagent.fuse_learners=always, but the sides cannot fuse: {why}; "
                          "set multiagent.fuse_learners=auto (fused where they can) or never")
    return why is None and (mode == "always" or device.type == "cuda")


# ---------------------------------------------------------------------- the runner
class SelfPlayRunner(Runner):
    """Both sides of a two-player multi-agent env learning at once: the :class:`~reciperl.learn.runner.Runner`
    over one :class:`~reciperl.learn.learner.Learner` per side, built from a recipe (see the module docstring).

    It adds no loop of its own: the opponents (:class:`~reciperl.selfplay.opponents.SelfPlayOpponents`)
    say who plays which rows, the chunk callback (:class:`~reciperl.selfplay.chunks.ChunkSchedule`)
    ends chunks, and the runner's lifecycle (lock, snapshots, signals, checkpoints, logs, progress)
    is the Runner's.

    Args:
        recipe: a validated recipe with a ``multiagent`` section (presets ``ippo``, ``mappo``, ``s-ippo``).
        env_id: a multi-agent env id (``reciperl/Combat-v0``); the recipe's ``env:`` section gives its options.
        seed: seeds the global RNGs (the networks' initialisation), each learner's generator, the
            pool generator and the env's resets.
        run_dir: where the run writes (see the module docstring); None writes nothing. Under ``torchrun``
            every rank passes the same directory: rank 0 writes it, the others read its populations
            (:mod:`reciperl.learn.distributed`; each rank steps ``rollout.num_envs / world_size`` games).
        progress: a progress bar on a terminal, a line every few seconds elsewhere.
        callbacks: :class:`~reciperl.learn.callbacks.Callback` objects; every moment fires, the
            per-learner ones once per side with ``agent`` set to the side.
    """

    def __init__(self, recipe: Recipe, env_id: str = COMBAT_ID, seed: int = 0, run_dir: str | Path | None = None,
                 progress: bool = False, callbacks: Iterable[Callback] = ()) -> None:
        from reciperl.learn import distributed

        r = recipe
        ma = r.multiagent
        torch.set_num_threads(r.train.torch_threads)
        seed_everything(seed)
        device = torch.device(r.train.device)
        # under torchrun: this rank's share of the envs; rank 0 alone writes run_dir, every rank reads the
        # populations there (a directory all ranks see: one machine, or a shared filesystem across nodes)
        ctx = self.parallel = distributed.context(r.train.device)
        self.population_root = Path(run_dir) if run_dir is not None else None
        if not ctx.is_main:
            run_dir, progress = None, False
        N_all = r.rollout.num_envs
        N_env = ctx.shard(N_all) if ctx.active else N_all
        env: Any = make_multiagent_env(env_id, N_env, device=device, options=env_options(r))
        sides: tuple[str, ...] = tuple(env.possible_agents)
        if len(sides) != 2:
            raise ValueError(f"{env_id} has agents {', '.join(sides)}; self-play needs a two-player env")
        # observations: the side's own, plus the global state as group `state` when a network reads it
        self.use_state = uses_state(r.network.actor_obs, r.network.critic_obs)
        if self.use_state:
            env = MultiAgentWithState(env)
        N, T = N_env, r.rollout.steps_per_env
        streams = np.random.SeedSequence(seed).generate_state(len(sides) + 1)
        pool_generator = torch.Generator()
        pool_generator.manual_seed(int(streams[-1]))
        opponents = SelfPlayOpponents(sides, N, ma, pool_generator, env_id)  # type: ignore[arg-type]
        check_side_names(r, sides, env_id)
        side_recipes = {s: side_learner_recipe(r, s) for s in sides}  # multiagent.side_overrides: one side's learner settings
        for s in sides:
            mb = side_recipes[s].update.minibatches
            if mb > opponents.num_live[s] * T:
                raise ValueError(f"update.minibatches={mb} exceeds the {s}'s batch of "
                                 f"{opponents.num_live[s] * T} samples; lower it")
        learners: dict[str, Learner] = {}
        for i, s in enumerate(sides):  # built in order from the seeded global RNG: distinct initial weights
            g = torch.Generator(device=device)
            g.manual_seed(ctx.rank_seed(int(streams[i])))  # rank 0 (and one process): the stream itself
            layout = env.obs_layouts[s] if self.use_state else dict(getattr(env, "obs_layout", {}) or {})
            learners[s] = Learner(side_recipes[s], env.observation_space(s), env.action_space(s), opponents.num_live[s], device=device,
                                  generator=g, layout=layout, name=f"{env_id} ({s})", parallel=ctx)
        self.sides = sides
        root = self.population_root
        self.populations = {s: Population(root / s / "population" if root is not None else None, s, env_id)
                            for s in sides}
        opponents.bind(learners, self.populations)
        self.chunk_schedule = ChunkSchedule(self, opponents, max(1, math.ceil(ma.chunk_steps / (N_all * T))))
        own: list[Callback] = [self.chunk_schedule]
        self.metric_logging = AgentMetricLogging(run_dir, sides) if run_dir is not None else None
        if self.metric_logging is not None:
            own.append(self.metric_logging)
        own.append(PeriodicCheckpoint(r.train.checkpoint_every))
        if progress:
            own.append(Progress())
        self._eval_envs: dict[str, Any] = {}
        self._recipe = r  # the run's recipe; a side's learner holds its own (side overrides applied)
        super().__init__(env, learners, opponents=opponents, callbacks=callbacks, total_steps=r.train.total_steps,
                         seed=seed, run_dir=run_dir, env_id=env_id, own_callbacks=own)
        self.fuse_learners = _fuse(ma.fuse_learners, list(learners.values()), device)

    def adopt_main_rank_learners(self) -> None:
        """Under torchrun: every rank's learners take rank 0's state (weights, normalisers, optimisers), each
        keeping its own sampling generator; for a phase that ran on each rank's envs alone (the warm start's
        critic pre-fit). One process: nothing to do."""
        if not self.parallel.active:
            return
        for s, lr in self.learners.items():
            sd = self.parallel.broadcast_object(lr.state_dict())
            sd["generator"] = lr.generator.get_state()
            lr.load_state_dict(sd)

    # ------------------------------------------------------------------ views of the parts
    @property
    def recipe(self) -> Recipe:
        """The run's recipe (``multiagent.side_overrides`` included); ``learners[side].recipe`` is the side's own."""
        return self._recipe

    @property
    def pool_generator(self) -> torch.Generator:
        return self.opponents.generator

    def __getattr__(self, name: str) -> Any:
        # the opponent map's and the chunk schedule's state, under the names a self-play run has always had
        if name in ("pooled_side", "pooled_member", "mix", "live_rows", "frozen_rows", "num_live", "mixed_counts"):
            return getattr(self.__dict__["opponents"], name)
        if name in ("chunk", "chunk_iteration", "chunk_start_step", "chunks", "chunk_iters"):
            return getattr(self.__dict__["chunk_schedule"], name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    def side_steps(self) -> dict[str, int]:
        """Env steps each side has learned from (a paused side's do not grow)."""
        return self.agent_steps

    def side_dir(self, side: str) -> Path:
        """The side's sub-run directory ``<run>/<side>``."""
        if self.run_dir is None:
            raise ValueError("this self-play run has no run directory")
        return self.run_dir / side

    def active_sides(self) -> tuple[str, ...]:
        """The sides whose learners collect and learn this chunk (the live opponent of a pooled chunk is paused)."""
        return self.opponents.active(self.sides)

    # ------------------------------------------------------------------ the sides' policies
    def policy_state(self, side: str) -> dict[str, Any]:
        """A policy checkpoint of ``side``'s current policy (what ``reciperl.load`` and populations read)."""
        from reciperl.policies import policy_spec

        lr = self.learners[side]
        return {"recipe": to_dict(lr.recipe), "env_id": self.env_id, "seed": self.seed,
                "policy": policy_spec(lr.observation_space, lr.action_space, None, lr.layout),
                "learner": {"model": lr.model.state_dict()}, "side": side, "step": self.global_step,
                "version": library_version()}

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
            inner = make_multiagent_env(self.env_id, n, device=self.learners[side].device, options=env_options(self.recipe))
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

    def learn(self, total_steps: int | None = None, stop_after_iterations: int | None = None) -> dict[str, Any]:
        """Train to ``total_steps`` env steps (or for ``stop_after_iterations`` more iterations).

        A trailing partial chunk (``total_steps`` not a multiple of the chunk) is not added to the
        populations; every side's latest policy is in ``<run>/<side>/checkpoints/last.pt`` at the end.
        """
        try:
            return super().learn(total_steps, stop_after_iterations)
        finally:
            if self.metric_logging is not None:
                self.metric_logging.close()

    # ------------------------------------------------------------------ checkpoints
    @classmethod
    def from_checkpoint(cls, run_dir: str | Path, progress: bool = False, callbacks: Iterable[Callback] = (),
                        env_id: str | None = None, recipe: Recipe | None = None) -> "SelfPlayRunner":
        """Continue the self-play run in ``run_dir`` from its ``checkpoints/last.pt``, bit for bit on CPU.

        ``recipe`` replaces the saved one (``reciperl resume --set``, every side gets it, except where the
        side's ``multiagent.side_overrides`` set the key: those still win); it may differ
        only in :data:`reciperl.io.history.SELFPLAY_RESUMABLE_KEYS`, else a ValueError names the keys.
        ``env_id`` continues on another multi-agent env id, whose spaces must be the run's.
        """
        from reciperl.io.history import check_resume_recipe, set_resumed_lr

        run_dir = Path(run_dir)
        path = checkpoint_path(run_dir)
        sd = migrate_selfplay_checkpoint(load_checkpoint(path))
        if "agents" not in sd:
            raise CheckpointError(f"checkpoint {path} is not a self-play run's (continue it with `reciperl resume {run_dir}`)")
        try:
            saved = from_saved_dict(sd["recipe"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"checkpoint {path} holds a recipe this reciperl cannot read ({e})") from None
        changed = check_resume_recipe(saved, recipe, "selfplay")
        runner = cls(recipe if recipe is not None else saved, env_id or sd["env_id"], seed=int(sd["seed"]), run_dir=run_dir,
                     progress=progress, callbacks=callbacks)
        from reciperl.envs.registry import check_resume_spaces
        from reciperl.io.checkpoint import one_line

        try:  # the env's spaces must be the checkpoint's (another env, or a crafted spec)
            check_resume_spaces(sd, runner, path, env_id or str(sd["env_id"]))
        except Exception:
            runner.close()
            raise
        try:
            runner.load_state_dict(sd)
        except CheckpointError:
            raise
        except (KeyError, TypeError, RuntimeError, ValueError, AttributeError, IndexError) as e:
            raise CheckpointError(f"checkpoint {path} does not match this reciperl's self-play state ({one_line(e)})") from None
        set_resumed_lr(runner, changed)
        return runner

    def close(self) -> None:
        self.env.close()
        for e in self._eval_envs.values():
            e.close()
        self._eval_envs = {}


def migrate_selfplay_checkpoint(sd: dict[str, Any]) -> dict[str, Any]:
    """A self-play checkpoint of the layout before the one Runner (a ``selfplay`` block) in today's layout."""
    if "selfplay" not in sd:
        return sd
    sp, rs = sd["selfplay"], sd["runner"]
    return {
        "recipe": sd["recipe"], "env_id": sd["env_id"], "seed": sd["seed"],
        "agents": {s: {"policy": sp["policies"][s], "learner": sp["learners"][s]} for s in sp["sides"]},
        "runner": {"rng": rs["rng"], "env": rs["env"], "obs": rs["obs"],
                   "counters": {**rs["counters"], "agent_steps": dict(sp["side_steps"])},
                   "episode_stats": sp["episode_stats"]},
        "callbacks": {"selfplay": {k: sp[k] for k in ("pool_generator", "pooled_side", "pooled_member", "mixed_counts",
                                                      "chunk", "chunk_iteration", "chunk_start_step", "population_sizes",
                                                      "chunks")}},
        "version": sd.get("version", "?"),
    }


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
    if not runner.parallel.is_main:  # under torchrun rank 0 evaluates and writes; the others get its results
        ev = runner.parallel.broadcast_object(None)
        runner.close()
        return SelfPlayResult(runner, None, ev, out["global_step"], out["wall_time"])
    last = runner.chunks[-1] if runner.chunks else None
    for s in runner.sides:
        if last is not None and last["end_step"] == runner.global_step and s in last.get("yardstick", {}) \
                and (eval_episodes is None or eval_episodes == runner.recipe.multiagent.eval_episodes):
            ev[s] = last["yardstick"][s]  # the last chunk end measured these very policies
        elif episodes > 0:
            y = runner.yardstick(s, episodes)
            if y is not None:
                ev[s] = y
    if runner.parallel.active:
        runner.parallel.broadcast_object(ev)
    if runner.run_dir is not None:
        write_eval(runner.run_dir, ev)
        from reciperl.evaluate.plots import plot_curve

        for s in runner.sides:
            d = runner.side_dir(s)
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
    probe = make_multiagent_env(env, 1, options=env_options(r))  # a wrong id or option fails before the run dir exists
    sides = tuple(probe.possible_agents)
    probe.close()
    if r.train.learner == "imitation":
        raise RecipeError(f"{r.name} is an imitation recipe (train.learner=imitation); a self-play run learns from rewards, "
                          "or from experts first with train.learner=warm_start (ippo-engage-warm); imitate one side with "
                          "`reciperl imitate` on its single-agent view (reciperl/CombatAttacker-v0, reciperl/CombatDefender-v0)")
    if r.train.learner == "warm_start":
        from reciperl.selfplay.warm_start import check_warm_start

        check_warm_start(r, env, sides)  # a missing expert fails before the run dir exists
    from reciperl.learn import distributed

    ctx = distributed.context(r.train.device)  # under torchrun: rank 0 creates the run directory, every rank reads it
    run_dir = None
    if runs_dir is not None:
        if ctx.is_main:
            run_dir = create_run_dir(name or default_name(r.name, env, seed), runs_dir)
            save_yaml(r, run_dir / "recipe.yaml")
        if ctx.active:
            run_dir = Path(ctx.broadcast_object(None if run_dir is None else str(run_dir)))
    own_dir = run_dir if ctx.is_main else None
    try:
        imitated = None
        if r.train.learner == "warm_start":  # phase 1 of the warm start: each side imitates its expert (every rank alike)
            from reciperl.selfplay.warm_start import imitate_sides

            try:
                imitated = imitate_sides(r, env, sides, seed, own_dir, progress=progress and ctx.is_main)
            except KeyboardInterrupt as e:  # before self-play began: no self-play checkpoint to resume from
                e.run_dir = None  # type: ignore[attr-defined]  # (the imitation sub-run's is not a self-play run)
                e.restart = own_dir  # type: ignore[attr-defined]
                raise
        runner = SelfPlayRunner(r, env, seed=seed, run_dir=run_dir, progress=progress, callbacks=callbacks)
    except Exception:
        if own_dir is not None:  # refused before anything was learned: leave no empty run behind
            shutil.rmtree(own_dir, ignore_errors=True)
        raise
    if imitated is not None:  # phase 2: the imitated weights, the critics' pre-fit; then self-play trains on
        from reciperl.selfplay.warm_start import warm_start_selfplay

        warm_start_selfplay(runner, imitated)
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
        write_atomic(run_dir / "run.json", json.dumps(run.to_dict(), indent=2, default=str).encode(), what="run metadata")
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


__all__ = ["CHUNKS_FILE", "SCRIPTED_OPPONENT", "SelfPlayResult", "SelfPlayRunner", "draw_member", "draw_pool_side",
           "execute_selfplay_run", "finish_selfplay", "migrate_selfplay_checkpoint", "selfplay"]
