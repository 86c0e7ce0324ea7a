"""Policies: the one protocol every actor satisfies, and ``reciperl.load`` for trained ones.

A :class:`Policy` is a callable from a batch of observations (a ``[B, D]`` tensor on its device) to
a batch of actions, plus :meth:`Policy.predict`, which also takes numpy arrays and single
observations and returns the same kind it was given. Scripted controllers (the drones' PD hover
controller, the combat scripts) and trained checkpoints both satisfy it, so evaluation, export,
fixed opponents and imitation experts accept either.

``policy = reciperl.load("RUN" | path)`` resolves a run name exactly as the CLI does (a run directory
under ``runs/``, a run directory path, or a checkpoint file) and rebuilds the policy from the
checkpoint's *policy spec* (observation and action spaces, image block for CNN encoders), with
the saved weights and normaliser statistics; nothing is guessed from weight shapes. A self-play
run has a policy per side: ``reciperl.load(run)`` gives ``{agent: policy}``, ``reciperl.load(run,
agent="defender")`` one of them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Protocol, overload, runtime_checkable

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.envs.image_obs import ImageObservation, flatten_images
from reciperl.nn.encoders import ImageBlock


@runtime_checkable
class Policy(Protocol):
    """Observations ``[B, D]`` (tensor) -> actions ``[B, ...]``; ``predict`` for numpy / single observations.

    ``predict`` follows Stable-Baselines3's protocol exactly:
    ``predict(observation, state=None, episode_start=None, deterministic=False) -> (actions, state)``
    (numpy or torch in, the same kind out; one observation gives one action, a batch a batch;
    ``state`` is returned as given: reciperl's policies are not recurrent), so SB3's
    ``evaluate_policy`` and other SB3 tools run on them.
    """

    def __call__(self, obs: Tensor) -> Tensor: ...

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[Any, Any]: ...


def predict_with(fn: Callable[[Tensor], Tensor], obs: Any, obs_dim: int | tuple[int, ...] | None = None,
                 device: torch.device | str = "cpu") -> Any:
    """``fn`` on numpy or torch, one observation or a batch; the answer has the input's kind and batch shape.

    ``obs_dim``: the observation size the policy takes (or the sizes: several are accepted).
    """
    is_numpy = not isinstance(obs, Tensor)
    x = torch.as_tensor(np.asarray(obs) if is_numpy else obs)
    dims = (obs_dim,) if isinstance(obs_dim, int) else obs_dim
    single = x.dim() == 1
    if dims is not None and (x.dim() == 0 or x.shape[-1] not in dims):
        want = " or ".join(str(d) for d in dims)
        raise ValueError(f"predict: observations must have {want} values, got shape {tuple(x.shape)}")
    xb = x[None] if single else x
    a = fn(xb.to(device, torch.float32))
    a = a[0] if single else a
    if is_numpy:
        return a.cpu().numpy()
    return a.to(obs.device)


class FunctionPolicy:
    """Wraps a plain ``obs -> actions`` tensor function (a scripted controller) as a :class:`Policy`."""

    def __init__(self, fn: Callable[[Tensor], Tensor], name: str = "", obs_dim: int | None = None) -> None:
        self.fn, self.name, self.obs_dim = fn, name or getattr(fn, "__name__", "policy"), obs_dim

    def __call__(self, obs: Tensor) -> Tensor:
        return self.fn(obs)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[Any, Any]:
        """SB3's protocol (see :class:`Policy`); a scripted controller is deterministic either way."""
        return predict_with(self.fn, observation, self.obs_dim), state

    def __repr__(self) -> str:
        return f"FunctionPolicy({self.name})"


# ---------------------------------------------------------------------- the policy spec
def space_to_dict(space: gym.Space) -> dict[str, Any]:
    """A Discrete / MultiDiscrete / MultiBinary / Box space as plain containers and tensors (safe for
    ``weights_only`` loading)."""
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "discrete", "n": int(space.n)}
    if isinstance(space, gym.spaces.MultiDiscrete):
        return {"type": "multi_discrete", "nvec": [int(n) for n in np.asarray(space.nvec).reshape(-1)],
                "shape": list(space.shape), "dtype": str(space.dtype)}
    if isinstance(space, gym.spaces.MultiBinary):
        return {"type": "multi_binary", "shape": [int(d) for d in space.shape]}
    if isinstance(space, gym.spaces.Box):
        return {"type": "box", "shape": list(space.shape), "low": torch.as_tensor(space.low), "high": torch.as_tensor(space.high),
                "dtype": str(space.dtype)}
    raise ValueError(f"cannot store the space {space}: Discrete, MultiDiscrete, MultiBinary and Box are supported")


