"""The runner: collect -> truncation -> estimate -> update -> log -> evaluate -> checkpoint.

One :class:`Trainer` runs every recipe. Its whole state (model, optimisers, schedules, RNG, counters,
normalisers, environment state) round-trips through :meth:`Trainer.state_dict`, so a resumed run
continues bit for bit on CPU.
"""

from __future__ import annotations

import math
import random
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor

import gymnasium as gym

from reciperl.envs.gym_adapter import GymVecEnv
from reciperl.envs.vector import VecEnv
from reciperl.estimators import estimate
from reciperl.estimators.truncation import apply_truncation
from reciperl.evaluate.evaluation import evaluate_policy
from reciperl.io.checkpoint import load_checkpoint, save_checkpoint
from reciperl.io.logging import MetricLogger
from reciperl.io.rundir import checkpoint_path
from reciperl.learn.storage import Batch, Rollout
from reciperl.learn.updater import DivergenceError, UpdateState, update
from reciperl.nn.actor_critic import ActorCritic
from reciperl.nn.encoders import image_block
from reciperl.nn.distributions import Categorical, DiagGaussian
from reciperl.nn.flat import FlatParameters
from reciperl.nn.normalizers import RewardScaler
from reciperl.objectives.policy import AdaptiveKLBeta
from reciperl.optim.factory import make_optimizer
from reciperl.optim.schedules import KLAdaptiveLR, annealed_std, linear_schedule, set_lr
from reciperl.recipe.config import Recipe
from reciperl.recipe.overrides import from_dict, to_dict
from reciperl.trust_region.early_stop import KLEarlyStop

EnvFactory = Callable[[int], VecEnv]


def env_factory(env: str | Callable[[], gym.Env] | EnvFactory, device: str = "cpu") -> EnvFactory:
    """Normalise an env spec (Gymnasium id, gym.Env factory, or ``num_envs -> VecEnv``) to a factory."""
    if isinstance(env, str):
        from reciperl.envs.registry import make_vec_env

        return lambda n: make_vec_env(env, n, device=device)
    if isinstance(env, gym.Env):
        if env.spec is None:
            raise ValueError(f"{env} has no registration spec; pass a factory (lambda: MyEnv()) so copies can be made")
        spec = env.spec
        first = [env]  # the instance itself becomes copy 0 of the training envs

        def from_instance(n: int) -> VecEnv:
            inst = first.pop() if first else gym.make(spec)
            return GymVecEnv(inst, n, device=device)

        return from_instance
    if callable(env):
        probe = getattr(env, "__reciperl_vec__", False)
        if probe:
            return env  # type: ignore[return-value]
        return lambda n: GymVecEnv(env, n, device=device)  # type: ignore[arg-type]
    raise TypeError(f"cannot make an environment from {env!r}")


def make_distribution(space: gym.Space) -> Categorical | DiagGaussian:
    if isinstance(space, gym.spaces.Discrete):
        return Categorical(int(space.n))
    if isinstance(space, gym.spaces.Box) and len(space.shape) == 1:
        return DiagGaussian(space.shape[0])
    raise ValueError(f"unsupported action space {space}; Discrete and 1-D Box are supported")


