"""The learner: one policy's model, optimisers, ingredient state and rollout storage.

A :class:`Learner` does not own an environment, the global RNG or the thread count: whoever drives
it (the :class:`~reciperl.learn.runner.Runner`, for one learner, one per side of a self-play run, or
a loop of your own) steps the envs and hands it what happened. One rollout is::

    while not learner.rollout_full:                     # steps_per_env steps
        actions = learner.act(obs)                      # samples; updates the obs normaliser
        obs, rewards, terminated, truncated, info = env.step(actions)
        learner.observe(rewards, terminated, truncated, info.get("final_obs"), info)
    rollout = learner.finish_rollout(obs)               # values, bootstrap values (one batched forward)
    stats = learner.update(callbacks)                   # estimator + the recipe's update

Its whole state (model with normalisers, optimisers, KL-β, reward scaler, its sampling and
shuffling generator) round-trips through :meth:`state_dict`, so a resumed learner continues bit for
bit on CPU. The runner's protocol besides (``begin_rollout``, ``rollout_full``, ``collected``,
``planned_iterations``, ``end_training``) is what lets other learner kinds share the loop: the
imitation learner (:mod:`reciperl.imitation.learner`) collects whole labelled episodes from a reset
of its own and counts its budget in rounds.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

import gymnasium as gym
import torch
from torch import Tensor

from reciperl.estimators import estimate
from reciperl.estimators.truncation import apply_truncation
from reciperl.learn.callbacks import Callback, CallbackList, as_callback_list
from reciperl.learn.distributed import DistContext, DistributedError
from reciperl.learn.small_mlp import NumpyStep, use_numpy
from reciperl.learn.storage import Batch, Rollout
from reciperl.learn.updater import DivergenceError, UpdateJob, UpdateState, fusion_blocker, update_many
from reciperl.nn.actor_critic import ActorCritic
from reciperl.nn.distributions import Bernoulli, Categorical, DiagGaussian, MultiCategorical
from reciperl.nn.encoders import ImageBlock
from reciperl.nn.flat import FlatParameters
from reciperl.nn.normalizers import RewardScaler
from reciperl.objectives.bounds import ActionBounds
from reciperl.optim.schedules import annealed_std
from reciperl.recipe.config import Recipe


#: what the "unsupported action space" errors say is supported
SUPPORTED_ACTION_SPACES = "Discrete, MultiDiscrete (1-D), MultiBinary (1-D) and 1-D Box"

Distribution = Categorical | MultiCategorical | Bernoulli | DiagGaussian


def make_distribution(space: gym.Space) -> Distribution:
    """The action distribution of an action space: categorical for Discrete, independent categoricals for
    MultiDiscrete, independent Bernoullis for MultiBinary, diagonal Gaussian for 1-D Box."""
    if isinstance(space, gym.spaces.Discrete):
        return Categorical(int(space.n))
    if isinstance(space, gym.spaces.MultiDiscrete) and len(space.shape) == 1:
        return MultiCategorical(tuple(int(n) for n in space.nvec))
    if isinstance(space, gym.spaces.MultiBinary) and len(space.shape) == 1:
        return Bernoulli(int(space.shape[0]))
    if isinstance(space, gym.spaces.Box) and len(space.shape) == 1:
        return DiagGaussian(space.shape[0])
    raise ValueError(f"unsupported action space {space}; {SUPPORTED_ACTION_SPACES} are supported")


def group_index(groups: tuple[str, ...], layout: dict[str, slice] | None, obs_dim: int, which: str) -> list[int] | None:
    """Observation dimensions of ``groups`` (in the order named), or None for the whole observation."""
    if not groups:
        return None
    layout = layout or {}
    missing = [g for g in groups if g not in layout]
    if missing:
        have = ", ".join(layout) if layout else "none (it has no obs_layout and no Dict observation)"
        raise ValueError(f"network.{which}_obs names {', '.join(missing)}, which the observation does not have; its groups: {have}")
    idx: list[int] = []
    for g in groups:
        idx += list(range(*layout[g].indices(obs_dim)))
    if len(set(idx)) != len(idx):
        raise ValueError(f"network.{which}_obs={','.join(groups)}: the groups overlap; name each dimension once")
    return idx


def build_model(recipe: Recipe, observation_space: gym.Space, action_space: gym.Space,
                image: ImageBlock | None = None, layout: dict[str, slice] | None = None) -> ActorCritic:
    """The recipe's actor-critic for these spaces: the one builder of training, loading and export.

    ``layout`` names slices of the flat observation (an env's ``obs_layout``, a Dict observation's
    keys); ``network.actor_obs`` / ``network.critic_obs`` pick the groups each network reads.
    """
    if not isinstance(observation_space, gym.spaces.Box) or len(observation_space.shape) != 1:
        raise ValueError(f"observations of shape {getattr(observation_space, 'shape', None)} need a flat (1-D) Box for the MLP policy")
    r, d = recipe, observation_space.shape[0]
    actor = group_index(r.network.actor_obs, layout, d, "actor")
    critic = group_index(r.network.critic_obs, layout, d, "critic") if r.network.critic_obs else None
    return ActorCritic(d, make_distribution(action_space), r.network, r.noise, r.code_level, image, actor, critic)


class Learner:
    """One policy learning from rollouts of ``num_envs`` parallel envs (see the module docstring).

    Args:
        recipe: the validated recipe (its ``rollout``, ``update``, ``code_level``, ... sections).
        observation_space: a flat 1-D Box (image blocks are slices of it, see ``image``).
        action_space: Discrete, MultiDiscrete, MultiBinary or 1-D Box.
        num_envs: parallel envs per rollout step (storage is ``[steps_per_env, num_envs, ...]``).
        device: where the model and storage live.
        generator: the learner's own sampling and shuffling RNG; ``seed`` seeds a new one when omitted.
        image: the observation's image block for ``network.encoder=cnn``.
        layout: named slices of the observation (``network.actor_obs`` / ``critic_obs`` pick from them).
        name: how error messages name the data source (the env id).
        parallel: this process's place in a data-parallel run (:mod:`reciperl.learn.distributed`): ``num_envs``
            is then this rank's share, and moments, advantage statistics, gradients and KL measures are
            global. None or one process: a single-process learner.
    """

    #: the learner's key in the runner that drives it (set by the runner; events carry it)
    agent: str = "agent"

    def __init__(self, recipe: Recipe, observation_space: gym.Space, action_space: gym.Space, num_envs: int, *,
                 device: str | torch.device = "cpu", generator: torch.Generator | None = None, seed: int = 0,
                 image: ImageBlock | None = None, layout: dict[str, slice] | None = None,
                 name: str = "the environment", parallel: DistContext | None = None) -> None:
        r = self.recipe = recipe
        self.device = torch.device(device)
        self.name = name
        self.observation_space, self.action_space = observation_space, action_space
        self.num_envs, self.steps_per_env = num_envs, r.rollout.steps_per_env
        self.image, self.layout = image, dict(layout or {})
        self.model = build_model(r, observation_space, action_space, image, self.layout).to(self.device)
        self.dist = self.model.dist
        self.obs_shape: tuple[int, ...] = tuple(observation_space.shape)
        policy_flat = FlatParameters(self.model.policy_parameters())
        value_flat = FlatParameters(self.model.value_parameters())
        if generator is None:
            generator = torch.Generator(device=self.device)
            generator.manual_seed(seed)
        self.generator = generator
        # optimisers, adaptive beta, KL-adaptive rate and early stop, each from its axis's registry entry
        self.state = UpdateState.for_recipe(r, policy_flat, value_flat, generator)
        if use_numpy(self.model, r):  # network.backend: the minibatch gradient in NumPy (its views of the flat buffers)
            self.state.numpy_step = NumpyStep(self.model, r)
        if r.code_level.bounds_loss_coef > 0:  # the soft action box the bounds penalty measures against
            self.state.bounds = ActionBounds(action_space, r.code_level.bounds_loss_margin, self.device)
        self.reward_scaler = RewardScaler(num_envs, r.rollout.gamma, r.code_level.reward_clip).to(self.device) if r.code_level.reward_scale else None
        #: the data-parallel context, or None for a single process (then nothing below consults it)
        self.parallel = parallel if parallel is not None and parallel.active else None
        self.world_size = self.parallel.world_size if self.parallel is not None else 1
        if self.parallel is not None:
            self._join(self.parallel, policy_flat, value_flat)
        self.storage = Rollout.allocate(self.steps_per_env, num_envs, self.obs_shape, self.dist.action_shape,
                                        self.dist.param_dim, self.dist.discrete, self.device)
        self._reset_rollout()
        self.batch: Batch | None = None

    def _join(self, ctx: DistContext, *flats: FlatParameters) -> None:
        """Make this learner one rank of a data-parallel run: rank 0's initial weights, global moments and updates."""
        if self.state.optimizer is None:
            raise DistributedError(f"trust_region.kind={self.recipe.trust_region.kind} takes full-batch natural-gradient steps, "
                                   "which do not run data-parallel yet; train it in one process (without torchrun)")
        with torch.no_grad():
            for f in flats:
                ctx.broadcast_(f.data)  # every rank starts from rank 0's weights
        m = self.model
        for rms in (m.obs_norm, m.value_norm, self.reward_scaler.rms if self.reward_scaler is not None else None):
            if rms is not None:
                rms.batch_moments = ctx.moments
        self.state.parallel = ctx

    # ------------------------------------------------------------------ schedules
    @property
    def batch_size(self) -> int:
        return self.num_envs * self.steps_per_env

    def apply_schedules(self, progress: float) -> float:
        """Per-iteration schedules at ``progress`` (fraction of planned iterations done); returns the policy lr."""
        r, st = self.recipe, self.state
        st.apply_lr_schedule(r, progress)  # the lr.schedule's per-iteration rate, if it has one
        if r.noise.std_mode == "annealed" and not self.dist.discrete:
            self.model.log_std.fill_(math.log(annealed_std(progress, r.noise.std_init, r.noise.std_final)))
        return st.optimizer.param_groups[0]["lr"] if st.optimizer is not None else r.lr.lr

    # ------------------------------------------------------------------ collection
    def _reset_rollout(self) -> None:
        self._t = 0
        self._sample = None
        self._noise = None  # act_fused's sampler (the fused rollout's half of _sample) ...
        self._fused_forward = None  # ... and the stacked actors' forward it shares with the other learners
        self._lists: tuple[list[Tensor], ...] = ([], [], [], [], [])  # obs, actions, rewards, terminated, truncated
        self._final_steps: list[int] = []  # the steps whose final_obs were given (some episode ended)

    def act(self, obs: Tensor) -> Tensor:
        """Sample actions for ``obs`` [N, D] (raw); the observation normaliser sees them first.

        Only the actor runs per step: behaviour log-probs, distribution parameters and values are
        computed in one batched forward by :meth:`finish_rollout` (the policy does not change during
        collection, so it is the same quantity).
        """
        if torch.is_grad_enabled():  # a caller outside a no_grad block (the runner's loop is inside one)
            with torch.no_grad():
                return self.act(obs)
        self._act_check()
        m = self.model
        if self._sample is None:  # the first step of a rollout: hoist what is constant over it
            fast = self.state.numpy_step  # network.backend=numpy: the actor's forward in NumPy
            self._sample = fast.rollout_sampler(self.generator) if fast is not None else m.rollout_sampler(self.generator)
        if m.obs_norm is not None:
            m.update_normalizer(obs)
        a = self._sample(obs)
        self._lists[0].append(obs)
        self._lists[1].append(a)
        return a

    def _act_check(self) -> None:
        if self._t >= self.steps_per_env:
            raise RuntimeError(f"Learner.act: the rollout already holds {self.steps_per_env} steps; call finish_rollout first")

    # ------------------------------------------------------------------ the runner's protocol
    def planned_iterations(self, total_steps: int) -> int:
        """Iterations (rollouts) a budget of ``total_steps`` env steps (of all ranks together) takes."""
        return math.ceil(total_steps / (self.batch_size * self.world_size))

    def begin_rollout(self) -> int | None:
        """Before a rollout: a seed to reset the env with, or None to go on from the last observation (always None here)."""
        return None

    @property
    def rollout_full(self) -> bool:
        """Whether the rollout holds its ``steps_per_env`` steps (the runner then calls :meth:`finish_rollout`)."""
        return self._t >= self.steps_per_env

    @property
    def collected(self) -> int:
        """Env steps of the last finished rollout, of all ranks (the runner's step counter advances by it)."""
        return self.batch_size * self.world_size

    def end_training(self) -> None:
        """After the last iteration of a run's budget (a policy-gradient learner has nothing to do)."""

    def observe(self, rewards: Tensor, terminated: Tensor, truncated: Tensor, final_obs: Tensor | None = None,
                info: dict[str, Any] | None = None) -> None:
        """Record the env's answer to the last :meth:`act`; ``final_obs`` is the auto-reset's last observation
        (``info``, the env's info dict, is for learners that need more of it)."""
        if torch.is_grad_enabled():
            with torch.no_grad():
                return self.observe(rewards, terminated, truncated, final_obs)
        t = self._t
        if len(self._lists[1]) != t + 1:
            raise RuntimeError("Learner.observe: call act(obs) before each observe(...)")
        if self.reward_scaler is not None:
            rewards = self.reward_scaler(rewards, terminated | truncated)
        self._lists[2].append(rewards)
        self._lists[3].append(terminated)
        self._lists[4].append(truncated)
        if final_obs is not None:  # which of its rows were truncated is read once, in finish_rollout (no device wait per step)
            self.storage.final_obs[t] = final_obs
            self._final_steps.append(t)
        self._t = t + 1

    @torch.no_grad()
    def finish_rollout(self, last_obs: Tensor) -> Rollout:
        """Close the rollout: stack it into storage, check it is finite, compute values and bootstraps."""
        T, N = self.steps_per_env, self.num_envs
        if self._t != T:
            raise RuntimeError(f"Learner.finish_rollout after {self._t} of {T} steps")
        s, m, dist = self.storage, self.model, self.dist
        s.agent = self.agent
        for buf, xs in zip((s.obs, s.actions, s.rewards, s.terminated, s.truncated), self._lists):
            torch.stack(xs, out=buf)  # one copy per field per rollout instead of an indexed write per step
        final_steps = self._final_steps
        self._reset_rollout()
        # one finiteness check per rollout (not per step): nothing from a bad rollout is learned
        if not (torch.isfinite(s.obs).all() and torch.isfinite(last_obs).all()):
            raise DivergenceError(f"{self.name} returned a NaN/inf observation in this rollout; check the environment")
        if not torch.isfinite(s.rewards).all():
            raise DivergenceError(f"{self.name} returned a NaN/inf reward in this rollout; check the environment")
        flat = s.obs.reshape(T * N, *self.obs_shape)
        params, v = m(flat)
        s.dist_params.copy_(params.reshape(s.dist_params.shape))
        s.logp.copy_(dist.log_prob(params, s.actions.reshape(T * N, *dist.action_shape)).reshape(T, N))
        s.values.copy_(m.denormalize_value(v).reshape(T, N))
        s.next_values[:-1] = s.values[1:]
        s.next_values[-1] = m.value(last_obs)
        # a truncated episode bootstraps from its last observation (the step's final_obs), one forward per such step
        if final_steps:
            steps = torch.as_tensor(final_steps, device=s.truncated.device)
            for t in steps[s.truncated[steps].any(1)].tolist():  # the rollout's one read of the truncations
                idx = s.truncated[t].nonzero().squeeze(-1)
                s.next_values[t, idx] = m.value(s.final_obs[t, idx])
        return s

    def estimate(self) -> Batch:
        """The recipe's advantage estimator over the finished rollout, flattened into a :class:`Batch`."""
        r, s = self.recipe, self.storage
        nv, term = apply_truncation(r.advantage.truncation, s.values, s.next_values, s.terminated, s.truncated)
        adv, ret = estimate(
            r.advantage.kind, s.rewards, s.values, nv, term, s.terminated | s.truncated, r.rollout.gamma, r.advantage.lam,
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

    def update(self, callbacks: CallbackList | Iterable[Callback] | None = None) -> dict[str, float]:
        """Estimate advantages on the finished rollout and run the recipe's update; returns its statistics.

        ``callbacks`` (a list or a :class:`CallbackList`) get ``on_optimizer_step`` after every optimiser step.
        """
        return update_many([self.update_job(callbacks)])[0]

    def update_job(self, callbacks: CallbackList | Iterable[Callback] | None = None) -> UpdateJob:
        """:meth:`update`'s work as a job for :func:`~reciperl.learn.updater.update_many` (advantages estimated here)."""
        self.batch = self.estimate()
        return UpdateJob(self.model, self.batch, self.recipe, self.state, as_callback_list(callbacks), self)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        st = self.state
        return {
            "model": self.model.state_dict(),
            "optimizer": st.optimizer.state_dict() if st.optimizer is not None else None,
            "value_optimizer": st.value_optimizer.state_dict() if st.value_optimizer is not None else None,
            "kl_beta": st.kl_beta.state_dict() if st.kl_beta is not None else None,
            "reward_scaler": self.reward_scaler.state_dict() if self.reward_scaler is not None else None,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        from reciperl.io.checkpoint import load_weights

        st = self.state
        load_weights(self.model, sd["model"])  # names, shapes and dtypes checked: one line, never a silent cast
        if st.optimizer is not None and sd["optimizer"] is not None:
            st.optimizer.load_state_dict(sd["optimizer"])
        if st.value_optimizer is not None and sd["value_optimizer"] is not None:
            st.value_optimizer.load_state_dict(sd["value_optimizer"])
        if st.kl_beta is not None and sd["kl_beta"] is not None:
            st.kl_beta.load_state_dict(sd["kl_beta"])
        if self.reward_scaler is not None and sd["reward_scaler"] is not None:
            self.reward_scaler.load_state_dict(sd["reward_scaler"])
        self.generator.set_state(sd["generator"])
        self._reset_rollout()


# ---------------------------------------------------------------------- several learners as one computation
def fusion_blocker_of(learners: list[Any]) -> str | None:
    """Why these learners cannot roll out and update as one batched computation (``None``: they can):
    :func:`act_fused` and :func:`update_learners` with ``fused=True``."""
    if len(learners) < 2:
        return "fewer than two learners"
    if any(type(lr) is not Learner for lr in learners):
        return "a learner is not a policy-gradient Learner (e.g. an imitation learner)"
    if len({lr.num_envs for lr in learners}) > 1:
        return "the learners collect from different numbers of envs (e.g. per-env opponent mixing, multiagent.pool_envs_fraction)"
    return fusion_blocker([(lr.model, lr.recipe, lr.state, lr.batch_size) for lr in learners])


@torch.no_grad()
def act_fused(learners: list[Learner], obs: list[Tensor]) -> list[Tensor]:
    """Every learner's :meth:`Learner.act` on its own observations, the actors' forwards as one stacked
    computation (:func:`reciperl.nn.fused.fused_actor_sampler`, built once per rollout); each learner's normaliser, noise and
    generator are its own, so the samples equal separate calls' up to the forward's float rounding."""
    from reciperl.nn.fused import fused_actor_sampler

    if any(lr._noise is None for lr in learners):  # the first step of a rollout: hoist what is constant over it
        forward = fused_actor_sampler([lr.model for lr in learners])
        for lr in learners:
            lr._noise, lr._fused_forward = lr.model.rollout_noise(lr.generator), forward
    for lr, o in zip(learners, obs):
        lr._act_check()
        if lr.model.obs_norm is not None:
            lr.model.update_normalizer(o)
    heads = learners[0]._fused_forward(obs)
    out = []
    for lr, o, h in zip(learners, obs, heads):
        a = lr._noise(h)
        lr._lists[0].append(o)
        lr._lists[1].append(a)
        out.append(a)
    return out


def update_learners(learners: list[Learner], callbacks: CallbackList | Iterable[Callback] | None = None,
                    fused: bool = False) -> list[dict[str, float]]:
    """Every learner's :meth:`Learner.update`; ``fused``: as one batched computation
    (:func:`~reciperl.learn.updater.update_many`; :func:`fusion_blocker_of` says whether they can)."""
    if not fused or len(learners) < 2:
        return [lr.update(callbacks) for lr in learners]
    return update_many([lr.update_job(callbacks) for lr in learners], fused=True)


__all__ = ["Learner", "act_fused", "build_model", "fusion_blocker_of", "make_distribution", "update_learners"]