def space_from_dict(d: dict[str, Any]) -> gym.Space:
    if d["type"] == "discrete":
        return gym.spaces.Discrete(int(d["n"]))
    if d["type"] == "multi_discrete":
        nvec = np.asarray([int(n) for n in d["nvec"]], np.int64).reshape(tuple(int(x) for x in d["shape"]))
        return gym.spaces.MultiDiscrete(nvec, dtype=np.dtype(d.get("dtype", "int64")))
    if d["type"] == "multi_binary":
        shape = [int(x) for x in d["shape"]]
        return gym.spaces.MultiBinary(shape[0] if len(shape) == 1 else shape)  # MultiBinary(4) != MultiBinary([4])
    if d["type"] == "box":
        return gym.spaces.Box(d["low"].numpy(), d["high"].numpy(), tuple(d["shape"]), np.dtype(d.get("dtype", "float32")))
    raise ValueError(f"unknown space type {d['type']!r}")


def policy_spec(observation_space: gym.Space, action_space: gym.Space, image: ImageBlock | None,
                layout: dict[str, slice] | None = None, raw_images: ImageObservation | None = None) -> dict[str, Any]:
    """What a checkpoint stores to rebuild its policy without the env: spaces, image block, observation groups,
    and how the env's raw image observations became the flat vectors (``raw_images``; None: they were flat)."""
    return {
        "observation_transform": None if raw_images is None else raw_images.to_dict(),
        "observation_space": space_to_dict(observation_space),
        "action_space": space_to_dict(action_space),
        "image": None if image is None else {"name": image.name, "start": image.start, "stop": image.stop, "shape": list(image.shape),
                                             "periodic": list(image.periodic)},
        "layout": {k: list(v.indices(int(observation_space.shape[0]))[:2]) for k, v in (layout or {}).items()},
    }


