"""The runner: the loop over an env and a learner; counters, episode statistics, evaluation,
logging, checkpoints and progress are callbacks on it.

One iteration: schedules -> collect (``Learner.act`` / ``observe`` per env step) ->
``Learner.finish_rollout`` -> ``Learner.update`` (estimator + the recipe's update) -> callbacks.
:class:`Trainer` is the runner over one :class:`~reciperl.learn.learner.Learner` built from a recipe
and an env spec: the object the CLI, the API and sweeps use. Its whole state (learner, RNG streams,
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
from typing import Any, Callable, Iterable

import numpy as np
import torch

import gymnasium as gym

from reciperl.envs.gym_adapter import GymVecEnv
from reciperl.envs.vector import VecEnv
from reciperl.evaluate.evaluation import evaluate_policy
from reciperl.io.checkpoint import load_checkpoint, save_checkpoint
from reciperl.io.rundir import RunLock, checkpoint_path
from reciperl.learn.callbacks import Callback, CallbackList, StepData
from reciperl.learn.interrupts import SignalGuard, TrainingInterrupted
from reciperl.learn.rng import global_rng_state, restore_global_rng_state, seed_everything
from reciperl.learn.learner import Learner, make_distribution  # noqa: F401  (make_distribution: old import path)
from reciperl.learn.monitors import EpisodeStats, MetricLogging, PeriodicCheckpoint, PeriodicEvaluation, Progress
from reciperl.learn.storage import Rollout
from reciperl.nn.encoders import image_block
from reciperl.recipe.config import Recipe, env_options
from reciperl.recipe.overrides import from_dict, to_dict

EnvFactory = Callable[[int], VecEnv]


def env_factory(env: str | Callable[[], gym.Env] | EnvFactory, device: str = "cpu",
                options: dict[str, Any] | None = None) -> EnvFactory:
    """Normalise an env spec (Gymnasium id, gym.Env, gym.Env factory, or ``num_envs -> VecEnv``) to a factory.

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
    if callable(env):
        if getattr(env, "__reciperl_vec__", False) or _takes_num_envs(env):
            return env  # type: ignore[return-value]  # num_envs -> VecEnv (a batched torch env)
        return lambda n: GymVecEnv(env, n, device=device)  # type: ignore[arg-type]
    raise TypeError(f"cannot make an environment from {env!r}")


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


