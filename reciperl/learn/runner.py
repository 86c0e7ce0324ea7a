"""The runner: the one loop over an env and its learners; counters, episode statistics, evaluation,
logging, checkpoints and progress are callbacks on it.

One iteration: schedules -> collect (``act`` / ``observe`` per env step, per learner) ->
``finish_rollout`` -> ``update`` (a policy-gradient learner: estimator + the recipe's update; an
imitation learner: the supervised fit) -> callbacks. A single-agent env has one learner; a
multi-agent env (dicts keyed by agent) has a mapping agent -> learner and an :class:`Opponents`
object for the env rows no learner plays (self-play's frozen members, pooled opponents, paused
sides). :class:`Trainer` is the runner over one :class:`~reciperl.learn.learner.Learner` built from
a recipe and an env spec: the object the CLI, the API and sweeps use; self-play and imitation have
builders of the same kind (``reciperl.selfplay.runner.SelfPlayRunner``,
``reciperl.imitation.run.ImitationRun``). Its whole state (learner, RNG streams,
counters, environment state, episode statistics) round-trips through :meth:`Runner.state_dict`, so
a resumed run continues bit for bit on CPU.

Nothing is lost: at the end of every completed iteration the runner keeps an in-memory snapshot of
that state (when it has a run directory). Ctrl-C, SIGTERM and SIGHUP, a callback that raises, and a
NaN/inf divergence all write that snapshot, the last completed iteration, as ``checkpoints/last.pt``;
resuming it to N steps equals an uninterrupted N-step run bit for bit, wherever the signal landed.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import gymnasium as gym
import torch
from torch import Tensor

from reciperl.envs.gym_adapter import GymVecEnv
from reciperl.envs.vector import VecEnv
from reciperl.evaluate.evaluation import evaluate_policy
from reciperl.io.checkpoint import load_checkpoint, save_checkpoint
from reciperl.io.rundir import RunLock, checkpoint_path
from reciperl.learn.callbacks import Callback, CallbackList, StepData, callback_states, load_callback_states
from reciperl.learn import distributed
from reciperl.learn.interrupts import SignalGuard, TrainingInterrupted  # noqa: F401  (TrainingInterrupted: importable from here)
from reciperl.learn.rng import global_rng_state, restore_global_rng_state, seed_everything
from reciperl.learn.learner import Learner, act_fused, make_distribution, update_learners  # noqa: F401  (make_distribution: old import path)
from reciperl.learn.monitors import BestCheckpoint, EpisodeStats, MetricLogging, PeriodicCheckpoint, PeriodicEvaluation, Progress
from reciperl.learn.storage import Rollout
from reciperl.nn.encoders import image_block
from reciperl.recipe.config import Recipe, env_options
from reciperl.recipe.overrides import to_dict

EnvFactory = Callable[[int], VecEnv]


def env_factory(env: str | Callable[[], gym.Env] | EnvFactory, device: str = "cpu",
                options: dict[str, Any] | None = None) -> EnvFactory:
    """Normalise an env spec (Gymnasium id, gym.Env, gym.Env factory, Gymnasium vector env, or
    ``num_envs -> VecEnv``) to a factory.

    A vector env (:mod:`reciperl.envs.vector_adapter`) is the training env once, at its own size
    (``rollout.num_envs`` must equal its ``num_envs``); later calls build evaluation copies.

    ``options`` (a recipe's ``env:`` section) are checked against the id's constructor here, once.
    """
    if isinstance(env, str):
        from reciperl.envs.registry import env_kwargs, make_vec_env

        env_kwargs(env, options)  # fail now, with the option named, not inside a worker
        return lambda n: make_vec_env(env, n, device=device, options=options)
    if options:
        raise ValueError(f"the recipe's env: options ({', '.join('env.' + k for k in options)}) need an env id; "
                         "a factory or instance takes its own arguments")
    if isinstance(env, gym.Env):
        from reciperl.envs.gym_adapter import make_gym_env

        template = make_gym_env(env) if env.spec is None else None  # a pristine copy, before training steps it
        first = [env]  # the instance itself becomes copy 0 of the training envs

        def from_instance(n: int) -> VecEnv:
            inst = first.pop() if first else (make_gym_env(template) if template is not None else gym.make(env.spec))
            return GymVecEnv(inst, n, device=device)

        return from_instance
    from reciperl.envs.gym_adapter import EnvError

    if isinstance(env, gym.vector.VectorEnv):  # its size is fixed: the training env must be rollout.num_envs of it
        from reciperl.envs.vector_adapter import vector_env_factory

        return vector_env_factory(env, device=device)
    if callable(env):
        if getattr(env, "__reciperl_vec__", False) or _takes_num_envs(env):
            return env  # type: ignore[return-value]  # num_envs -> VecEnv (a batched torch env)
        return lambda n: GymVecEnv(env, n, device=device)  # type: ignore[arg-type]
    if all(hasattr(env, a) for a in ("num_envs", "reset", "step")):  # a batched env object: its size is the recipe's
        cls = type(env).__name__
        raise EnvError(f"env= takes a batched env's class or a factory num_envs -> VecEnv, not an instance ({cls} of "
                       f"{env.num_envs}): pass env={cls} or env=lambda n: {cls}(n, ...) (rollout.num_envs sets n)")
    raise EnvError(f"cannot make an environment from {env!r}: env= takes a Gymnasium id ('CartPole-v1'), a gym.Env, "
                   "a factory () -> gym.Env, or a batched env factory num_envs -> VecEnv")


def recipe_env_factory(env: str | Callable[..., Any], recipe: Recipe, device: str | None = None) -> EnvFactory:
    """The env factory a recipe trains and evaluates on: its ``env:`` options, and the env's global
    state appended as the ``state`` group when ``network.actor_obs`` / ``critic_obs`` name it."""
    make = env_factory(env, device=device or recipe.train.device, options=env_options(recipe))
    from reciperl.envs.state_obs import WithState, uses_state

    if uses_state(recipe.network.actor_obs, recipe.network.critic_obs):
        return lambda n: WithState(make(n))
    return make


def _takes_num_envs(fn: Callable[..., Any]) -> bool:
    """A factory with one required positional parameter is ``num_envs -> VecEnv``; ``() -> gym.Env`` has none.

    A class (a batched env class whose constructor takes ``num_envs``) counts too, unless it is a
    ``gym.Env`` subclass, whose instances are single envs.
    """
    import inspect

    if isinstance(fn, type) and issubclass(fn, gym.Env):
        return False
    try:
        params = list(inspect.signature(fn).parameters.values())
    except (TypeError, ValueError):
        return False
    required = [p for p in params if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(required) == 1


#: the key of a single-agent run's one learner (events carry it as ``agent``)
SINGLE_AGENT = "agent"


class Opponents:
    """Who acts where no learner does: the rows of each agent that its learner does not play.

    The default plays nothing: every agent has a learner and that learner plays every env row.
    Self-play supplies its own (frozen population members, S-IPPO's pooled opponent, paused sides;
    :class:`reciperl.selfplay.opponents.SelfPlayOpponents`); :class:`FixedOpponents` plays agents that
    have no learner with fixed policies (a scripted controller, a trained checkpoint). The runner asks,
    per iteration, which learners are :meth:`active` and calls :meth:`begin_rollout` before collecting;
    per step it calls :meth:`act` for the rows in :meth:`other_rows` (all rows of a non-active agent).
    """

    def active(self, learners: tuple[str, ...]) -> tuple[str, ...]:
        """The agents whose learners collect and learn this iteration (the others are played by :meth:`act`)."""
        return learners

    def learner_rows(self, agent: str, num_envs: int) -> slice:
        """The env rows ``agent``'s learner plays and learns from (fixed for a run)."""
        return slice(0, num_envs)

    def other_rows(self, agent: str, num_envs: int) -> slice:
        """The rows of ``agent`` that :meth:`act` plays while its learner is active (empty by default)."""
        return slice(0, 0)

    def begin_rollout(self) -> None:
        """Before each rollout (e.g. a fresh per-env draw of population members)."""

    def act(self, agent: str, obs: Tensor) -> Tensor:
        """Actions of ``agent`` on ``obs`` (its rows that no learner plays)."""
        raise ValueError(f"no learner and no opponent policy plays {agent!r}")

    def episodes_ended(self, done: Tensor, metrics: Mapping[str, Tensor]) -> None:
        """After every env step of a rollout: the rows whose episode ended (``done``, their next observation
        starts a new one) and the env's ``info["episode_metrics"]`` (e.g. to draw a new opponent per episode).
        Called only where a subclass overrides it."""


class FixedOpponents(Opponents):
    """Agents without a learner played everywhere by fixed policies (``{agent: obs -> actions}``)."""

    def __init__(self, policies: Mapping[str, Callable[[Tensor], Tensor]]) -> None:
        self.policies = dict(policies)

    def act(self, agent: str, obs: Tensor) -> Tensor:
        if agent not in self.policies:
            return super().act(agent, obs)
        return self.policies[agent](obs)


class Runner(SignalGuard):
    """The loop over one vectorised env and its learners, with callbacks at every moment.

    A single-agent env (the :class:`~reciperl.envs.vector.VecEnv` protocol) has one learner (pass it
    alone, or as ``{name: learner}``). A multi-agent env
    (:class:`~reciperl.envs.multiagent.MultiAgentVecEnv`: dicts keyed by agent) has a mapping agent ->
    :class:`Learner`, and ``opponents`` (an :class:`Opponents`) plays every row no learner plays. The
    run lifecycle (lock, snapshots, signals, checkpoints, evaluation, resume) is this class's alone.

    Callback moments and agents: ``on_step`` and ``on_rollout_end`` fire once per active learner per
    step / rollout (``step.agent``, ``rollout.agent``: that learner's rows), ``on_optimizer_step`` per
    optimiser step of each learner (``event.agent``, its own minibatch and gradients); the others
    (``on_training_start``, ``on_rollout_start``, ``on_iteration_end``, ``on_evaluation``,
    ``on_checkpoint``, ``on_training_end``) are the run's and fire once. A multi-agent iteration's
    statistics are prefixed ``<agent>/``.

    Args:
        env: the training env.
        learners: a :class:`Learner`, or a mapping agent -> Learner (``learner.num_envs`` equals the
            number of env rows it plays).
        opponents: who plays the rows no learner plays (multi-agent envs only).
        make_env: ``num_envs -> VecEnv`` for evaluation copies (None: no evaluation).
        callbacks: run after the runner's own (episode statistics, evaluation, logs, checkpoints, progress).
        total_steps: the budget (env steps); the schedules' horizon.
        seed: the env reset seed (and the evaluation seed's base).
        run_dir: where checkpoints go; None writes nothing.
        env_id: how logs and errors name the env.
    """

    def __init__(self, env: Any, learners: Learner | Mapping[str, Learner], *, opponents: Opponents | None = None,
                 make_env: EnvFactory | None = None, callbacks: Iterable[Callback] = (), total_steps: int | None = None,
                 seed: int = 0, run_dir: str | Path | None = None, env_id: str = "custom", eval_episodes: int = 10,
                 own_callbacks: Iterable[Callback] = ()) -> None:
        self.multi = hasattr(env, "possible_agents")
        if not isinstance(learners, Mapping):  # one learner (any object with the Learner protocol)
            learners = {SINGLE_AGENT: learners}
        self.learners: dict[str, Learner] = dict(learners)
        if not self.learners:
            raise ValueError("a runner needs at least one learner")
        self.opponents = opponents if opponents is not None else Opponents()
        N = env.num_envs
        if self.multi:
            agents = tuple(env.possible_agents)
            unknown = [a for a in self.learners if a not in agents]
            if unknown:
                raise ValueError(f"learners for {', '.join(unknown)}, which {env_id} does not have; its agents: {', '.join(agents)}")
            self.agents: tuple[str, ...] = agents
        elif len(self.learners) != 1:
            raise ValueError(f"{env_id} is a single-agent env; it takes one learner, not {len(self.learners)}")
        else:
            self.agents = tuple(self.learners)
        self.rows = {a: self.opponents.learner_rows(a, N) for a in self.learners}
        # the active learners' rollout forwards and updates as one batched computation (reciperl.nn.fused);
        # a builder sets it after checking reciperl.learn.learner.fusion_blocker_of (self-play: multiagent.fuse_learners)
        self.fuse_learners = False
        self.other_rows = {a: self.opponents.other_rows(a, N) for a in self.learners}
        for a, lr in self.learners.items():
            lr.agent = a
            n = len(range(*self.rows[a].indices(N)))
            if lr.num_envs != n:
                raise ValueError(f"the {a} learner collects from {lr.num_envs} envs but plays {n} rows of the env's {N}")
        self.env, self.make_env = env, make_env
        self.seed, self.env_id, self.eval_episodes = seed, env_id, eval_episodes
        self.run_dir = Path(run_dir) if run_dir is not None else None
        first = next(iter(self.learners.values()))
        # a data-parallel run (its learner's context, reciperl.learn.distributed); None: one process
        self._dist = getattr(first, "parallel", None)
        self._sync = False  # every rank's own state is gathered into rank 0's checkpoints (set by learn)
        self._rank_states: list[dict[str, Any]] | None = None
        self.total_steps = total_steps if total_steps is not None else first.recipe.train.total_steps
        self.agent_stats = {a: EpisodeStats() for a in self.learners}
        self.agent_steps = {a: 0 for a in self.learners}  # env steps each learner has learned from
        own = list(own_callbacks)
        self.own_callbacks: list[Callback] = own if self.multi else [self.agent_stats[self.agents[0]], *own]
        self.user_callbacks: list[Callback] = list(callbacks)
        self.callbacks = CallbackList(self.own_callbacks + self.user_callbacks)
        # the iteration-end snapshot falls between the two: the runner's own work (statistics, chunk ends,
        # evaluation, the metrics row) belongs to the iteration; a user callback that raises keeps it
        self._own_list, self._user_list = CallbackList(self.own_callbacks), CallbackList(self.user_callbacks)
        self.obs = env.reset(seed=self._env_seed(seed))
        self.global_step = 0
        self.iteration = 0
        self.wall_time = 0.0
        self.last_eval: dict[str, Any] | None = None
        self._snapshot: dict[str, Any] | None = None
        self._outcomes: dict[str, Tensor] = {}
        self._outcome_n = 0
        self.stop_requested = False  # a callback returned False: stop after the current iteration
        self._in_iteration_end = False  # the runner's own on_iteration_end callbacks are running
        SignalGuard.__init__(self)

    def _env_seed(self, seed: int) -> int:
        """The training env's reset seed: ``seed``, offset by the envs of lower ranks in a data-parallel run."""
        return seed if self._dist is None else self._dist.env_seed(seed, self.env.num_envs)

    # ------------------------------------------------------------------ shortcuts to the learner(s)
    @property
    def learner(self) -> Learner:
        """The one learner of a single-agent run (multi-agent runs: ``runner.learners[agent]``)."""
        if len(self.learners) != 1:
            raise AttributeError(f"this run has one learner per agent ({', '.join(self.learners)}); use runner.learners[agent]")
        return next(iter(self.learners.values()))

    @property
    def recipe(self) -> Recipe:
        return next(iter(self.learners.values())).recipe

    @property
    def model(self):  # noqa: ANN201 - the learner's ActorCritic
        return self.learner.model

    @property
    def batch_size(self) -> int:
        """Env steps per iteration (every env row steps once per rollout step), of all ranks together."""
        if not self.multi:
            return self.learner.batch_size * getattr(self.learner, "world_size", 1)
        world = self._dist.world_size if self._dist is not None else 1
        return self.env.num_envs * next(iter(self.learners.values())).steps_per_env * world

    @property
    def num_iterations(self) -> int:
        """Iterations to the budget (a learner that counts in rounds, imitation's, says how many)."""
        if not self.multi:
            return self.learner.planned_iterations(self.total_steps)
        return math.ceil(self.total_steps / self.batch_size)

    @property
    def episode_stats(self) -> EpisodeStats:
        """The single-agent run's episode statistics (multi-agent runs: ``runner.agent_stats[agent]``)."""
        return self.agent_stats[next(iter(self.learners))] if not self.multi else self._no_single("episode_stats")

    @property
    def episodes(self) -> int:
        return sum(e.episodes for e in self.agent_stats.values()) if self.multi else self.episode_stats.episodes

    def _no_single(self, what: str) -> Any:
        raise AttributeError(f"{what}: this run has one learner per agent ({', '.join(self.learners)}); index it by agent")

    # ------------------------------------------------------------------ one iteration
    @torch.no_grad()
    def collect(self, active: tuple[str, ...] | None = None) -> dict[str, Rollout] | Rollout:
        """Step the env for one rollout of every active learner; returns the filled storage (a dict per agent
        for multi-agent envs)."""
        cbs = self.callbacks
        cbs.on_rollout_start(self)
        if not self.multi:
            learner = self.learner
            env, episodes, on_step = self.env, self.episode_stats, cbs.has("on_step")
            reset_seed = learner.begin_rollout()  # a learner that collects whole episodes asks for a fresh reset
            if reset_seed is not None:
                self.obs = env.reset(seed=reset_seed)
            obs, t = self.obs, 0
            episodes.finished.clear()  # the episodes the loggers write per episode: this rollout's
            start, n = self.global_step, env.num_envs
            while not learner.rollout_full:
                a = learner.act(obs)
                nobs, rew, term, trunc, info = env.step(a)
                final = info.get("final_obs")
                learner.observe(rew, term, trunc, final, info)
                if final is not None:  # some episode ended at this step (read once per rollout: no device wait here)
                    episodes.push(info, start + (t + 1) * n)
                if on_step and not cbs.on_step(self, StepData(t, obs, a, rew, term, trunc, info, learner.agent)):
                    self.stop_requested = True  # the iteration completes first
                obs = nobs
                t += 1
            self.obs = obs
            episodes.flush()
            rollout = learner.finish_rollout(obs)
            self.global_step += learner.collected
            cbs.on_rollout_end(self, rollout)
            return rollout
        return self._collect_agents(self.opponents.active(tuple(self.learners)) if active is None else active)

    def _collect_agents(self, active: tuple[str, ...]) -> dict[str, Rollout]:
        """One rollout of a multi-agent env: each active learner on its rows, the opponents on the rest."""
        env, cbs, rows = self.env, self.callbacks, self.rows
        on_step = cbs.has("on_step")
        ends = type(self.opponents).episodes_ended is not Opponents.episodes_ended
        obs = self.obs
        for e in self.agent_stats.values():
            e.finished.clear()  # this rollout's episodes only
        for t in range(self.recipe.rollout.steps_per_env):
            actions = self._actions(obs, active)
            nobs, rew, term, trunc, info = env.step(actions)
            if ends:
                self.opponents.episodes_ended(term | trunc, info.get("episode_metrics", {}))
            final = info.get("final_obs")
            for s in active:
                sl = rows[s]
                self.learners[s].observe(rew[s][sl], term[sl], trunc[sl], None if final is None else final[s][sl])
            if final is not None:
                self._record(info, active, self.global_step + (t + 1) * env.num_envs)
            if on_step:
                for s in active:
                    sl = rows[s]
                    if not cbs.on_step(self, StepData(t, obs[s][sl], actions[s][sl], rew[s][sl], term[sl], trunc[sl], info, s)):
                        self.stop_requested = True  # the iteration completes first
            obs = nobs
        self.obs = obs
        for s in active:
            self.agent_stats[s].flush()
        out = {s: self.learners[s].finish_rollout(obs[s][rows[s]]) for s in active}
        self.global_step += self.batch_size
        for s in active:
            cbs.on_rollout_end(self, out[s])
        return out

    def _actions(self, obs: dict[str, Tensor], active: tuple[str, ...]) -> dict[str, Tensor]:
        out: dict[str, Tensor] = {}
        fused = None
        if self.fuse_learners and len(active) > 1:  # every active learner's actor in one stacked forward
            fused = dict(zip(active, act_fused([self.learners[s] for s in active], [obs[s][self.rows[s]] for s in active])))
        for s in self.agents:
            if s not in active:
                out[s] = self.opponents.act(s, obs[s])
                continue
            live = fused[s] if fused is not None else self.learners[s].act(obs[s][self.rows[s]])
            fr = self.other_rows[s]
            if fr.stop - fr.start == 0:
                out[s] = live
            else:
                frozen = self.opponents.act(s, obs[s][fr])
                out[s] = torch.cat((frozen, live) if fr.start == 0 else (live, frozen))
        return out

    def _record(self, info: dict[str, Any], active: tuple[str, ...], step: int | None = None) -> None:
        """Finished episodes of a multi-agent step: outcome counts over all envs, statistics per active learner.

        Counts stay tensors (a masked sum, not a boolean index) and the statistics are pushed, not read:
        the step loop never waits for the device."""
        done = info["done"]
        metrics = info.get("episode_metrics", {})
        for k, v in metrics.items():
            if k.startswith("outcome/"):
                x = torch.where(done, v, 0).to(torch.float64).sum()
                self._outcomes[k] = self._outcomes[k] + x if k in self._outcomes else x
        self._outcome_n = self._outcome_n + done.sum()
        for s in active:
            sl = self.rows[s]
            self.agent_stats[s].push({"done": done[sl], "episode_return": info["episode_return"][s][sl],
                                        "episode_length": info["episode_length"][sl],
                                        "episode_metrics": {k: v[sl] for k, v in metrics.items()}}, step)

    def iterate(self) -> dict[str, float]:
        """One policy iteration (schedules, rollout, update of every active learner); returns its statistics."""
        if self.multi:
            return self._iterate_agents()
        t0 = time.perf_counter()
        lr = self.learner.apply_schedules(self.iteration / max(1, self.num_iterations))
        self.collect()
        t1 = time.perf_counter()
        stats = self.learner.update(self.callbacks)
        t2 = time.perf_counter()
        self.iteration += 1
        if self._sync:
            self._gather_rank_states()
        self.agent_steps[self.learner.agent] += self.batch_size
        self.wall_time += t2 - t0
        stats["charts/learning_rate"] = lr
        stats["charts/sps"] = self.batch_size / (t2 - t0)
        stats["time/rollout_s"] = t1 - t0
        stats["time/update_s"] = t2 - t1
        if not self.learner.dist.discrete:
            stats["charts/action_std"] = float(self.model.log_std.detach().exp().mean())
        return stats

    def _iterate_agents(self) -> dict[str, float]:
        t0 = time.perf_counter()
        active = self.opponents.active(tuple(self.learners))
        progress = self.iteration / max(1, self.num_iterations)
        lrs = {s: self.learners[s].apply_schedules(progress) for s in active}
        self.opponents.begin_rollout()
        self._outcomes, self._outcome_n = {}, 0
        self.collect(active)
        t1 = time.perf_counter()
        upd = dict(zip(active, update_learners([self.learners[s] for s in active], self.callbacks,
                                              fused=self.fuse_learners and len(active) > 1)))
        t2 = time.perf_counter()
        self.iteration += 1
        if self._sync:
            self._gather_rank_states()
        self.wall_time += t2 - t0
        stats: dict[str, float] = {}
        for s in self.learners:
            if s not in active:
                stats[f"{s}/charts/paused"] = 1.0
                continue
            lr = self.learners[s]
            self.agent_steps[s] += lr.collected  # of every rank
            side = dict(upd[s])
            side["charts/learning_rate"] = lrs[s]
            side["charts/paused"] = 0.0
            side["charts/env_steps"] = float(self.agent_steps[s])
            if not lr.dist.discrete:
                side["charts/action_std"] = float(lr.model.log_std.detach().exp().mean())
            self.agent_stats[s].on_iteration_end(self, side)
            stats.update({f"{s}/{k}": v for k, v in side.items()})
        if self._dist is not None:  # the outcomes of every rank's games
            self._merge_rank_outcomes()
        n = int(self._outcome_n)  # the iteration's one read of the counts
        if n:
            stats["outcome_rate/episodes"] = float(n)
            stats.update({f"outcome_rate/{k[len('outcome/'):]}": float(v) / n for k, v in self._outcomes.items()})
        stats["charts/sps"] = self.batch_size / (t2 - t0)
        stats["time/rollout_s"] = t1 - t0
        stats["time/update_s"] = t2 - t1
        return stats

    def _merge_rank_outcomes(self) -> None:
        """The iteration's outcome counts summed over the ranks (each rank's keys: the outcomes its games reported)."""
        mine = {k: float(v) for k, v in self._outcomes.items()}
        parts = self._dist.all_gather_object((float(self._outcome_n), mine))
        self._outcome_n = sum(n for n, _ in parts)
        merged: dict[str, float] = {}
        for _, counts in parts:
            for k, v in counts.items():
                merged[k] = merged.get(k, 0.0) + v
        self._outcomes = merged  # type: ignore[assignment]

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, episodes: int | None = None, seed: int | None = None) -> dict[str, Any]:
        """Deterministic evaluation on fresh env copies (never touches the training env or RNG streams)."""
        if self.make_env is None:
            raise ValueError("this runner has no make_env: it cannot build evaluation envs")
        episodes = episodes or self.eval_episodes
        seed = self.seed + 1_000_003 if seed is None else seed
        env = self.make_env(min(episodes, 8))
        try:
            ev = evaluate_policy(self.model, env, episodes, seed)
        finally:
            env.close()
        self.last_eval = ev
        self.callbacks.on_evaluation(self, ev)
        return ev

    # ------------------------------------------------------------------ the loop
    def learn(self, total_steps: int | None = None, stop_after_iterations: int | None = None) -> dict[str, Any]:
        """Train until ``total_steps`` (the schedules' horizon) or after ``stop_after_iterations``.

        The state after the runner's own ``on_iteration_end`` callbacks (the iteration's evaluation and
        metrics row included) and before the user's is what an interruption keeps: on Ctrl-C, SIGTERM, SIGHUP, a raising callback
        or a divergence, the last completed iteration is written to ``checkpoints/last.pt`` (with a
        run directory) and the exception propagates.
        """
        if total_steps is not None:
            self.total_steps = total_steps
        keep = self.run_dir is not None
        lock = RunLock(self.run_dir).acquire() if keep else None
        restore = lambda: None  # noqa: E731
        done_here = 0
        self.stop_requested = False
        try:
            if self._dist is not None:  # rank 0 keeps a run directory: its checkpoints hold every rank's own state
                self._sync = self._dist.any(keep)
                if self._sync:
                    self._gather_rank_states()
            if keep:
                self._take_snapshot()
            restore = self._install_signal_handlers()
            self.callbacks.on_training_start(self)
            while self.iteration < self.num_iterations:
                if stop_after_iterations is not None and done_here >= stop_after_iterations:
                    break
                stats = self.iterate()
                done_here += 1
                self._in_iteration_end = True
                try:
                    go = self._own_list.on_iteration_end(self, stats)
                finally:
                    self._in_iteration_end = False
                if keep:
                    self._take_snapshot()  # the iteration is complete, its own callbacks included: what an interruption keeps
                go = self._user_list.on_iteration_end(self, stats) and go
                if self._dist is not None and self._dist.any(not go or self.stop_requested):
                    go = False  # a stop asked for on one rank (rank 0's evaluation, a callback) stops every rank
                if not go or self.stop_requested:  # a callback asked to stop: cleanly, after this iteration
                    self.stop_requested = True
                    break
            if self.iteration >= self.num_iterations:  # the budget is spent (not a stop_after_iterations pause)
                for lr in self.learners.values():
                    lr.end_training()  # e.g. imitation: the best round's weights become the run's policy
            if keep:
                self.save()
            self.callbacks.on_training_end(self)
        except BaseException as e:
            if keep and self._snapshot is not None:
                path = self.guarded(lambda: save_checkpoint(self._snapshot, checkpoint_path(self.run_dir)))
                if isinstance(e, (KeyboardInterrupt, torch.OutOfMemoryError)):
                    e.run_dir = self.run_dir  # type: ignore[attr-defined]  # the CLI names the run to resume
                self.callbacks.on_checkpoint(self, path)
            r = getattr(self, "recipe", None)
            if isinstance(e, torch.OutOfMemoryError) and r is not None:  # the CLI names the batch that did not fit
                e.batch = (r.rollout.num_envs, r.rollout.steps_per_env, r.update.minibatches)  # type: ignore[attr-defined]
            raise
        finally:
            restore()
            self._close_own()
            if lock is not None:
                lock.release()
        return {"global_step": self.global_step, "iterations": self.iteration, "wall_time": self.wall_time,
                "stopped_early": self.stop_requested}

    def _close_own(self) -> None:
        for cb in self.own_callbacks:
            close = getattr(cb, "close", None)
            if close is not None and not isinstance(cb, MetricLogging):
                close()

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The whole training state: recipe, policy spec(s), learner(s), runner, stateful callbacks.

        Single-agent runs keep checkpoint format 2's layout (``policy``, ``learner``); multi-agent runs
        hold ``agents: {agent: {"policy", "learner"}}``. Callbacks with a ``state_key`` store their
        :meth:`~reciperl.learn.callbacks.Callback.state_dict` under ``callbacks``.
        """
        from reciperl.policies import policy_spec

        counters = {"global_step": self.global_step, "iteration": self.iteration,
                    "total_steps": self.total_steps, "wall_time": self.wall_time}
        runner: dict[str, Any] = {"rng": global_rng_state(), "env": self.env.state_dict()}
        sd: dict[str, Any] = {"recipe": to_dict(self.recipe), "env_id": self.env_id, "seed": self.seed}
        if self.multi:
            sd["agents"] = {a: {"policy": policy_spec(lr.observation_space, lr.action_space, lr.image, lr.layout),
                                "learner": lr.state_dict()} for a, lr in self.learners.items()}
            runner["obs"] = {a: o.detach().cpu().clone() for a, o in self.obs.items()}
            runner["counters"] = {**counters, "agent_steps": dict(self.agent_steps)}
            runner["episode_stats"] = {a: e.state_dict() for a, e in self.agent_stats.items()}
        else:
            lr = self.learner
            sd["policy"] = policy_spec(lr.observation_space, lr.action_space, lr.image, lr.layout,
                                       getattr(self.env, "image_observation", None))
            sd["learner"] = lr.state_dict()
            runner["obs"] = self.obs.cpu()
            runner["counters"] = counters
            runner["episode_stats"] = self.episode_stats.state_dict()
        sd["runner"] = runner
        states = callback_states(self.callbacks)
        if states:
            sd["callbacks"] = states
        sd["version"] = library_version()
        sd["world_size"] = self._dist.world_size if self._dist is not None else 1
        if self._dist is not None:
            if self._rank_states is None:
                raise RuntimeError("a data-parallel run's state is written by rank 0 of learn() with a run directory")
            sd["distributed"] = {"ranks": self._rank_states}
        return sd

    # ------------------------------------------------------------------ a data-parallel run's per-rank state
    def _rank_state(self) -> dict[str, Any]:
        """What differs between ranks: the envs and their observations, episode statistics, RNG streams."""
        if self.multi:
            return {"rng": global_rng_state(), "env": self.env.state_dict(),
                    "obs": {a: o.detach().cpu().clone() for a, o in self.obs.items()},
                    "episode_stats": {a: e.state_dict() for a, e in self.agent_stats.items()},
                    "generators": {a: lr.generator.get_state() for a, lr in self.learners.items()},
                    "reward_scalers": {a: lr.reward_scaler.state_dict() if lr.reward_scaler is not None else None
                                       for a, lr in self.learners.items()}}
        lr = self.learner
        return {"rng": global_rng_state(), "env": self.env.state_dict(), "obs": self.obs.cpu(),
                "episode_stats": self.episode_stats.state_dict(), "generator": lr.generator.get_state(),
                "reward_scaler": lr.reward_scaler.state_dict() if lr.reward_scaler is not None else None}

    def _gather_rank_states(self) -> None:
        """Every rank's :meth:`_rank_state` onto rank 0 (a collective: every rank calls it at the same points)."""
        self._rank_states = self._dist.gather_object(self._rank_state())

    def _for_this_rank(self, sd: dict[str, Any]) -> dict[str, Any]:
        """``sd`` with this rank's own parts in place of rank 0's; refuses a checkpoint of another world size."""
        saved, world = int(sd.get("world_size", 1)), self._dist.world_size if self._dist is not None else 1
        if saved != world:
            how = "in one process (without torchrun)" if saved == 1 else f"on {saved} processes (torchrun with nnodes x nproc_per_node = {saved})"
            raise ValueError(f"the checkpoint was written by {saved} process(es) and this run has {world}; resume it {how}")
        if world == 1:
            return sd
        part = sd["distributed"]["ranks"][self._dist.rank]
        if self.multi:
            agents = {a: {**v, "learner": {**v["learner"], "generator": part["generators"][a],
                                           "reward_scaler": part["reward_scalers"][a]}} for a, v in sd["agents"].items()}
            runner = {**sd["runner"], **{k: part[k] for k in ("rng", "env", "obs", "episode_stats")}}
            return {**sd, "agents": agents, "runner": runner}
        learner = {**sd["learner"], "generator": part["generator"], "reward_scaler": part["reward_scaler"]}
        runner = {**sd["runner"], **{k: part[k] for k in ("rng", "env", "obs", "episode_stats")}}
        return {**sd, "learner": learner, "runner": runner}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        sd = self._for_this_rank(sd)
        rs = sd["runner"]
        c = rs["counters"]
        if self.multi:
            agents = sd["agents"]
            if set(agents) != set(self.learners):
                raise ValueError(f"the checkpoint's agents {sorted(agents)} are not this run's {sorted(self.learners)}")
            for a, lr in self.learners.items():
                lr.load_state_dict(agents[a]["learner"])
                self.agent_stats[a].load_state_dict(rs["episode_stats"][a])
            self.agent_steps = {a: int(v) for a, v in c["agent_steps"].items()}
        else:
            self.learner.load_state_dict(sd["learner"])
            self.episode_stats.load_state_dict(rs["episode_stats"])
        self.global_step, self.iteration = c["global_step"], c["iteration"]
        self.total_steps, self.wall_time = c["total_steps"], c["wall_time"]
        if rs.get("env") is not None and self.env.load_state_dict(rs["env"]):
            self.obs = ({a: o.to(self.learners[a].device if a in self.learners else o.device) for a, o in rs["obs"].items()}
                        if self.multi else rs["obs"].to(self.learner.device))
        elif self.multi:
            raise ValueError(f"{self.env_id} cannot restore its state; a multi-agent run resumes only on an env that can")
        else:
            self.obs = self.env.reset(seed=self._env_seed(self.seed + self.iteration))
        restore_global_rng_state(rs["rng"])
        load_callback_states(self.callbacks, sd.get("callbacks", {}))

    def save(self, path: str | Path | None = None) -> Path:
        """Write the current state (``checkpoints/last.pt`` of the run directory by default)."""
        if path is None:
            if self.run_dir is None:
                raise ValueError("no run directory: pass a path to save()")
            path = checkpoint_path(self.run_dir)
        out = self.guarded(lambda: save_checkpoint(self.state_dict(), path))
        self.callbacks.on_checkpoint(self, out)
        if not self._in_iteration_end:
            # inside an iteration's own callbacks a held signal waits for the snapshot that follows them:
            # raised here, the interruption would write the previous iteration's snapshot over this checkpoint
            self._raise_pending()
        return out