# ---------------------------------------------------------------------- trained policies
class TrainedPolicy:
    """A trained actor-critic's policy: deterministic (Gaussian mean / argmax) or sampled actions.

    ``policy(obs)`` is the deterministic action on a tensor batch (the fast path evaluation and
    opponents use); ``policy.predict(obs, deterministic=True)`` follows Stable-Baselines3's protocol:
    numpy or torch, one observation or a batch in, ``(actions, state)`` of the same kind out. Box actions are returned unclipped (the env
    boundary clips, as in training); ``action_space`` says the bounds. ``model`` is the
    :class:`~reciperl.nn.actor_critic.ActorCritic` (normaliser inside), frozen in eval mode.
    """

    def __init__(self, model: Any, observation_space: gym.Space, action_space: gym.Space, recipe: Any = None,
                 env_id: str = "", path: Path | None = None, image: ImageBlock | None = None,
                 device: str | torch.device = "cpu", generator: torch.Generator | None = None,
                 plain_observation_dim: int | None = None, layout: dict[str, tuple[int, int]] | None = None,
                 raw_images: ImageObservation | None = None) -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.observation_space, self.action_space = observation_space, action_space
        self.observation_dim = int(observation_space.shape[0])
        self.recipe, self.env_id, self.path, self.image = recipe, env_id, path, image
        self.layout: dict[str, tuple[int, int]] = dict(layout or {})  # named observation groups: {name: (start, stop)}
        self.raw_images = raw_images  # the env's raw image observations -> the flat vectors (predict takes either)
        # trained with the env's global state appended (the ``state`` group) and an actor that reads none
        # of it: the policy also acts on the env's plain observation
        self.accepted_dims: tuple[int, ...] = (self.observation_dim,)
        idx = getattr(model, "actor_index", None)
        if plain_observation_dim is not None and idx is not None and int(idx.max()) < plain_observation_dim:
            self.accepted_dims = (plain_observation_dim, self.observation_dim)
        self.generator = generator if generator is not None else torch.Generator(device=self.device).manual_seed(0)

    @torch.no_grad()
    def __call__(self, obs: Tensor) -> Tensor:
        a = self.model.act_deterministic(obs.to(self.device, torch.float32))
        return a.to(obs.device, obs.dtype if a.is_floating_point() else a.dtype)

    @torch.no_grad()
    def _act(self, obs: Tensor, deterministic: bool) -> Tensor:
        if deterministic:
            return self.model.act_deterministic(obs)
        return self.model.dist.sample(self.model.dist_params(obs), self.generator)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[Any, Any]:
        """SB3's protocol (see :class:`Policy`): sampled actions by default (the policy's own generator),
        the mode with ``deterministic=True``; returns ``(actions, state)``. A policy trained on image
        observations takes the env's raw images (one or a batch) or the flat vectors they became."""
        if self.raw_images is not None and not isinstance(observation, Tensor):
            observation = np.asarray(observation)
        observation = flatten_images(self.raw_images, observation)
        a = predict_with(lambda x: self._act(x, deterministic), observation, self.accepted_dims, self.device)
        if isinstance(a, np.ndarray) and isinstance(self.action_space, (gym.spaces.MultiDiscrete, gym.spaces.MultiBinary)):
            a = a.astype(self.action_space.dtype)  # numpy actions in the space's own dtype (int8 for MultiBinary)
        return a, state

    def __repr__(self) -> str:
        name = self.recipe.name if self.recipe is not None else "?"
        return f"TrainedPolicy({name} on {self.env_id or '?'}, obs {self.observation_dim}, actions {self.action_space})"


def _spaces_from_weights(weights: dict[str, Tensor]) -> tuple[gym.Space, gym.Space]:
    """Format-1 checkpoints stored no spec: spaces of a flat ``ActorCritic`` read off its weights."""
    first = weights["actor_trunk.0.weight"] if "actor_trunk.0.weight" in weights else weights["actor_head.weight"]
    out = int(weights["actor_head.weight"].shape[0])
    obs = gym.spaces.Box(-np.inf, np.inf, (int(first.shape[1]),), np.float32)
    if "log_std" in weights:  # a Gaussian policy: the head outputs the mean
        return obs, gym.spaces.Box(-1.0, 1.0, (out,), np.float32)
    return obs, gym.spaces.Discrete(out)


#: the environment variable that changes :data:`MAX_POLICY_PARAMETERS`
MAX_POLICY_PARAMETERS_ENV = "RECIPERL_MAX_POLICY_PARAMETERS"
#: the most parameters a policy loaded from a checkpoint may have: 100 million (400 MB of float32),
#: thousands of times any reciperl recipe; a checkpoint asking for more is refused before allocation
MAX_POLICY_PARAMETERS = 100_000_000


