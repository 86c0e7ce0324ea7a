"""Any Gymnasium environment (id or instance factory) as N copies behind the torch VecEnv protocol.

Python environments step one at a time, so this adapter loops over copies, writing into preallocated
numpy buffers and handing torch tensors to the learner (one conversion per step, not per env). Box
actions are clipped to the space at this boundary; the learner stores the unclipped sample, so
log-probabilities stay those of the distribution that produced it.

An env that says at an episode's end whether it succeeded (``info["is_success"]``, the convention of
Stable-Baselines3's ``Monitor`` and of goal-conditioned envs) has it reported as the episode metric
``is_success`` (1.0 / 0.0; NaN for an episode whose last info lacks the key), which training logs as
``rollout/success_rate`` and evaluation as ``eval/success_rate``.
"""

from __future__ import annotations

import copy

import warnings
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.envs.flat_obs import flat_observation


class EnvError(ValueError):
    """An environment cannot be made or used; the message says why and what to do."""


def make_gym_env(env: str | gym.Env | Callable[[], gym.Env], render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    if isinstance(env, gym.Env):
        # an instance: more copies are made from its registration spec (the instance's own
        # wrappers, if any, are part of that spec only when gym.make added them)
        if env.spec is None:  # unregistered: copies are deep copies (each reset with its own seed)
            try:
                return copy.deepcopy(env)
            except Exception as e:  # noqa: BLE001 - e.g. an open handle that cannot be copied
                raise EnvError(f"{env} has no registration spec and cannot be deep-copied ({type(e).__name__}: {e}); "
                               "pass a factory (lambda: MyEnv()) instead") from None
        return gym.make(env.spec, render_mode=render_mode) if render_mode else gym.make(env.spec)
    if callable(env) and not isinstance(env, str):
        return env()
    try:
        return gym.make(env, render_mode=render_mode, **kwargs) if render_mode else gym.make(env, **kwargs)
    except gym.error.NameNotFound as e:
        raise EnvError(f"unknown environment '{env}': {e}") from None
    except (gym.error.DependencyNotInstalled, ImportError) as e:
        raise EnvError(dependency_error(env, e)) from None
    except gym.error.Error as e:
        raise EnvError(f"cannot make environment '{env}': {e}") from None
    except (AttributeError, OSError) as e:  # a MuJoCo / Box2D build that does not match gymnasium's code
        if _physics_extra(env) is None:
            raise
        raise EnvError(dependency_error(env, e)) from None


#: the reciperl extra of each physics engine Gymnasium's envs need (their entry points name it)
PHYSICS_EXTRAS = {"mujoco": "MuJoCo", "box2d": "Box2D"}


def _physics_extra(env_id: str) -> str | None:
    """``"mujoco"`` / ``"box2d"`` when ``env_id`` is a Gymnasium env of that engine, else None."""
    try:
        entry = gym.spec(env_id).entry_point
    except Exception:  # noqa: BLE001 - an unknown id: no engine to name
        return None
    entry = str(entry if isinstance(entry, str) else getattr(entry, "__module__", "") + "." + getattr(entry, "__name__", ""))
    return next((k for k in PHYSICS_EXTRAS if k in entry.lower()), None)


def dependency_error(env_id: str, err: BaseException) -> str:
    """One line for an env whose engine is missing or does not match: what failed and the extra to install."""
    cause = err.__cause__ if isinstance(err, gym.error.DependencyNotInstalled) and err.__cause__ is not None else err
    why = " ".join(str(cause).split()) or type(cause).__name__  # Gymnasium's own advice names its extras, not ours
    if "gymnasium-robotics" in why:  # Hopper-v2 / -v3: mujoco-py envs, no longer in Gymnasium
        base = env_id.rsplit("-v", 1)[0]
        return (f"environment '{env_id}' is a mujoco-py env that Gymnasium no longer ships; use {base}-v5 (MuJoCo "
                "bindings: pip install -e '.[mujoco]')")
    extra = _physics_extra(env_id)
    if extra is None:
        return f"environment '{env_id}' needs an optional dependency ({why}); install it and try again"
    what = "is not installed" if isinstance(err, ImportError | gym.error.DependencyNotInstalled) else \
        "does not match this gymnasium (a version mismatch?)"
    return (f"environment '{env_id}' needs {PHYSICS_EXTRAS[extra]}, which {what} ({why}); install reciperl's "
            f"{extra} extra: pip install -e '.[{extra}]' (or pip install 'gymnasium[{extra}]'"
            f"{'; Box2D builds with swig: pip install swig first' if extra == 'box2d' else ''})")


def check_action_space(space: gym.Space, env_id: str = "the environment") -> None:
    """Refuse, in one line naming the fix, an action space no action distribution is written for.

    Supported: Discrete, MultiDiscrete (1-D, starting at 0), MultiBinary (1-D) and Box (1-D).
    """
    fix = ("supported action spaces are Discrete, MultiDiscrete, MultiBinary and 1-D Box; wrap the env "
           "(a gymnasium.ActionWrapper) so that it takes one of them")
    if isinstance(space, (gym.spaces.Discrete, gym.spaces.Box, gym.spaces.MultiDiscrete, gym.spaces.MultiBinary)):
        if len(space.shape) > 1 and not isinstance(space, gym.spaces.Discrete):
            raise EnvError(f"{env_id}: action space {space} has shape {tuple(space.shape)}; {fix} (flatten it to 1-D)")
        if isinstance(space, gym.spaces.MultiDiscrete) and np.any(space.start != 0):
            raise EnvError(f"{env_id}: action space {space} does not start at 0; the policy picks actions 0..n-1 per "
                           "component: wrap the env (a gymnasium.ActionWrapper adding the space's start) so that it starts at 0")
        return
    raise EnvError(f"{env_id}: action space {space} is not supported; {fix}")


def _episode_end_info(env: Any, done: np.ndarray) -> dict[str, Any]:
    """The step info of a step where some episode ended (``final_obs``, ``done``, the episodes' returns and
    lengths, ``is_success`` once reported), read from ``env``'s numpy buffers; the ended rows' counters reset.

    Shared by :class:`GymVecEnv` and the vector-env adapter, whose buffers have the same names."""
    dev = env.device
    info: dict[str, Any] = {
        "final_obs": env._to_torch(env._final),
        "done": torch.as_tensor(done.copy(), device=dev),
        "episode_return": torch.as_tensor(env._ep_ret.copy(), device=dev),
        "episode_length": torch.as_tensor(env._ep_len.copy(), device=dev),
    }
    if env._reports_success:
        info["episode_metrics"] = {"is_success": torch.as_tensor(env._success.copy(), device=dev)}
    env._ep_ret[done] = 0
    env._ep_len[done] = 0
    return info


class GymVecEnv:
    """N copies of a Gymnasium env with same-step auto-reset and episode statistics."""

    def __init__(
        self,
        env: str | gym.Env | Callable[[], gym.Env],
        num_envs: int,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        if env_kwargs and not isinstance(env, str):
            raise EnvError("env options (a recipe's env: section) need an env id; a factory or instance takes its own arguments")
        if isinstance(env, str) and env_kwargs:
            self.env_id = env
            self.envs = [make_gym_env(env, **env_kwargs) for _ in range(num_envs)]
        elif isinstance(env, gym.Env):
            self.env_id = env.spec.id if env.spec is not None else type(env).__name__
            self.envs = [env] + [make_gym_env(env) for _ in range(num_envs - 1)]
        else:
            self.env_id = env if isinstance(env, str) else getattr(env, "__name__", "custom")
            self.envs = [make_gym_env(env) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.dtype = dtype
        # a Dict observation becomes one flat Box (its keys named groups of obs_layout), an image its flat
        # channel-first vector with one image block (reciperl.envs.flat_obs); storage stays flat tensors
        self.flat = flat_observation(self.envs[0].observation_space, self.env_id)
        self.image_observation = self.flat.image
        self.obs_layout: dict[str, slice] = dict(self.flat.layout)
        self.obs_shapes: dict[str, tuple[int, ...]] = dict(self.flat.shapes)
        self.single_observation_space = obs_space = self.flat.space
        self.single_action_space = act_space = self.envs[0].action_space
        check_action_space(act_space, self.env_id)
        self._to_flat = None if self.flat.is_plain else self.flat.one  # a plain Box is copied into the buffer as it is
        self.obs_shape = obs_space.shape
        self._obs = np.zeros((num_envs, *obs_space.shape), dtype=np.float32)
        self._final = np.zeros_like(self._obs)
        self._rew = np.zeros(num_envs, dtype=np.float64)
        self._term = np.zeros(num_envs, dtype=bool)
        self._trunc = np.zeros(num_envs, dtype=bool)
        self._ep_ret = np.zeros(num_envs, dtype=np.float64)
        self._ep_len = np.zeros(num_envs, dtype=np.int64)
        self._success = np.full(num_envs, np.nan)  # info["is_success"] at each copy's last episode end
        self._reports_success = False  # some episode's last info held is_success: report it from then on
        self._discrete = isinstance(act_space, gym.spaces.Discrete)
        # MultiDiscrete / MultiBinary: each copy gets its row of the [N, k] integer actions, in the space's dtype
        self._multi = isinstance(act_space, (gym.spaces.MultiDiscrete, gym.spaces.MultiBinary))
        # Step the base env directly when gym.make added only its standard wrappers: the time
        # limit is then kept here (same rule as TimeLimit: truncate once elapsed >= max steps),
        # which removes three Python wrapper calls per env step. Reset still goes through them.
        self._fast = [_peel_standard_wrappers(e) for e in self.envs]
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        if self._multi:
            self._act_dtype = act_space.dtype
        elif not self._discrete:
            self._low, self._high = act_space.low, act_space.high

    def reset(self, seed: int | None = None) -> Tensor:
        for i, e in enumerate(self.envs):
            o, _ = e.reset(seed=None if seed is None else seed + i)
            self._elapsed[i] = 0
            # seed the action space too, so anything sampling from it is reproducible
            e.action_space.seed(None if seed is None else seed + i)
            self._obs[i] = o if self._to_flat is None else self._to_flat(o)
        self._ep_ret[:] = 0
        self._ep_len[:] = 0
        return self._to_torch(self._obs)

    def _to_torch(self, a: np.ndarray) -> Tensor:
        t = torch.from_numpy(a.copy())  # from_numpy on a fresh copy: the cheapest safe conversion
        return t if t.dtype == self.dtype and self.device.type == "cpu" else t.to(self.device, self.dtype)

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Any]]:
        acts = actions.detach().cpu().numpy()
        if self._multi:
            acts = acts.astype(self._act_dtype, copy=False)
        elif not self._discrete:
            acts = np.clip(acts, self._low, self._high)
        self._elapsed += 1
        flat = self._to_flat
        for i, e in enumerate(self.envs):
            a = int(acts[i]) if self._discrete else acts[i]
            fast = self._fast[i]
            if fast is None:
                o, r, te, tr, inf = e.step(a)
            else:
                o, r, te, tr, inf = fast[0].step(a)
                tr = tr or (fast[1] is not None and self._elapsed[i] >= fast[1])
            self._rew[i] = r
            self._term[i] = te
            self._trunc[i] = tr
            if te or tr:
                ok = inf.get("is_success") if isinstance(inf, dict) else None
                self._success[i] = np.nan if ok is None else float(ok)
                self._reports_success = self._reports_success or ok is not None
                self._final[i] = o if flat is None else flat(o)
                o, _ = e.reset()
                self._elapsed[i] = 0
            self._obs[i] = o if flat is None else flat(o)
        self._ep_ret += self._rew
        self._ep_len += 1
        done = self._term | self._trunc
        info = _episode_end_info(self, done) if done.any() else {}
        return (
            self._to_torch(self._obs),
            self._to_torch(self._rew.astype(np.float32)),
            torch.from_numpy(self._term.copy()).to(self.device),
            torch.from_numpy(self._trunc.copy()).to(self.device),
            info,
        )

    # -- exact resume: the state of each copy where the env exposes it --
    def state_dict(self) -> dict[str, Any]:
        """Per-copy simulator state, RNG state and time-limit counter (classic control and MuJoCo)."""
        copies = []
        for i, e in enumerate(self.envs):
            u = e.unwrapped
            elapsed = int(self._elapsed[i]) if self._fast[i] is not None else _elapsed(e)
            c: dict[str, Any] = {"rng": _rng_state(u.np_random), "elapsed": elapsed}
            if hasattr(u, "data") and hasattr(u, "set_state"):  # MuJoCo
                c["qpos"] = torch.as_tensor(np.array(u.data.qpos))
                c["qvel"] = torch.as_tensor(np.array(u.data.qvel))
                c["time"] = float(u.data.time)
            elif isinstance(getattr(u, "state", None), (np.ndarray, tuple, list)):
                c["state"] = torch.as_tensor(np.asarray(u.state, dtype=np.float64))
                if hasattr(u, "steps_beyond_terminated"):
                    c["steps_beyond_terminated"] = u.steps_beyond_terminated
            else:
                return {"supported": False}
            copies.append(c)
        return {
            "supported": True,
            "copies": copies,
            "obs": torch.as_tensor(self._obs.copy()),
            "ep_ret": torch.as_tensor(self._ep_ret.copy()),
            "ep_len": torch.as_tensor(self._ep_len.copy()),
        }

    def load_state_dict(self, state: dict[str, Any]) -> bool:
        """Restore what :meth:`state_dict` saved; returns False (and warns) when it cannot."""
        if not state.get("supported") or len(state["copies"]) != self.num_envs:
            warnings.warn(
                f"{self.env_id}: environment state cannot be restored exactly; environments are reset, "
                "so the resumed run is valid but not bit-identical to an uninterrupted one",
                stacklevel=2,
            )
            return False
        for i, (e, c) in enumerate(zip(self.envs, state["copies"])):
            u = e.unwrapped
            u.np_random.bit_generator.state = _rng_from(c["rng"])
            _set_elapsed(e, c["elapsed"])
            self._elapsed[i] = c["elapsed"] or 0
            if "qpos" in c:
                u.set_state(c["qpos"].numpy(), c["qvel"].numpy())
                u.data.time = c["time"]
            else:
                s = c["state"].numpy()
                u.state = s if isinstance(u.state, np.ndarray) else tuple(s)
                if "steps_beyond_terminated" in c:
                    u.steps_beyond_terminated = c["steps_beyond_terminated"]
        self._obs[:] = state["obs"].numpy()
        self._ep_ret[:] = state["ep_ret"].numpy()
        self._ep_len[:] = state["ep_len"].numpy()
        return True

    def current_obs(self) -> Tensor:
        return self._to_torch(self._obs)

    def render(self, index: int = 0) -> np.ndarray | None:
        return self.envs[index].render()

    def close(self) -> None:
        for e in self.envs:
            e.close()


_STANDARD_WRAPPERS = (gym.wrappers.TimeLimit, gym.wrappers.OrderEnforcing, gym.wrappers.PassiveEnvChecker)


def _peel_standard_wrappers(env: gym.Env) -> tuple[gym.Env, int | None] | None:
    """``(base env, max episode steps)`` if ``env`` is only gym.make's standard wrappers, else None.

    The env checker and order enforcement act on the first calls only (reset still goes through
    them); any other wrapper (user or registry supplied) keeps the full wrapped step.
    """
    max_steps = None
    e = env
    while isinstance(e, gym.Wrapper):
        if not isinstance(e, _STANDARD_WRAPPERS) or type(e) not in _STANDARD_WRAPPERS:
            return None
        if isinstance(e, gym.wrappers.TimeLimit):
            max_steps = e._max_episode_steps
        e = e.env
    return e, max_steps


def _rng_state(rng: np.random.Generator) -> dict[str, Any]:
    s = rng.bit_generator.state
    # PCG64 state holds ints beyond 64 bits: store them as strings, allowed by weights_only loading
    return {"bit_generator": s["bit_generator"], "state": {k: str(v) for k, v in s["state"].items()},
            "has_uint32": s["has_uint32"], "uinteger": s["uinteger"]}


def _rng_from(d: dict[str, Any]) -> dict[str, Any]:
    return {"bit_generator": d["bit_generator"], "state": {k: int(v) for k, v in d["state"].items()},
            "has_uint32": d["has_uint32"], "uinteger": d["uinteger"]}


def _elapsed(env: gym.Env) -> int | None:
    e = env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, gym.wrappers.TimeLimit):
            return int(e._elapsed_steps) if e._elapsed_steps is not None else None
        e = e.env
    return None


def _set_elapsed(env: gym.Env, n: int | None) -> None:
    e = env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, gym.wrappers.TimeLimit):
            e._elapsed_steps = n
            return
        e = e.env