class Trainer(Runner):
    """Trains one recipe on one environment: the runner over one learner, built from a recipe and an env spec.

    ``env`` is a Gymnasium id, a ``gym.Env`` instance (no registration needed: copies are deep
    copies), a ``() -> gym.Env`` factory, or a batched torch env: a ``num_envs -> VecEnv`` factory or
    class (one required argument; see the protocol in :mod:`reciperl.envs.vector`).
    ``progress``: a bar on a terminal, a line every few seconds elsewhere. ``callbacks`` run after
    the trainer's own. It seeds the global RNGs and sets the torch thread count from the recipe
    (``train.torch_threads``), as a whole training process should; the learner does neither.

    Under ``torchrun`` (or in a process group the caller initialised) the trainer is one rank of a
    data-parallel run (:mod:`reciperl.learn.distributed`): it steps ``rollout.num_envs / world_size``
    envs, and only rank 0 keeps ``run_dir`` (logs, checkpoints), evaluates and shows progress.
    """

    def __init__(
        self,
        recipe: Recipe,
        env: str | Callable[..., Any],
        seed: int = 0,
        run_dir: str | Path | None = None,
        progress: bool = False,
        env_id: str | None = None,
        callbacks: Iterable[Callback] = (),
    ) -> None:
        r = recipe
        torch.set_num_threads(r.train.torch_threads)
        seed_everything(seed)
        env_id = env_id or env_name(env)
        ctx = distributed.context(r.train.device)
        num_envs = ctx.shard(r.rollout.num_envs) if ctx.active else r.rollout.num_envs
        if not ctx.is_main:  # rank 0 alone writes the run directory, evaluates and reports progress
            run_dir, progress = None, False
        make_env = recipe_env_factory(env, r)
        vec = make_env(num_envs)
        obs_space = vec.single_observation_space
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"{env_id}: observations of shape {obs_space.shape} need a flat (1-D) Box for the MLP policy")
        image = image_block(vec, r.network.cnn_block) if r.network.encoder == "cnn" else None
        learner = Learner(r, obs_space, vec.single_action_space, num_envs, device=r.train.device,
                          seed=ctx.rank_seed(seed), image=image, layout=getattr(vec, "obs_layout", None), name=env_id, parallel=ctx)
        self.best_checkpoint = BestCheckpoint() if ctx.is_main else None  # checkpoints/best.pt (with a run directory)
        own: list[Callback] = [PeriodicEvaluation(r.train.eval_every, best=self.best_checkpoint)] if ctx.is_main else []
        self.metric_logging = MetricLogging(run_dir, r.train.loggers) if run_dir is not None else None
        if self.metric_logging is not None:
            own.append(self.metric_logging)
        own.append(PeriodicCheckpoint(r.train.checkpoint_every))
        if progress:
            own.append(Progress())
        super().__init__(vec, learner, make_env=make_env, callbacks=callbacks, total_steps=r.train.total_steps,
                         seed=seed, run_dir=run_dir, env_id=env_id, eval_episodes=r.train.eval_episodes, own_callbacks=own)

    # the learner's pieces under their old names (tests, benchmarks and scripts use them)
    @property
    def dist(self):  # noqa: ANN201
        return self.learner.dist

    @property
    def state(self):  # noqa: ANN201 - the learner's UpdateState
        return self.learner.state

    @property
    def storage(self) -> Rollout:
        return self.learner.storage

    @property
    def generator(self) -> torch.Generator:
        return self.learner.generator

    @property
    def reward_scaler(self):  # noqa: ANN201
        return self.learner.reward_scaler

    @property
    def logger(self):  # noqa: ANN201 - the run's MetricLogger (None without a run directory or after close)
        return self.metric_logging.logger if self.metric_logging is not None else None

    def close_logger(self) -> None:
        if self.metric_logging is not None:
            self.metric_logging.close()

    @classmethod
    def from_checkpoint(cls, path: str | Path, run_dir: str | Path | None = None, progress: bool = False,
                        env: str | Callable[..., Any] | None = None, callbacks: Iterable[Callback] = (),
                        recipe: Recipe | None = None) -> "Trainer":
        """Rebuild a trainer from a checkpoint, to continue it (bit for bit when ``recipe`` is None).

        ``recipe`` replaces the saved recipe (``reciperl resume --set``); it may differ from it only in
        the keys that steer the optimisation from the next iteration on
        (:data:`reciperl.io.history.RESUMABLE_KEYS`): any other difference would load the saved state
        into a trainer it does not fit, and is refused with a ValueError naming the keys. A changed
        ``lr.lr`` is set on the restored optimiser, whose saved state would otherwise keep the old rate.
        """
        from reciperl.io.checkpoint import CheckpointError
        from reciperl.io.history import check_resume_recipe, set_resumed_lr
        from reciperl.recipe.overrides import from_saved_dict

        sd = load_checkpoint(path)
        try:
            saved = from_saved_dict(sd["recipe"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"checkpoint {path} holds a recipe this reciperl cannot read ({e})") from None
        if env is None:  # the checkpoint's id never imports a module (``module:Env``): the caller must name it
            from reciperl.envs.registry import check_env_id_from_checkpoint

            check_env_id_from_checkpoint(sd.get("env_id"), path)
        changed = check_resume_recipe(saved, recipe)
        trainer = cls(recipe if recipe is not None else saved, env or sd["env_id"], seed=sd["seed"], run_dir=run_dir,
                      progress=progress, env_id=sd["env_id"], callbacks=callbacks)
        from reciperl.envs.registry import check_resume_spaces
        from reciperl.io.checkpoint import one_line

        try:  # the env's spaces must be the checkpoint's (the caller's env, or a crafted spec): one line, not a shape error
            check_resume_spaces(sd, trainer, path, env_name(env) if env is not None else str(sd["env_id"]))
        except Exception:
            trainer.env.close()
            raise
        try:
            trainer.load_state_dict(sd)
        except (KeyError, TypeError, RuntimeError, ValueError, AttributeError, IndexError) as e:
            raise CheckpointError(f"checkpoint {path} does not match this reciperl's training state ({one_line(e)})") from None
        set_resumed_lr(trainer, changed)
        return trainer


def env_name(env: Any) -> str:
    """How logs, errors and checkpoints name an env spec: its id, its class name, or ``custom``."""
    if isinstance(env, str):
        return env
    if isinstance(env, gym.Env):
        return env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    if isinstance(env, gym.vector.VectorEnv):
        from reciperl.envs.vector_adapter import vector_env_id

        return vector_env_id(env)
    return getattr(env, "__name__", "custom")


def library_version() -> str:
    """This reciperl's version (stored in every checkpoint)."""
    from reciperl import __version__

    return __version__