def mlp_parameter_count(recipe: Any, observation_space: gym.Space, action_space: gym.Space) -> int:
    """The parameters of the recipe's actor-critic MLPs for these spaces, counted without building them.

    Each of the actor and the critic (one trunk when ``network.shared``) is ``obs -> hidden... ->
    head``; the input is the whole observation (an upper bound when ``network.actor_obs`` picks groups
    or a CNN encodes an image block first). Exact enough to tell a 64x64 policy from one of billions.
    """
    obs = int(np.prod(observation_space.shape)) if observation_space.shape else 1
    if isinstance(action_space, gym.spaces.Discrete):
        out = int(action_space.n)
    elif isinstance(action_space, gym.spaces.MultiDiscrete):
        out = int(np.asarray(action_space.nvec).sum())  # one logit per choice of each component
    elif isinstance(action_space, gym.spaces.MultiBinary):
        out = int(np.prod(action_space.shape))
    else:
        out = 2 * int(np.prod(action_space.shape or (1,)))  # mean and log-std (an upper bound)
    sizes = [obs] + [int(h) for h in recipe.network.hidden]
    trunk = sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:]))
    last = sizes[-1]
    heads = last * out + out + last + 1  # policy head, value head
    return (trunk if recipe.network.shared else 2 * trunk) + heads


def max_policy_parameters() -> int:
    """The parameter limit of :func:`policy_from_state`: ``$RECIPERL_MAX_POLICY_PARAMETERS`` or 100 million."""
    import os

    raw = os.environ.get(MAX_POLICY_PARAMETERS_ENV, "").strip()
    if not raw:
        return MAX_POLICY_PARAMETERS
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value < 1:
        from reciperl.io.checkpoint import CheckpointError

        raise CheckpointError(f"{MAX_POLICY_PARAMETERS_ENV}={raw!r} must be a whole number >= 1 (unset it for {MAX_POLICY_PARAMETERS:,})")
    return value


def policy_from_state(sd: dict[str, Any], path: Path | None = None, device: str | torch.device = "cpu") -> TrainedPolicy:
    """Rebuild the policy of a loaded checkpoint dict (format 2, see :mod:`reciperl.io.checkpoint`)."""
    from reciperl.io.checkpoint import CheckpointError, load_weights, one_line
    from reciperl.learn.learner import build_model
    from reciperl.recipe.overrides import from_saved_dict

    where = f"checkpoint {path}" if path is not None else "checkpoint"
    try:
        recipe = from_saved_dict(sd["recipe"], check_device_available=False)  # a GPU-trained policy acts on a CPU too
        weights = sd["learner"]["model"]
        spec = sd.get("policy")
        image = None
        if spec is None:
            if recipe.network.encoder != "flat":
                raise CheckpointError(f"{where} predates policy specs and holds a network.encoder={recipe.network.encoder} "
                                      "policy; load it with reciperl.learn.runner.Trainer.from_checkpoint (it rebuilds the env)")
            obs_space, act_space = _spaces_from_weights(weights)
        else:
            obs_space, act_space = space_from_dict(spec["observation_space"]), space_from_dict(spec["action_space"])
            if spec.get("image"):
                im = spec["image"]
                # a spec written before periodic axes existed has none: its CNN was zero-padded everywhere
                image = ImageBlock(im["name"], int(im["start"]), int(im["stop"]), tuple(im["shape"]),
                                   tuple(int(a) for a in im.get("periodic", ())))
        layout = {k: slice(int(a), int(b)) for k, (a, b) in ((spec or {}).get("layout") or {}).items()}
        # the recipe and spaces come from the file: count before allocating (a crafted network.hidden
        # of (10**6, 10**6) would take terabytes before load_state_dict could notice the mismatch)
        count, limit = mlp_parameter_count(recipe, obs_space, act_space), max_policy_parameters()
        if count > limit:
            raise CheckpointError(f"{where} asks for a policy of {count:,} parameters (network.hidden={list(recipe.network.hidden)}), "
                                  f"over the {limit:,}-parameter limit; if you trust it, raise {MAX_POLICY_PARAMETERS_ENV}")
        model = build_model(recipe, obs_space, act_space, image, layout)
        load_weights(model, weights)
    except CheckpointError:
        raise
    except (KeyError, TypeError, RuntimeError, ValueError, AttributeError) as e:
        raise CheckpointError(f"{where} does not hold a model this reciperl can rebuild ({one_line(e)})") from None
    plain = None
    if spec is not None and "state" in (spec.get("layout") or {}) and "obs" in spec["layout"]:
        plain = int(spec["layout"]["obs"][1])  # the env's own observation: [0, D)
    raw = (spec or {}).get("observation_transform")
    try:
        raw_images = None if raw is None else ImageObservation.from_dict(raw)
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{where} has an observation transform this reciperl cannot read ({one_line(e)})") from None
    return TrainedPolicy(model, obs_space, act_space, recipe, sd.get("env_id", ""), path, image, device,
                         plain_observation_dim=plain, layout={k: (v.start, v.stop) for k, v in layout.items()},
                         raw_images=raw_images)


