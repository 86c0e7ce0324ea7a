"""A Gymnasium vector env (``SyncVectorEnv``, ``AsyncVectorEnv``, ``gym.make_vec``) behind the torch VecEnv protocol.

reciperl's learners need same-step auto-reset: the step that ends an episode returns the first
observation of the next one, and the finished episode's last observation as ``info["final_obs"]``
(:mod:`reciperl.envs.vector`). Gymnasium's vector envs say how they reset in
``metadata["autoreset_mode"]``; each mode is converted here so that every sub-env plays exactly the
episodes the unvectorised env plays under :class:`~reciperl.envs.gym_adapter.GymVecEnv` (same seeds,
same actions: same observations, rewards, ends and returns):

- ``SAME_STEP`` is the protocol already: the returned obs is the reset obs, the terminal obs is in
  ``info["final_obs"]`` (an object array, one entry per finished sub-env) and the terminal step's
  own info in ``info["final_info"]``.
- ``NEXT_STEP`` (Gymnasium's default) returns the terminal obs and resets the sub-env on the *next*
  ``step``, ignoring its action. Here the terminal obs is kept as ``final_obs`` and the finished
  sub-envs are reset at once, in the same call, by ``reset(options={"reset_mask": done})``. Both
  ``SyncVectorEnv`` and ``AsyncVectorEnv`` accept a mask in every mode and clear their pending
  auto-reset for the masked sub-envs, so the ignored step never happens and the learner's next
  action is played. (The other way, stepping once more, would also step the sub-envs that did not
  finish.) The masked reset is ``env.reset(seed=None)``, the unvectorised env's own auto-reset.
- ``DISABLED`` never resets by itself: the finished sub-envs are reset with the same mask.

A mask needs a Sync or Async vector env underneath (vector wrappers pass it on). A native vector env
(``gym.make_vec`` without ``vectorization_mode``, e.g. Gymnasium's ``CartPoleVectorEnv``) resets
all its rows on any reset, so in the modes that need a mask it is refused with the fix; one in
``SAME_STEP`` mode (reciperl's own ids through ``gym.make_vec``) needs no mask and is accepted.
``AsyncVectorEnv(shared_memory=False)`` in ``NEXT_STEP`` mode is refused too: its workers clear a
pending auto-reset on reset only when they write shared memory, so the masked sub-env would still
skip its next action.

``reset(seed)`` seeds sub-env i with ``seed + i`` (Gymnasium's rule for an int seed, and
GymVecEnv's). The vector env's state cannot be saved: :meth:`state_dict` says so and a resumed run
resets the env (valid, not bit-identical), as for any env GymVecEnv cannot save.

:func:`vector_env_factory` is what ``env=`` makes of a vector env: a ``num_envs -> VecEnv`` factory
whose first call (training) must ask for the vector env's own size and gets the adapter; later calls
(evaluation copies, of any size) build fresh copies (:func:`copy_factory`), never reusing the
stepped instance.
"""

from __future__ import annotations

import warnings
import weakref
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.envs.flat_obs import flat_observation
from reciperl.envs.gym_adapter import EnvError, GymVecEnv, _episode_end_info, check_action_space

AutoresetMode = gym.vector.AutoresetMode


def vector_env_id(vec: gym.vector.VectorEnv) -> str:
    """How logs and checkpoints name a vector env: its sub-env's registered id where it has one."""
    if vec.spec is not None:
        return vec.spec.id
    try:  # a hand-built Sync/Async env has no spec of its own; its sub-envs may (get_attr reaches Async workers)
        spec = vec.get_attr("spec")[0]
    except Exception:  # noqa: BLE001 - a vector env without get_attr or sub-env specs: name its class
        spec = None
    return spec.id if spec is not None else type(vec.unwrapped).__name__


def _masks_resets(vec: gym.vector.VectorEnv) -> bool:
    """Whether ``reset(options={"reset_mask": m})`` resets only the masked sub-envs (Sync and Async do)."""
    return isinstance(vec.unwrapped, (gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv))


