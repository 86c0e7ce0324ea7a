"""``reciperl infoplane``: a run directory with the table, the test stage and the figures."""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np
import pytest

from reciperl.cli.infoplane import add_parser

FAST = ["--steps", "256", "--set", "rollout.steps_per_env=128", "--set", "update.epochs=2", "--probe", "64", "--no-progress"]


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _cli(argv):
    p = argparse.ArgumentParser(prog="reciperl")
    sub = p.add_subparsers(dest="command", required=True)
    add_parser(sub)
    a = p.parse_args(argv)
    return a.func(a)


def test_infoplane_writes_the_run_directory(tmp_path, capsys):
    assert _cli(["infoplane", "--seed", "1", "--runs-dir", str(tmp_path), "--name", "ip", "--no-figures"] + FAST) == 0
    out = capsys.readouterr().out
    assert "| trained on " in out and "CartPole-v1" in out and "ms/step" in out
    run = tmp_path / "ip"
    for f in ("recipe.yaml", "metrics.csv", "infoplane.csv", "infoplane.json", "test_stage.npz", "checkpoints/last.pt"):
        assert (run / f).exists(), f
    assert not (run / "figures").exists()  # tests/analysis/test_figures.py draws them
    meta = json.loads((run / "infoplane.json").read_text())
    rows = _read(run / "infoplane.csv")
    assert len(rows) == 4 and rows[0]["N"] == "64" and rows[0]["estimator"] == "ksg"
    assert rows[0]["estimator_name"] == "ksg" and meta["estimator_name"] == "ksg" and meta["zscore"] is False
    assert meta["train_env"] == "CartPole-v1" and meta["seed"] == 1 and meta["probe_N"] == 64
    with np.load(run / "test_stage.npz") as z:
        assert z["returns"].shape == (3, 100) and z["seeds"][99] == "573147844013817084101"


def test_the_command_draws_its_figures_with_the_estimator_in_their_title(tmp_path, monkeypatch):
    # every other test here passes --no-figures; this one runs the command's own figure step
    import reciperl.analysis.figures as figures

    # (the drawing itself is tests/analysis/test_figures.py's: here only the call and its title)
    titles = []
    monkeypatch.setattr(figures, "make_figures", lambda run_dir, title="": titles.append((run_dir, title)) or [])
    assert _cli(["infoplane", "--runs-dir", str(tmp_path), "--name", "f", "--no-test-stage", "--compare", "mixed-z"] + FAST) == 0
    assert titles == [(tmp_path / "f", "infoplane-ppo, CartPole-v1, seed 0, 256 steps, estimator ksg")]


def test_options_reach_the_recorder(tmp_path):
    assert _cli(["infoplane", "--runs-dir", str(tmp_path), "--name", "b", "--estimator", "binning", "--no-test-stage",
                 "--no-figures", "--probe", "0"] + FAST[:-3] + ["--no-progress"]) == 0
    run = tmp_path / "b"
    rows = _read(run / "infoplane.csv")
    assert rows[0]["estimator"] == "binning" and rows[0]["probe_N"] == "0"
    assert not (run / "test_stage.npz").exists() and not (run / "figures").exists()
    assert _cli(["infoplane", "--runs-dir", str(tmp_path), "--name", "z", "--zscore", "--reference", "none",
                 "--no-test-stage", "--no-figures", "--twin", "--compare", "ksg"] + FAST) == 0
    meta = json.loads((tmp_path / "z" / "infoplane.json").read_text())
    assert meta["train_env"] == "reciperl/CartPole-v1" and meta["estimator_name"] == "ksg-z"
    assert [c["name"] for c in meta["compare"]] == ["ksg"]
    rows = _read(tmp_path / "z" / "infoplane.csv")
    assert rows[0]["zscore"] == "1" and "mi_h1_Y" not in rows[0] and rows[0]["ksg_mi_X_h1"] != rows[0]["mi_X_h1"]


def test_bad_options(tmp_path):
    with pytest.raises(SystemExit):
        _cli(["infoplane", "--estimator", "npeet"])
    with pytest.raises(SystemExit):
        _cli(["infoplane", "--zscore", "--no-zscore"])
    with pytest.raises(ValueError, match="--probe"):
        _cli(["infoplane", "--runs-dir", str(tmp_path), "--probe", "-1"] + FAST[:-3])
