"""Weights & Biases logging (``train.loggers=wandb``): a real offline run read back from its ``.wandb`` file,
the run id kept across a resume, and one-line refusals (unknown logger, wandb not installed)."""

from __future__ import annotations

import glob
import json
import struct
import sys

import numpy as np
import pytest

from reciperl.io.logging import read_metrics
from reciperl.learn.runner import Trainer
from reciperl.recipe import load_recipe
from reciperl.recipe.overrides import RecipeError

RECIPE = {"train.total_steps": 256, "rollout.num_envs": 1, "rollout.steps_per_env": 128, "network.hidden": [16],
          "train.loggers": ["wandb"]}


def wandb_records(path: str) -> list:
    """The protobuf records of a ``.wandb`` file: a 7-byte header, then LevelDB-log blocks of 32 KiB whose
    records (crc32, length, type: 1 full, 2 first, 3 middle, 4 last) hold serialised ``Record`` messages."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = open(path, "rb").read()
    assert data[:4] == b":W&B"
    out, pos, block, part = [], 7, 32768, b""
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a header is padding
            pos += block - pos % block
            continue
        _, n, kind = struct.unpack("<IHB", data[pos:pos + 7])
        payload, pos = data[pos + 7:pos + 7 + n], pos + 7 + n
        if kind == 0:
            continue
        part = payload if kind in (1, 2) else part + payload
        if kind in (1, 4):
            out.append(pb.Record.FromString(part))
    return out


def _key(item) -> str:
    return item.key or "/".join(item.nested_key)  # newer wandb files keep every key as a nested_key


def _offline(monkeypatch, tmp_path) -> None:
    for var, value in {"WANDB_MODE": "offline", "WANDB_SILENT": "true", "WANDB_CONFIG_DIR": tmp_path / "cfg",
                       "WANDB_CACHE_DIR": tmp_path / "cache", "WANDB_DATA_DIR": tmp_path / "data",
                       "WANDB_PROJECT": "reciperl-test"}.items():
        monkeypatch.setenv(var, str(value))


@pytest.mark.slow  # 8-12 s on a shared 2-core machine: wandb's import and its service process, two short runs
def test_an_offline_wandb_run_holds_the_rows_the_episodes_and_the_recipe(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    _offline(monkeypatch, tmp_path)
    run = tmp_path / "run"
    t = Trainer(load_recipe("ppo", RECIPE), "CartPole-v1", run_dir=run)
    t.learn()
    t.close_logger()
    rid = (run / "wandb_id").read_text()
    (path,) = glob.glob(str(run / "wandb" / f"offline-run-*-{rid}" / f"run-{rid}.wandb"))
    recs = wandb_records(path)
    rows = [{_key(i): json.loads(i.value_json) for i in r.history.item} for r in recs if r.WhichOneof("record_type") == "history"]
    iters = [r for r in rows if "charts/SPS" in r]
    csv = read_metrics(run / "metrics.csv")
    assert [r["global_step"] for r in iters] == [r["global_step"] for r in csv] == [128, 256]
    for w, c in zip(iters, csv):  # the CSV's values under CleanRL's / SB3's names
        assert w["losses/policy_loss"] == pytest.approx(c["losses/policy"])
        assert w["losses/value_loss"] == pytest.approx(c["losses/value"])
        assert w["rollout/ep_rew_mean"] == pytest.approx(c["charts/episodic_return"])
    eps = [r for r in rows if "charts/episodic_return" in r]
    assert len(eps) == t.episodes > 3
    # one env copy, CartPole's reward 1 per step: episode j ends at step len_1 + ... + len_j
    assert [r["global_step"] for r in eps] == list(np.cumsum([int(r["charts/episodic_length"]) for r in eps]))
    assert [r["charts/episodic_return"] for r in eps] == [r["charts/episodic_length"] for r in eps]
    config = {_key(i): json.loads(i.value_json) for r in recs if r.WhichOneof("record_type") == "config" for i in r.config.update}
    assert config["lr.lr"] == pytest.approx(t.recipe.lr.lr) and config["train.loggers"] == ["wandb"]
    assert not (run / "events.out.tfevents").exists() and not glob.glob(str(run / "events.out.tfevents*"))  # no TensorBoard asked for

    # a resumed run continues the same W&B run (its id is kept in the run directory)
    again = Trainer.from_checkpoint(run / "checkpoints" / "last.pt", run_dir=run)
    again.learn(384)
    again.close_logger()
    assert (run / "wandb_id").read_text() == rid
    assert len(glob.glob(str(run / "wandb" / f"offline-run-*-{rid}"))) >= 1
    assert not glob.glob(str(run / "wandb" / "offline-run-*")) or all(p.endswith(rid) for p in glob.glob(str(run / "wandb" / "offline-run-*")))


def test_unknown_loggers_and_a_missing_wandb_are_one_line_errors(tmp_path, monkeypatch, capsys):
    with pytest.raises(RecipeError, match="train.loggers=.*'board'.*choose from tensorboard, wandb"):
        load_recipe("ppo", {"train.loggers": ["board"]})
    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb now raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'reciperl\[wandb\]'"):
        Trainer(load_recipe("ppo", RECIPE), "CartPole-v1", run_dir=tmp_path / "run")
    from reciperl.cli import main

    code = main(["train", "ppo", "--env", "CartPole-v1", "--steps", "64", "--runs-dir", str(tmp_path / "runs"),
                 "--set", "train.loggers=wandb", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "reciperl[wandb]" in err[0]
    assert not list((tmp_path / "runs").glob("*"))  # refused before anything was trained: no run directory left
    assert load_recipe("ppo", {"train.loggers": ""}).train.loggers == ()  # the CSV alone