class GymVectorAdapter:
    """A Gymnasium vector env with same-step auto-reset, episode statistics and torch tensors."""

    def __init__(self, vec: gym.vector.VectorEnv, device: str | torch.device = "cpu",
                 dtype: torch.dtype = torch.float32) -> None:
        self.vec = vec
        self.env_id = vector_env_id(vec)
        self.num_envs = int(vec.num_envs)
        self.device = torch.device(device)
        self.dtype = dtype
        mode = vec.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)  # older vector envs: Gymnasium's default
        self.autoreset_mode = mode if isinstance(mode, AutoresetMode) else AutoresetMode(mode)
        name = f"{self.env_id} ({type(vec).__name__}, autoreset_mode={self.autoreset_mode.name})"
        if self.autoreset_mode != AutoresetMode.SAME_STEP and not _masks_resets(vec):
            ident = vec.spec.id if vec.spec is not None else "ID"
            raise EnvError(f"{name} cannot reset one sub-env alone (reset_mask), which its autoreset mode needs: pass "
                           f"gym.make_vec({ident!r}, num_envs={self.num_envs}, vectorization_mode='sync') or env={ident!r} "
                           f"with rollout.num_envs={self.num_envs}")
        unwrapped = vec.unwrapped
        if (self.autoreset_mode == AutoresetMode.NEXT_STEP and isinstance(unwrapped, gym.vector.AsyncVectorEnv)
                and not unwrapped.shared_memory):
            raise EnvError(f"{name} with shared_memory=False skips an action after a masked reset: "
                           "build it with shared_memory=True or autoreset_mode=SAME_STEP")
        # a Dict observation becomes one flat Box, an image its flat channel-first vector: as in GymVecEnv
        self.flat = flat_observation(vec.single_observation_space, self.env_id)
        self.image_observation = self.flat.image
        self.obs_layout: dict[str, slice] = dict(self.flat.layout)
        self.obs_shapes: dict[str, tuple[int, ...]] = dict(self.flat.shapes)
        space = self.flat.space
        self.single_observation_space = space
        self.single_action_space = act = vec.single_action_space
        check_action_space(act, self.env_id)
        self.obs_shape = space.shape
        self._discrete = isinstance(act, gym.spaces.Discrete)
        self._multi = isinstance(act, (gym.spaces.MultiDiscrete, gym.spaces.MultiBinary))
        self._act_dtype = act.dtype
        n = self.num_envs
        self._obs = np.zeros((n, *space.shape), dtype=np.float32)
        self._final = np.zeros_like(self._obs)  # the rows of finished episodes (valid at the done indices)
        self._ep_ret = np.zeros(n, dtype=np.float64)
        self._ep_len = np.zeros(n, dtype=np.int64)
        self._success = np.full(n, np.nan)  # info["is_success"] at each sub-env's last episode end
        self._reports_success = False

    def _flat(self, obs: Any) -> np.ndarray:
        """``[N, D]`` float32 rows of a batched observation."""
        return self.flat.rows(obs, self.vec.observation_space, self.num_envs)

    def _to_torch(self, a: np.ndarray) -> Tensor:
        t = torch.from_numpy(a.copy())
        return t if t.dtype == self.dtype and self.device.type == "cpu" else t.to(self.device, self.dtype)

    def reset(self, seed: int | list[int | None] | None = None) -> Tensor:
        obs, _ = self.vec.reset(seed=seed)  # an int seed: sub-env i gets seed + i
        if isinstance(seed, int):  # as GymVecEnv: anything sampling from the action spaces is reproducible
            self.vec.action_space.seed(seed)
        self._obs[:] = self._flat(obs)
        self._ep_ret[:] = 0
        self._ep_len[:] = 0
        return self._to_torch(self._obs)

    def _actions(self, actions: Tensor) -> np.ndarray:
        acts = actions.detach().cpu().numpy()
        if self._discrete or self._multi:
            return acts.astype(self._act_dtype, copy=False)
        space = self.single_action_space
        return np.clip(acts, space.low, space.high).astype(self._act_dtype, copy=False)

    def step(self, actions: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[str, Any]]:
        obs, rew, term, trunc, infos = self.vec.step(self._actions(actions))
        term = np.asarray(term, dtype=bool)
        trunc = np.asarray(trunc, dtype=bool)
        rew = np.asarray(rew, dtype=np.float64)
        done = term | trunc
        ended = bool(done.any())
        if ended and self.autoreset_mode == AutoresetMode.SAME_STEP:
            for i in np.flatnonzero(done):
                self._final[i] = self.flat.one(infos["final_obs"][i])
            self._record_success(infos.get("final_info", {}), done)  # the terminal step's info; the top level is the reset's
            self._obs[:] = self._flat(obs)
        elif ended:  # NEXT_STEP / DISABLED: obs holds the terminal rows; reset those sub-envs now, not on the next step
            self._obs[:] = self._flat(obs)
            self._final[done] = self._obs[done]
            self._record_success(infos, done)
            reset_obs, _ = self.vec.reset(options={"reset_mask": done.copy()})
            self._obs[done] = self._flat(reset_obs)[done]  # the other rows of a masked reset are unchanged
        else:
            self._obs[:] = self._flat(obs)
        self._ep_ret += rew
        self._ep_len += 1
        info = _episode_end_info(self, done) if ended else {}  # episode keys only where some episode ended
        return (
            self._to_torch(self._obs),
            self._to_torch(rew.astype(np.float32)),
            torch.from_numpy(term.copy()).to(self.device),
            torch.from_numpy(trunc.copy()).to(self.device),
            info,
        )

    def _record_success(self, infos: dict[str, Any], done: np.ndarray) -> None:
        """``is_success`` of each finished episode from the batched info (``_is_success`` masks who has it)."""
        has = np.asarray(infos.get("_is_success", np.zeros(self.num_envs, dtype=bool)), dtype=bool)
        values = infos.get("is_success")
        for i in np.flatnonzero(done):
            self._success[i] = float(values[i]) if has[i] else np.nan
        self._reports_success = self._reports_success or bool((has & done).any())

    def state_dict(self) -> dict[str, Any]:
        """A vector env's sub-envs (in other processes, for Async) cannot be saved: a resume resets them."""
        return {"supported": False}

    def load_state_dict(self, state: dict[str, Any]) -> bool:
        warnings.warn(f"{self.env_id}: a vector env's state cannot be restored exactly; environments are reset, "
                      "so the resumed run is valid but not bit-identical to an uninterrupted one", stacklevel=2)
        return False

    def current_obs(self) -> Tensor:
        return self._to_torch(self._obs)

    def render(self, index: int = 0) -> np.ndarray | None:
        frames = self.vec.render()  # Sync and Async render every sub-env (a tuple of frames)
        if isinstance(frames, (tuple, list)):
            return frames[index] if len(frames) > index else None
        return frames

    def close(self) -> None:
        self.vec.close()


