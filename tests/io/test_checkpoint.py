"""Checkpoints: safe loading, and one clear error for every kind of bad file."""

import os
import pickle

import pytest
import torch

from reciperl.io.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from reciperl.learn.runner import Trainer
from reciperl.recipe import load_recipe


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    t = Trainer(load_recipe("ppo", ["rollout.num_envs=2", "rollout.steps_per_env=32", "train.total_steps=64"]), "CartPole-v1")
    t.learn()
    return t.save(tmp_path_factory.mktemp("ck") / "good.pt")


def test_round_trip(good):
    sd = load_checkpoint(good)
    assert sd["format"] == "reciperl-checkpoint" and sd["runner"]["counters"]["global_step"] == 64
    assert "recipe" in sd and "rng" in sd["runner"] and "optimizer" in sd["learner"] and "env" in sd["runner"]


class Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /tmp/reciperl-pwned",))


def test_malicious_pickle_is_refused_not_executed(tmp_path):
    p = tmp_path / "evil.pt"
    torch.save({"format": "reciperl-checkpoint", "x": Evil()}, p)
    with pytest.raises(CheckpointError, match="refused by the safe loader"):
        load_checkpoint(p)
    assert not os.path.exists("/tmp/reciperl-pwned")


def test_plain_pickle_file(tmp_path):
    p = tmp_path / "plain.pkl"
    p.write_bytes(pickle.dumps({"a": 1}))
    with pytest.raises(CheckpointError):
        load_checkpoint(p)


@pytest.mark.parametrize("kind", ["truncated", "garbage", "empty", "missing", "directory", "foreign", "future"])
def test_bad_files_give_one_clear_error(tmp_path, good, kind):
    p = tmp_path / f"{kind}.pt"
    data = good.read_bytes()
    if kind == "truncated":
        p.write_bytes(data[: len(data) // 2])
    elif kind == "garbage":
        p.write_bytes(b"\x00\x01not a checkpoint" * 100)
    elif kind == "empty":
        p.write_bytes(b"")
    elif kind == "directory":
        p.mkdir()
    elif kind == "foreign":
        torch.save({"weights": torch.zeros(3)}, p)
    elif kind == "future":
        save_checkpoint({}, p)
        sd = torch.load(p, weights_only=True)
        sd["format_version"] = 99
        torch.save(sd, p)
    msgs = {"truncated": "corrupt or truncated", "garbage": "corrupt or truncated", "empty": "empty",
            "missing": "does not exist", "directory": "directory", "foreign": "not a reciperl checkpoint",
            "future": "newer than this reciperl"}
    with pytest.raises(CheckpointError, match=msgs[kind]):
        load_checkpoint(p)


def test_save_is_atomic(tmp_path, good):
    p = tmp_path / "a.pt"
    save_checkpoint({"x": torch.ones(2)}, p)
    assert not (tmp_path / "a.pt.tmp").exists()


def test_mismatched_training_state_is_clear(tmp_path):
    p = save_checkpoint({"recipe": {}, "env_id": "CartPole-v1", "seed": 0}, tmp_path / "partial.pt")
    with pytest.raises(CheckpointError, match="does not match"):
        Trainer.from_checkpoint(p)