class Runner(SignalGuard):
    """The loop over one vectorised env and one :class:`Learner`, with callbacks at every moment.

    Args:
        env: the training env (the :class:`~reciperl.envs.vector.VecEnv` protocol).
        learner: the learner it feeds (``learner.num_envs == env.num_envs``).
        make_env: ``num_envs -> VecEnv`` for evaluation copies (None: no evaluation).
        callbacks: run after the runner's own (episode statistics, evaluation, logs, checkpoints, progress).
        total_steps: the budget; the schedules' horizon.
        seed: the env reset seed (and the evaluation seed's base).
        run_dir: where checkpoints go; None writes nothing.
        env_id: how logs and errors name the env.
    """

    def __init__(self, env: VecEnv, learner: Learner, *, make_env: EnvFactory | None = None,
                 callbacks: Iterable[Callback] = (), total_steps: int | None = None, seed: int = 0,
                 run_dir: str | Path | None = None, env_id: str = "custom", eval_episodes: int = 10,
                 own_callbacks: Iterable[Callback] = ()) -> None:
        if learner.num_envs != env.num_envs:
            raise ValueError(f"the learner collects from {learner.num_envs} envs but the env has {env.num_envs}")
        self.env, self.learner, self.make_env = env, learner, make_env
        self.seed, self.env_id, self.eval_episodes = seed, env_id, eval_episodes
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.total_steps = total_steps if total_steps is not None else learner.recipe.train.total_steps
        self.episode_stats = EpisodeStats()
        self.own_callbacks: list[Callback] = [self.episode_stats, *own_callbacks]
        self.user_callbacks: list[Callback] = list(callbacks)
        self.callbacks = CallbackList(self.own_callbacks + self.user_callbacks)
        self.obs = env.reset(seed=seed)
        self.global_step = 0
        self.iteration = 0
        self.wall_time = 0.0
        self.last_eval: dict[str, Any] | None = None
        self._snapshot: dict[str, Any] | None = None
        SignalGuard.__init__(self)

    # ------------------------------------------------------------------ shortcuts to the learner
    @property
    def recipe(self) -> Recipe:
        return self.learner.recipe

    @property
    def model(self):  # noqa: ANN201 - the learner's ActorCritic
        return self.learner.model

    @property
    def batch_size(self) -> int:
        return self.learner.batch_size

    @property
    def num_iterations(self) -> int:
        return math.ceil(self.total_steps / self.batch_size)

    @property
    def episodes(self) -> int:
        return self.episode_stats.episodes

    # ------------------------------------------------------------------ one iteration
    @torch.no_grad()
    def collect(self) -> Rollout:
        """Step the env for one rollout through the learner; returns the learner's filled storage."""
        learner, env, cbs, episodes = self.learner, self.env, self.callbacks, self.episode_stats
        cbs.on_rollout_start(self)
        on_step = cbs.has("on_step")  # the event is built only for someone who listens
        obs = self.obs
        for t in range(learner.steps_per_env):
            a = learner.act(obs)
            nobs, rew, term, trunc, info = env.step(a)
            final = info.get("final_obs")
            learner.observe(rew, term, trunc, final)
            if final is not None:  # some episode ended at this step
                episodes.record(info)
            if on_step:
                cbs.on_step(self, StepData(t, obs, a, rew, term, trunc, info))
            obs = nobs
        self.obs = obs
        rollout = learner.finish_rollout(obs)
        self.global_step += self.batch_size
        cbs.on_rollout_end(self, rollout)
        return rollout

    def iterate(self) -> dict[str, float]:
        """One policy iteration (schedules, rollout, update); returns its statistics."""
        t0 = time.perf_counter()
        lr = self.learner.apply_schedules(self.iteration / max(1, self.num_iterations))
        self.collect()
        t1 = time.perf_counter()
        stats = self.learner.update(self.callbacks)
        t2 = time.perf_counter()
        self.iteration += 1
        self.wall_time += t2 - t0
        stats["charts/learning_rate"] = lr
        stats["charts/sps"] = self.batch_size / (t2 - t0)
        stats["time/rollout_s"] = t1 - t0
        stats["time/update_s"] = t2 - t1
        if not self.learner.dist.discrete:
            stats["charts/action_std"] = float(self.model.log_std.detach().exp().mean())
        return stats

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

        On Ctrl-C, SIGTERM, SIGHUP, a raising callback or a divergence, the last completed iteration
        is written to ``checkpoints/last.pt`` (with a run directory) and the exception propagates.
        """
        if total_steps is not None:
            self.total_steps = total_steps
        keep = self.run_dir is not None
        lock = RunLock(self.run_dir).acquire() if keep else None
        if keep:
            self._take_snapshot()
        restore = self._install_signal_handlers()
        done_here = 0
        try:
            self.callbacks.on_training_start(self)
            while self.iteration < self.num_iterations:
                if stop_after_iterations is not None and done_here >= stop_after_iterations:
                    break
                stats = self.iterate()
                done_here += 1
                if keep:
                    self._take_snapshot()  # the iteration is complete: this is what an interruption keeps
                self.callbacks.on_iteration_end(self, stats)
            if keep:
                self.save()
            self.callbacks.on_training_end(self)
        except BaseException as e:
            if keep and self._snapshot is not None:
                path = self._guarded(lambda: save_checkpoint(self._snapshot, checkpoint_path(self.run_dir)))
                if isinstance(e, KeyboardInterrupt):
                    e.run_dir = self.run_dir  # type: ignore[attr-defined]  # the CLI names the run to resume
                self.callbacks.on_checkpoint(self, path)
            raise
        finally:
            restore()
            self._close_own()
            if lock is not None:
                lock.release()
        return {"global_step": self.global_step, "iterations": self.iteration, "wall_time": self.wall_time}

    def _close_own(self) -> None:
        for cb in self.own_callbacks:
            close = getattr(cb, "close", None)
            if close is not None and not isinstance(cb, MetricLogging):
                close()

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The whole training state (checkpoint format 2): recipe, policy spec, learner, runner."""
        from reciperl.policies import policy_spec

        learner = self.learner
        return {
            "recipe": to_dict(self.recipe),
            "env_id": self.env_id,
            "seed": self.seed,
            "policy": policy_spec(learner.observation_space, learner.action_space, learner.image, learner.layout),
            "learner": learner.state_dict(),
            "runner": {
                "rng": global_rng_state(),
                "env": self.env.state_dict(),
                "obs": self.obs.cpu(),
                "counters": {"global_step": self.global_step, "iteration": self.iteration,
                             "total_steps": self.total_steps, "wall_time": self.wall_time},
                "episode_stats": self.episode_stats.state_dict(),
            },
            "version": library_version(),
        }

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.learner.load_state_dict(sd["learner"])
        rs = sd["runner"]
        c = rs["counters"]
        self.global_step, self.iteration = c["global_step"], c["iteration"]
        self.total_steps, self.wall_time = c["total_steps"], c["wall_time"]
        self.episode_stats.load_state_dict(rs["episode_stats"])
        if self.env.load_state_dict(rs["env"]):
            self.obs = rs["obs"].to(self.learner.device)
        else:
            self.obs = self.env.reset(seed=self.seed + self.iteration)
        restore_global_rng_state(rs["rng"])

    def save(self, path: str | Path | None = None) -> Path:
        """Write the current state (``checkpoints/last.pt`` of the run directory by default)."""
        if path is None:
            if self.run_dir is None:
                raise ValueError("no run directory: pass a path to save()")
            path = checkpoint_path(self.run_dir)
        out = self._guarded(lambda: save_checkpoint(self.state_dict(), path))
        self.callbacks.on_checkpoint(self, out)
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
        make_env = recipe_env_factory(env, r)
        vec = make_env(r.rollout.num_envs)
        obs_space = vec.single_observation_space
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"{env_id}: observations of shape {obs_space.shape} need a flat (1-D) Box for the MLP policy")
        image = image_block(vec, r.network.cnn_block) if r.network.encoder == "cnn" else None
        learner = Learner(r, obs_space, vec.single_action_space, r.rollout.num_envs, device=r.train.device,
                          seed=seed, image=image, layout=getattr(vec, "obs_layout", None), name=env_id)
        own: list[Callback] = [PeriodicEvaluation(r.train.eval_every)]
        self.metric_logging = MetricLogging(run_dir) if run_dir is not None else None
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
                        env: str | Callable[..., Any] | None = None, callbacks: Iterable[Callback] = ()) -> "Trainer":
        from reciperl.io.checkpoint import CheckpointError

        sd = load_checkpoint(path)
        try:
            recipe = from_dict(sd["recipe"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"checkpoint {path} holds a recipe this reciperl cannot read ({e})") from None
        trainer = cls(recipe, env or sd["env_id"], seed=sd["seed"], run_dir=run_dir, progress=progress,
                      env_id=sd["env_id"], callbacks=callbacks)
        try:
            trainer.load_state_dict(sd)
        except (KeyError, TypeError, RuntimeError, ValueError) as e:
            raise CheckpointError(f"checkpoint {path} does not match this reciperl's training state ({e})") from None
        return trainer


def env_name(env: Any) -> str:
    """How logs, errors and checkpoints name an env spec: its id, its class name, or ``custom``."""
    if isinstance(env, str):
        return env
    if isinstance(env, gym.Env):
        return env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    return getattr(env, "__name__", "custom")


def library_version() -> str:
    """This reciperl's version (stored in every checkpoint)."""
    from reciperl import __version__

    return __version__