class NotOnePolicyError(ValueError, AttributeError):
    """A self-play run's policies were used as one policy (it has one per agent).

    A ``ValueError`` so the CLI reports it as one ``error:`` line (``reciperl export`` or ``play`` of a
    self-play run); an ``AttributeError`` so ``hasattr`` and ``getattr(x, name, default)`` keep working.
    """


class AgentPolicies(dict):  # dict[str, TrainedPolicy]
    """``{agent: TrainedPolicy}``: every side's latest policy of a self-play run, as :func:`load` returns it.

    An ordinary dict in every other way. Used as one policy (called, ``predict``, ``.model``,
    ``.env_id``, ...), as code written for single-agent runs (evaluation, export, play, experts)
    would, it raises :class:`NotOnePolicyError` naming the agents, instead of failing somewhere
    further on with an unrelated message.
    """

    def __init__(self, policies: dict[str, TrainedPolicy], run_dir: Path) -> None:
        super().__init__(policies)
        self.run_dir = run_dir

    def _not_one(self) -> NotOnePolicyError:
        sides = ", ".join(self)
        first = next(iter(self), "AGENT")
        return NotOnePolicyError(f"{self.run_dir} is a self-play run with one policy per agent ({sides}); pick one: "
                                 f"its sub-run {self.run_dir / first}, or reciperl.load(run, agent={first!r})")

    def __call__(self, obs: Tensor) -> Tensor:
        raise self._not_one()

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[Any, Any]:
        raise self._not_one()

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):  # copy, pickle and friends probe dunder names: a plain miss
            raise AttributeError(name)
        raise self._not_one()

    def __repr__(self) -> str:
        return f"AgentPolicies({self.run_dir}: {', '.join(self)})"


def _checkpoint_file(run: str | Path, runs_dir: str | Path, which: str = "last") -> Path:
    """The checkpoint a run reference means: a file as given, a run directory's ``checkpoints/<which>.pt``, or a run name's."""
    from reciperl.io.rundir import checkpoint_path, resolve_run, run_checkpoint

    checkpoint_path(".", which)  # an unknown which= is refused first, whatever the run reference
    p = Path(run)
    if p.is_file() or p.suffix == ".pt":
        if which != "last":
            raise ValueError(f"which={which!r} picks a run directory's checkpoint, but {p} is a checkpoint file already; "
                             "pass the run directory, or the file without which=")
        return p
    return run_checkpoint(p if p.is_dir() else resolve_run(run, runs_dir), which)


@overload
def load(run: str | Path, device: str | torch.device = ..., runs_dir: str | Path = ..., *, agent: str,
         which: str = ...) -> TrainedPolicy: ...


@overload
def load(run: str | Path, device: str | torch.device = ..., runs_dir: str | Path = ...,
         agent: None = ..., which: str = ...) -> TrainedPolicy | AgentPolicies: ...


