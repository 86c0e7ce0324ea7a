"""Datasets on disk: round trip, aggregation, and one clear line for a damaged or mismatched file."""

import json

import numpy as np
import pytest
import torch

from reciperl.envs.registry import make_vec_env
from reciperl.experts.lqr import CartPoleLQR
from reciperl.imitation.collect import collect_round
from reciperl.imitation.dataset import ARRAYS, DatasetError, load_dataset


def _data(round_index=0, seed=0):
    env = make_vec_env("reciperl/CartPole-v1", 2)
    d, _ = collect_round(env, CartPoleLQR(), None, 1.0, 1, torch.Generator(), round_index=round_index, seed=seed,
                         label_budget=300)
    d.provenance.update({"expert": "lqr", "env_id": "reciperl/CartPole-v1"})
    return d


def test_round_trip_with_provenance_readable_by_plain_numpy(tmp_path):
    d = _data()
    path = d.save(tmp_path / "d.npz")
    with np.load(path) as z:  # an open format: numpy alone reads it
        assert sorted(z.files) == sorted(ARRAYS) and z["obs"].shape == (300, 4)
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["expert"] == "lqr" and meta["labels"] == 300 and meta["labels_per_round"] == {"0": 300}
    back = load_dataset(path, env_id="reciperl/CartPole-v1", observation_dim=4)
    for k in ARRAYS:
        assert torch.equal(getattr(back, k), getattr(d, k)), k


def test_aggregation_adds_up_and_keeps_episode_ids_unique():
    a, b = _data(0), _data(1, seed=1)
    ab = a.extend(b)
    assert len(ab) == len(a) + len(b)
    assert ab.labels_per_round() == {0: len(a), 1: len(b)}
    assert ab.num_episodes == a.num_episodes + b.num_episodes


def test_damaged_missing_and_mismatched_datasets_give_one_line(tmp_path):
    path = _data().save(tmp_path / "d.npz")
    with pytest.raises(DatasetError, match="was recorded on reciperl/CartPole-v1, not Pendulum-v1"):
        load_dataset(path, env_id="Pendulum-v1")
    with pytest.raises(DatasetError, match="4-value observations but the env has 3"):
        load_dataset(path, observation_dim=3)
    with pytest.raises(DatasetError, match="does not exist; record one"):
        load_dataset(tmp_path / "none.npz")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DatasetError, match="damaged") as e:
        load_dataset(path)
    assert "\n" not in str(e.value)
    np.savez(tmp_path / "other.npz", obs=np.zeros((3, 4), np.float32))
    with pytest.raises(DatasetError, match="lacks the arrays"):
        load_dataset(tmp_path / "other.npz")
    arrays = {k: np.zeros((3,) + ((4,) if k == "obs" else ()), np.float32) for k in ARRAYS}
    arrays["round"] = np.zeros(2, np.int64)
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(DatasetError, match="inconsistent"):
        load_dataset(tmp_path / "short.npz")
    (tmp_path / "short.json").write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        load_dataset(tmp_path / "short.npz")


def test_a_saved_dataset_follows_the_umask(tmp_path):
    import os

    from reciperl.io.checkpoint import file_mode

    d, _ = collect_round(make_vec_env("reciperl/CartPole-v1", 1), CartPoleLQR(), None, 1.0, 1, torch.Generator())
    old = os.umask(0o022)
    try:
        path = d.save(tmp_path / "d.npz")
        assert (path.stat().st_mode & 0o777) == file_mode() == 0o644
        assert (path.with_suffix(".json").stat().st_mode & 0o777) == 0o644
    finally:
        os.umask(old)