def copy_factory(vec: gym.vector.VectorEnv, device: str = "cpu") -> Callable[[int], Any]:
    """``num_envs -> VecEnv`` of fresh copies of a vector env's sub-env (evaluation, of any size).

    From the vector env's own sub-env constructor where it keeps it (Sync and Async: ``env_fns``, the
    user's wrappers included), else from its registered id (a native id: the batched env itself).
    Vector wrappers (``gymnasium.wrappers.vector``) act on the batch and are not part of the copies.
    """
    fns = getattr(vec.unwrapped, "env_fns", None)
    spec = vec.spec

    def copies(n: int) -> Any:
        if fns:
            env = GymVecEnv(fns[0], n, device=device)
            env.env_id = vector_env_id(vec)  # the constructor is often a lambda: name the env, not "<lambda>"
            return env
        if spec is not None:
            from reciperl.envs.registry import make_vec_env

            return make_vec_env(spec.id, n, device=device)
        raise EnvError(f"{vector_env_id(vec)}: evaluation needs fresh copies of a sub-env, and this vector env keeps "
                       "neither its constructor nor a registered id: pass env= a gym.Env factory or an env id instead")

    return copies


#: the vector envs already handed out as a training env (by any factory: a warm start makes two)
_HANDED_OUT: weakref.WeakSet[gym.vector.VectorEnv] = weakref.WeakSet()


def vector_env_factory(vec: gym.vector.VectorEnv, device: str = "cpu") -> Callable[[int], Any]:
    """``num_envs -> VecEnv`` over a vector env: the first call (training) gets the vector env itself and
    must ask for its size; every later call, of this factory or another over the same instance (a
    warm start's second phase, evaluation), gets fresh copies, never the stepped instance."""
    adapter = GymVectorAdapter(vec, device=device)  # refuse an unusable vector env now, before any run starts
    copies = copy_factory(vec, device)

    def make(n: int) -> Any:
        if vec in _HANDED_OUT:
            return copies(n)
        if n != adapter.num_envs:
            k = adapter.num_envs
            raise EnvError(f"env= is a vector env of {k} sub-envs but rollout.num_envs is {n}: set rollout.num_envs={k} "
                           f"(--set rollout.num_envs={k}, or overrides=['rollout.num_envs={k}'])")
        _HANDED_OUT.add(vec)
        return adapter

    return make


__all__ = ["GymVectorAdapter", "vector_env_factory", "copy_factory", "vector_env_id"]