class Trainer:
    """Trains one recipe on one environment; the object every CLI command and API call uses."""

    def __init__(
        self,
        recipe: Recipe,
        env: str | Callable[..., Any],
        seed: int = 0,
        run_dir: str | Path | None = None,
        progress: bool = False,
        env_id: str | None = None,
    ) -> None:
        self.recipe = recipe
        self.seed = seed
        self.env_id = env_id or _env_name(env)
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.progress = progress
        r = recipe
        torch.set_num_threads(r.train.torch_threads)
        self.device = torch.device(r.train.device)
        _seed_everything(seed)
        self.make_env = env_factory(env, device=r.train.device)
        self.env = self.make_env(r.rollout.num_envs)
        obs_space = self.env.single_observation_space
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"{self.env_id}: observations of shape {obs_space.shape} need a flat (1-D) Box for the MLP policy")
        self.obs_shape = obs_space.shape
        self.dist = make_distribution(self.env.single_action_space)
        image = image_block(self.env, r.network.cnn_block) if r.network.encoder == "cnn" else None
        self.model = ActorCritic(obs_space.shape[0], self.dist, r.network, r.noise, r.code_level, image).to(self.device)
        joint = r.value.optimizer == "joint"
        natural = r.trust_region.kind in ("natural", "trpo")
        policy_flat = FlatParameters(self.model.policy_parameters())
        value_flat = FlatParameters(self.model.value_parameters())
        pol_params = [policy_flat.param, value_flat.param] if joint else [policy_flat.param]
        self.state = UpdateState(
            optimizer=None if natural else make_optimizer(r.optimizer.kind, pol_params, r.lr.lr, r.optimizer.eps, r.optimizer.momentum, r.optimizer.alpha),
            value_optimizer=None if joint else make_optimizer("adam", [value_flat.param], r.value.lr, 1e-8),
            policy_flat=policy_flat,
            value_flat=value_flat,
            kl_beta=AdaptiveKLBeta(r.objective.kl_beta, r.objective.kl_target, r.objective.kl_beta_factor) if r.objective.kind == "kl_penalty" else None,
            kl_lr=KLAdaptiveLR(r.lr.kl_variant, r.lr.kl_target) if r.lr.schedule == "kl_adaptive" else None,
            early_stop=KLEarlyStop(r.trust_region.target_kl, r.trust_region.scope, r.trust_region.threshold) if r.trust_region.kind == "early_stop" else None,
        )
        # each trainer owns its sampling/shuffling RNG, so trainers in one process never interfere
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self.state.generator = self.generator
        self.reward_scaler = RewardScaler(r.rollout.num_envs, r.rollout.gamma, r.code_level.reward_clip).to(self.device) if r.code_level.reward_scale else None
        T, N = r.rollout.steps_per_env, r.rollout.num_envs
        self.storage = Rollout.allocate(T, N, self.obs_shape, self.dist.action_shape, self.dist.param_dim, self.dist.discrete, self.device)
        self.obs = self.env.reset(seed=seed)
        self.global_step = 0
        self.iteration = 0
        self.episodes = 0
        self.recent_returns: deque[float] = deque(maxlen=100)
        self.recent_lengths: deque[float] = deque(maxlen=100)
        self.recent_metrics: dict[str, deque[float]] = {}  # env-reported per-episode metrics
        self.total_steps = r.train.total_steps
        self.wall_time = 0.0
        self.last_eval: dict[str, Any] | None = None
        self.logger: MetricLogger | None = None

    # ------------------------------------------------------------------ schedules
    @property
    def batch_size(self) -> int:
        return self.recipe.rollout.num_envs * self.recipe.rollout.steps_per_env

    @property
    def num_iterations(self) -> int:
        return math.ceil(self.total_steps / self.batch_size)

    def _apply_schedules(self) -> float:
        """Per-iteration schedules, from the fraction of the planned iterations already done."""
        r = self.recipe
        progress = self.iteration / max(1, self.num_iterations)
        lr = r.lr.lr
        if r.lr.schedule == "linear":
            lr = linear_schedule(r.lr.lr, r.lr.final, progress)
            if self.state.optimizer is not None:
                set_lr(self.state.optimizer, lr)
            if r.lr.anneal_value and self.state.value_optimizer is not None:
                set_lr(self.state.value_optimizer, linear_schedule(r.value.lr, 0.0, progress))
        if r.noise.std_mode == "annealed" and self.dist.discrete is False:
            std = annealed_std(progress, r.noise.std_init, r.noise.std_final)
            self.model.log_std.fill_(math.log(std))
        if self.state.optimizer is not None:
            lr = self.state.optimizer.param_groups[0]["lr"]
        return lr

    # ------------------------------------------------------------------ collection
    @torch.no_grad()
    def collect(self) -> Rollout:
        """Step the envs for one rollout; only the actor runs per step.

        Behaviour log-probs, distribution parameters and values are computed afterwards in one
        batched forward: the policy does not change during collection, so this is the same
        quantity, and with observation standardisation it is sipga's re-normalisation with
        end-of-rollout statistics (importance ratios then start at exactly 1).
        """
        s, m, dist = self.storage, self.model, self.dist
        obs_norm = m.obs_norm is not None
        final_idx: list[tuple[int, Tensor]] = []
        obs = self.obs
        T, N = self.recipe.rollout.steps_per_env, self.recipe.rollout.num_envs
        # per-step tensors are gathered in lists and stacked once into storage (one copy per field
        # per rollout instead of an indexed write per field per step)
        obs_l, act_l, rew_l, term_l, trunc_l = [], [], [], [], []
        sample = m.rollout_sampler(self.generator)
        for t in range(T):
            if obs_norm:
                m.update_normalizer(obs)
            a = sample(obs)
            obs_l.append(obs)
            act_l.append(a)
            obs, rew, term, trunc, info = self.env.step(a)
            if self.reward_scaler is not None:
                rew = self.reward_scaler(rew, term | trunc)
            rew_l.append(rew)
            term_l.append(term)
            trunc_l.append(trunc)
            if "final_obs" in info:  # some episode ended at this step
                s.final_obs[t] = info["final_obs"]
                if trunc.any():
                    final_idx.append((t, trunc.nonzero().squeeze(-1)))
                d = info["done"].cpu()
                rets = info["episode_return"].cpu()[d].tolist()
                self.recent_returns.extend(rets)
                self.recent_lengths.extend(info["episode_length"].cpu()[d].tolist())
                self.episodes += len(rets)
                for k, v in info.get("episode_metrics", {}).items():
                    self.recent_metrics.setdefault(k, deque(maxlen=100)).extend(v.cpu()[d].tolist())
        self.obs = obs
        for buf, xs in ((s.obs, obs_l), (s.actions, act_l), (s.rewards, rew_l), (s.terminated, term_l), (s.truncated, trunc_l)):
            torch.stack(xs, out=buf)
        # one finiteness check per rollout (not per step): nothing from a bad rollout is learned
        if not (torch.isfinite(s.obs).all() and torch.isfinite(obs).all()):
            raise DivergenceError(f"{self.env_id} returned a NaN/inf observation before step {self.global_step + T * N}; check the environment")
        if not torch.isfinite(s.rewards).all():
            raise DivergenceError(f"{self.env_id} returned a NaN/inf reward before step {self.global_step + T * N}; check the environment")
        flat = s.obs.reshape(T * N, *self.obs_shape)
        params, v = m(flat)
        s.dist_params.copy_(params.reshape(s.dist_params.shape))
        s.logp.copy_(dist.log_prob(params, s.actions.reshape(T * N, *dist.action_shape)).reshape(T, N))
        s.values.copy_(v.reshape(T, N))
        s.next_values[:-1] = s.values[1:]
        s.next_values[-1] = m.value(obs)
        for t, idx in final_idx:
            s.next_values[t, idx] = m.value(s.final_obs[t, idx])
        self.global_step += self.batch_size
        return s

    def estimate(self, s: Rollout) -> Batch:
        r = self.recipe
        nv, term = apply_truncation(r.advantage.truncation, s.values, s.next_values, s.terminated, s.truncated)
        dones = s.terminated | s.truncated
        adv, ret = estimate(
            r.advantage.kind, s.rewards, s.values, nv, term, dones, r.rollout.gamma, r.advantage.lam,
            r.advantage.rho_bar, r.advantage.c_bar, r.advantage.baseline,
        )
        B = self.batch_size
        return Batch(
            obs=s.obs.reshape(B, *self.obs_shape),
            actions=s.actions.reshape(B, *self.dist.action_shape),
            logp=s.logp.reshape(B),
            dist_params=s.dist_params.reshape(B, -1),
            values=s.values.reshape(B),
            advantages=adv.reshape(B),
            returns=ret.reshape(B),
        )

    def iterate(self) -> dict[str, float]:
        """One policy iteration; returns its metrics."""
        t0 = time.perf_counter()
        lr = self._apply_schedules()
        rollout = self.collect()
        t1 = time.perf_counter()
        batch = self.estimate(rollout)
        stats = update(self.model, batch, self.recipe, self.state)
        t2 = time.perf_counter()
        self.iteration += 1
        self.wall_time += t2 - t0
        stats["charts/learning_rate"] = lr
        stats["charts/sps"] = self.batch_size / (t2 - t0)
        stats["time/rollout_s"] = t1 - t0
        stats["time/update_s"] = t2 - t1
        if self.recent_returns:
            stats["charts/episodic_return"] = float(np.mean(self.recent_returns))
            stats["charts/episodic_length"] = float(np.mean(self.recent_lengths))
        for k, v in self.recent_metrics.items():
            if v:
                stats[k] = float(np.mean(v))
        if self.recipe.noise.std_mode != "learned" or not self.dist.discrete:
            if not self.dist.discrete:
                stats["charts/action_std"] = float(self.model.log_std.detach().exp().mean())
        return stats

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, episodes: int | None = None, seed: int | None = None) -> dict[str, Any]:
        episodes = episodes or self.recipe.train.eval_episodes
        seed = self.seed + 1_000_003 if seed is None else seed
        n = min(episodes, 8)
        env = self.make_env(n)
        try:
            return evaluate_policy(self.model, env, episodes, seed)
        finally:
            env.close()

    # ------------------------------------------------------------------ the loop
    def learn(self, total_steps: int | None = None, stop_after_iterations: int | None = None) -> dict[str, Any]:
        """Train until ``total_steps`` (the schedules' horizon) or after ``stop_after_iterations``."""
        if total_steps is not None:
            self.total_steps = total_steps
        r = self.recipe
        if self.run_dir is not None and self.logger is None:
            self.logger = MetricLogger(self.run_dir)
            self.logger.truncate_after(self.global_step)
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=self.num_iterations * self.batch_size, initial=self.global_step, unit="step", dynamic_ncols=True)
        done_here = 0
        try:
            while self.iteration < self.num_iterations:
                if stop_after_iterations is not None and done_here >= stop_after_iterations:
                    break
                stats = self.iterate()
                done_here += 1
                last = self.iteration == self.num_iterations
                if r.train.eval_every and self.iteration % r.train.eval_every == 0 and not last:
                    ev = self.evaluate()
                    stats["eval/mean_return"] = ev["mean_return"]
                    stats["eval/std_return"] = ev["std_return"]
                    stats.update({f"eval/{k}": v for k, v in ev["metrics"].items()})
                if self.logger is not None:
                    self.logger.log(self.global_step, stats)
                if r.train.checkpoint_every and self.iteration % r.train.checkpoint_every == 0:
                    self.save()
                if bar is not None:
                    bar.update(self.batch_size)
                    bar.set_postfix(sps=f"{stats['charts/sps']:.0f}", ret=f"{stats.get('charts/episodic_return', float('nan')):.1f}")
        except KeyboardInterrupt:
            # a Ctrl-C leaves a resumable checkpoint of the last completed iteration
            if self.run_dir is not None:
                self.save()
            raise
        except DivergenceError:
            # keep the last good checkpoint untouched: nothing is saved from the diverged state
            raise
        finally:
            if bar is not None:
                bar.close()
        if self.run_dir is not None:
            self.save()
        return {"global_step": self.global_step, "iterations": self.iteration, "wall_time": self.wall_time}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        st = self.state
        return {
            "recipe": to_dict(self.recipe),
            "env_id": self.env_id,
            "seed": self.seed,
            "model": self.model.state_dict(),
            "optimizer": st.optimizer.state_dict() if st.optimizer is not None else None,
            "value_optimizer": st.value_optimizer.state_dict() if st.value_optimizer is not None else None,
            "kl_beta": st.kl_beta.state_dict() if st.kl_beta is not None else None,
            "reward_scaler": self.reward_scaler.state_dict() if self.reward_scaler is not None else None,
            "rng": {"generator": self.generator.get_state(), "torch": torch.get_rng_state(), "numpy": _np_state(), "python": _py_state()},
            "env": self.env.state_dict(),
            "obs": self.obs.cpu(),
            "counters": {"global_step": self.global_step, "iteration": self.iteration, "episodes": self.episodes,
                         "total_steps": self.total_steps, "wall_time": self.wall_time},
            "recent": {"returns": list(self.recent_returns), "lengths": list(self.recent_lengths),
                       "metrics": {k: list(v) for k, v in self.recent_metrics.items()}},
            "version": _version(),
        }

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        st = self.state
        self.model.load_state_dict(sd["model"])
        if st.optimizer is not None and sd["optimizer"] is not None:
            st.optimizer.load_state_dict(sd["optimizer"])
        if st.value_optimizer is not None and sd["value_optimizer"] is not None:
            st.value_optimizer.load_state_dict(sd["value_optimizer"])
        if st.kl_beta is not None and sd["kl_beta"] is not None:
            st.kl_beta.load_state_dict(sd["kl_beta"])
        if self.reward_scaler is not None and sd["reward_scaler"] is not None:
            self.reward_scaler.load_state_dict(sd["reward_scaler"])
        c = sd["counters"]
        self.global_step, self.iteration, self.episodes = c["global_step"], c["iteration"], c["episodes"]
        self.total_steps, self.wall_time = c["total_steps"], c["wall_time"]
        self.recent_returns.clear(); self.recent_returns.extend(sd["recent"]["returns"])  # noqa: E702
        self.recent_lengths.clear(); self.recent_lengths.extend(sd["recent"]["lengths"])  # noqa: E702
        self.recent_metrics = {k: deque(v, maxlen=100) for k, v in sd["recent"].get("metrics", {}).items()}
        if self.env.load_state_dict(sd["env"]):
            self.obs = sd["obs"].to(self.device)
        else:
            self.obs = self.env.reset(seed=self.seed + self.iteration)
        self.generator.set_state(sd["rng"]["generator"])
        torch.set_rng_state(sd["rng"]["torch"])
        _np_restore(sd["rng"]["numpy"])
        _py_restore(sd["rng"]["python"])

    def save(self, path: str | Path | None = None) -> Path:
        if path is None:
            if self.run_dir is None:
                raise ValueError("no run directory: pass a path to save()")
            path = checkpoint_path(self.run_dir)
        return save_checkpoint(self.state_dict(), path)

    @classmethod
    def from_checkpoint(cls, path: str | Path, run_dir: str | Path | None = None, progress: bool = False,
                        env: str | Callable[..., Any] | None = None) -> "Trainer":
        sd = load_checkpoint(path)
        try:
            recipe = from_dict(sd["recipe"])
            trainer = cls(recipe, env or sd["env_id"], seed=sd["seed"], run_dir=run_dir, progress=progress, env_id=sd["env_id"])
            trainer.load_state_dict(sd)
        except (KeyError, TypeError, RuntimeError) as e:
            from reciperl.io.checkpoint import CheckpointError

            raise CheckpointError(f"checkpoint {path} does not match this reciperl's training state ({e})") from None
        return trainer


def _env_name(env: Any) -> str:
    if isinstance(env, str):
        return env
    if isinstance(env, gym.Env) and env.spec is not None:
        return env.spec.id
    return getattr(env, "__name__", "custom")


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _np_state() -> dict[str, Any]:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"keys": torch.as_tensor(keys.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss), "cached": float(cached)}


def _np_restore(d: dict[str, Any]) -> None:
    np.random.set_state(("MT19937", d["keys"].numpy().astype(np.uint32), d["pos"], d["has_gauss"], d["cached"]))


def _py_state() -> list[int]:
    v, internal, g = random.getstate()
    return [v, list(internal), g]  # type: ignore[list-item]


def _py_restore(s: list[Any]) -> None:
    random.setstate((s[0], tuple(s[1]), s[2]))


def _version() -> str:
    from reciperl import __version__

    return __version__
