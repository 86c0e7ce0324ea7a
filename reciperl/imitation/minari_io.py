"""Minari datasets (the Farama Foundation's format for offline RL and imitation data) beside the npz format.

* :func:`record_minari` records an expert's episodes as a Minari dataset: whole transitions
  (``observations`` with the final one, ``actions``, ``rewards``, ``terminations``, ``truncations``)
  and the env's spec, so Minari (``minari.load_dataset(id).recover_environment()``) and any
  library that reads Minari can use them. ``reciperl collect --minari ID`` calls it.
* :func:`load_minari` reads a local Minari dataset as a :class:`~reciperl.imitation.dataset.Dataset`
  for behaviour cloning: every step's observation labelled with the action taken there (round 0,
  β = 1, the expert acting). ``reciperl imitate bc --dataset minari:ID`` and ``dataset="minari:ID"`` of
  :func:`reciperl.train` call it through :func:`~reciperl.imitation.dataset.load_dataset`.

DAgger's own datasets are labelled states, not trajectories (the mixture acts, the expert labels, no
rewards are kept), so they stay in the npz format. Minari is the ``minari`` extra
(``pip install 'reciperl[minari]'``); datasets live under ``$MINARI_DATASETS_PATH`` (default
``~/.minari/datasets``). Writing goes through ``minari.create_dataset_from_buffers``, which needs
neither jax nor a ``DataCollector`` wrapper.
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.imitation.dataset import Dataset, DatasetError

#: the prefix that names a Minari dataset where a dataset path is expected
MINARI_PREFIX = "minari:"


def _minari() -> Any:
    try:
        import minari
    except ImportError:
        raise DatasetError("Minari datasets need the minari extra: pip install 'reciperl[minari]'") from None
    return minari


def record_minari(expert: Callable[[Tensor], Tensor], env_id: str, episodes: int, dataset_id: str, seed: int = 0,
                  algorithm_name: str = "", author: str = "", description: str = "") -> Any:
    """Record ``episodes`` whole episodes of ``expert`` (a batch-of-observations -> actions policy) on one copy of
    the Gymnasium env ``env_id`` (episode ``k`` reset with ``seed + k``) as the local Minari dataset
    ``dataset_id`` (``namespace/name-vN``); returns the ``minari.MinariDataset``.

    The env is stepped through reciperl's Gym adapter, so the recorded observations are what reciperl's
    policies take (a Dict observation flattened, an image as its flat channel-first vector) and the
    dataset's ``observation_space`` says so.
    """
    minari = _minari()
    from minari.data_collector.episode_buffer import EpisodeBuffer

    from reciperl.envs.gym_adapter import GymVecEnv

    if episodes < 1:
        raise ValueError(f"episodes={episodes} must be >= 1")
    if dataset_id in minari.list_local_datasets():
        raise DatasetError(f"the Minari dataset {dataset_id} exists; pick another id or delete it (minari delete {dataset_id})")
    env = GymVecEnv(env_id, 1)
    buffers = []
    try:
        for k in range(episodes):
            obs = env.reset(seed=seed + k)
            o, a, r, te, tr = [obs[0].numpy().copy()], [], [], [], []
            while True:
                with torch.no_grad():
                    act = expert(obs)
                obs, rew, term, trunc, info = env.step(act)
                step_action = act[0].cpu().numpy().copy()
                if isinstance(env.single_action_space, gym.spaces.Box):  # what the env received: the adapter clips
                    step_action = np.clip(step_action, env.single_action_space.low, env.single_action_space.high)
                a.append(step_action)
                r.append(float(rew[0]))
                te.append(bool(term[0]))
                tr.append(bool(trunc[0]))
                if te[-1] or tr[-1]:
                    o.append(info["final_obs"][0].numpy().copy())
                    break
                o.append(obs[0].numpy().copy())
            buffers.append(EpisodeBuffer(id=k, seed=seed + k, observations=np.stack(o), actions=np.stack(a),
                                         rewards=np.asarray(r, np.float64), terminations=np.asarray(te),
                                         truncations=np.asarray(tr), infos={}))
        spec = env.envs[0].spec
        return minari.create_dataset_from_buffers(
            dataset_id, buffers, env=spec if spec is not None else None,
            observation_space=env.single_observation_space, action_space=env.single_action_space,
            algorithm_name=algorithm_name or None, author=author or "reciperl", author_email="n/a",
            description=description or f"{episodes} episodes of {algorithm_name or 'an expert'} on {env_id}, recorded by reciperl",
            code_permalink="n/a")
    finally:
        env.close()


def load_minari(dataset_id: str, env_id: str | None = None, observation_dim: int | None = None) -> Dataset:
    """The local Minari dataset ``dataset_id`` as a BC dataset (see the module docstring); ``env_id`` /
    ``observation_dim`` check that it fits the env, as :func:`~reciperl.imitation.dataset.load_dataset` does."""
    minari = _minari()
    try:
        ds = minari.load_dataset(dataset_id, download=False)
    except Exception as e:  # minari raises FileNotFoundError, ValueError or its own errors for a missing id
        have = ", ".join(sorted(minari.list_local_datasets())) or "none"
        raise DatasetError(f"no local Minari dataset {dataset_id} ({type(e).__name__}); local datasets: {have}; "
                           "record one with `reciperl collect --expert EXPERT --env ID --minari NAMESPACE/NAME-v0`") from None
    obs_space, act_space = ds.observation_space, ds.action_space
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise DatasetError(f"Minari dataset {dataset_id} has observations {obs_space}; BC here reads flat (1-D) Box observations")
    discrete = isinstance(act_space, (gym.spaces.Discrete, gym.spaces.MultiDiscrete, gym.spaces.MultiBinary))
    if not discrete and not isinstance(act_space, gym.spaces.Box):
        raise DatasetError(f"Minari dataset {dataset_id} has actions {act_space}; supported: Discrete, MultiDiscrete, MultiBinary, Box")
    obs, act, start, episode = [], [], [], []
    for ep in ds.iterate_episodes():
        n = len(ep.actions)
        if n == 0:
            continue
        obs.append(np.asarray(ep.observations[:n], np.float32))  # the state each action was taken in
        act.append(np.asarray(ep.actions))
        s = np.zeros(n, bool)
        s[0] = True
        start.append(s)
        episode.append(np.full(n, int(ep.id), np.int64))
    if not obs:
        raise DatasetError(f"Minari dataset {dataset_id} holds no steps")
    o = torch.from_numpy(np.concatenate(obs))
    if not torch.isfinite(o).all():
        raise DatasetError(f"Minari dataset {dataset_id} holds NaN/inf observations")
    a = torch.from_numpy(np.concatenate(act)).to(torch.int64 if discrete else torch.float32)
    recorded_on = ds.spec.env_spec.id if ds.spec.env_spec is not None else None
    if env_id is not None and recorded_on not in (None, env_id):
        raise DatasetError(f"Minari dataset {dataset_id} was recorded on {recorded_on}, not {env_id}; pass --env {recorded_on}")
    if observation_dim is not None and o.shape[1] != observation_dim:
        raise DatasetError(f"Minari dataset {dataset_id} holds {o.shape[1]}-value observations but the env has {observation_dim}")
    n = o.shape[0]
    provenance = {"expert": f"{MINARI_PREFIX}{dataset_id}", "env_id": recorded_on, "env_options": {},
                  "observation_dim": int(o.shape[1]), "action_space": str(act_space), "minari_dataset": dataset_id,
                  "algorithm": (ds.storage.metadata or {}).get("algorithm_name")}
    return Dataset(obs=o, expert_actions=a, learner_actions=a.clone(), expert_acted=torch.ones(n, dtype=torch.bool),
                   episode_start=torch.from_numpy(np.concatenate(start)), episode=torch.from_numpy(np.concatenate(episode)),
                   env_index=torch.zeros(n, dtype=torch.int64), round=torch.zeros(n, dtype=torch.int64),
                   beta=torch.ones(n, dtype=torch.float32), provenance=provenance)


__all__ = ["MINARI_PREFIX", "load_minari", "record_minari"]