def load(run: str | Path, device: str | torch.device = "cpu", runs_dir: str | Path = "runs",
         agent: str | None = None, which: str = "last") -> TrainedPolicy | AgentPolicies:
    """The policy of a run (name under ``runs_dir``, run directory, or checkpoint file), ready to act.

    ``which`` picks the run directory's checkpoint: ``"last"`` (``checkpoints/last.pt``, the latest
    state) or ``"best"`` (``checkpoints/best.pt``, the evaluation with the highest mean return; a
    run that has not evaluated yet has none, and is refused in one line saying so).

    A self-play run (``reciperl selfplay``: its checkpoint holds ``agents``) has one policy per side,
    so it loads as ``{agent: policy}`` (an :class:`AgentPolicies`), each side's latest policy read
    from its sub-run ``<run>/<side>/checkpoints/last.pt`` exactly as ``reciperl.load("<run>/<side>")``
    reads it; ``agent="defender"`` loads that side alone. The sub-run holds the side's published
    policy (written at every chunk end and when training ends); the run's own checkpoint is the
    training state, which after an interruption can be ahead of it, so reading the sub-runs keeps
    ``load(run)[side]`` and ``load("<run>/<side>")`` the same policy.

    A library call leaves process-wide settings alone, so ``load`` keeps torch's thread count. The CLI's
    ``eval`` / ``play`` / ``export`` act on one thread, often several times faster for small policies than
    torch's default on a busy machine; do the same in a script with ``torch.set_num_threads(1)``.

    Example::

        policy = reciperl.load("trpo-cp")
        action, _ = policy.predict(obs, deterministic=True)    # numpy in, numpy out (SB3's protocol)

        sides = reciperl.load("combat-sp")                      # a self-play run
        sides["attacker"].predict(attacker_obs)[0]              # {"attacker": policy, "defender": policy}
        defender = reciperl.load("combat-sp", agent="defender") # one side

    Raises:
        ValueError: ``agent`` names no side of the self-play run (the message lists them), or
            ``agent`` is given for a run with a single policy.
    """
    from reciperl.io.checkpoint import load_checkpoint

    path = _checkpoint_file(run, runs_dir, which)
    sd = load_checkpoint(path)
    if "agents" in sd:  # a self-play run: <run>/checkpoints/last.pt
        run_dir = path.parent.parent
        sides = list(sd["agents"])
        if agent is None:
            return AgentPolicies({s: load(run_dir / s, device, which=which) for s in sides}, run_dir)
        if agent not in sides:
            raise ValueError(f"the self-play run {run_dir} has no agent {agent!r}; its agents: {', '.join(sides)}")
        return load(run_dir / agent, device, which=which)
    if agent is not None:
        side = sd.get("side")  # a self-play side's sub-run or population member: it holds that side alone
        if side is None:
            raise ValueError(f"agent={agent!r} picks one side of a self-play run, but {path} holds a single policy; "
                             "load it without agent=")
        if agent != side:
            raise ValueError(f"{path} holds the {side}'s policy only, not the {agent}'s")
    return policy_from_state(sd, path, device)


def CheckpointPolicy(path_or_run_dir: str | Path, device: str | torch.device = "cpu") -> TrainedPolicy:  # noqa: N802 - old class name
    """A trained run's deterministic policy (``obs [B, d] -> actions``): :func:`load`, under its old name.

    Kept (it was a class of ``reciperl.envs.multiagent``, moved here so that the env layer imports no
    policy loading) for the fixed opponents of :class:`~reciperl.envs.multiagent.FixedOpponentEnv`;
    it returns the same :class:`TrainedPolicy` that evaluation, export and ``reciperl.load`` use.
    Loading never touches the global RNGs or the thread count, so an opponent can be loaded in the
    middle of another run.
    """
    return load(path_or_run_dir, device=device)


__all__ = ["AgentPolicies", "CheckpointPolicy", "FunctionPolicy", "NotOnePolicyError", "Policy", "TrainedPolicy", "load",
           "policy_from_state", "policy_spec", "predict_with"]
