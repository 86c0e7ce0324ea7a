"""``reciperl imitate | collect``: a normal run directory (eval, export, play, resume), datasets, clear errors."""

import json

from reciperl.cli import main

FAST = ["--set", "rollout.num_envs=1", "--set", "imitation.rounds=1", "--set", "imitation.epochs=3",
        "--set", "imitation.eval_episodes=1"]


def test_imitate_then_eval_export_play_and_resume(tmp_path, capsys):
    runs = str(tmp_path / "runs")
    assert main(["imitate", "dagger", "--expert", "lqr", "--env", "CartPole-v1", "--name", "d", "--runs-dir", runs,
                 "--no-progress", "--eval-episodes", "2"] + FAST) == 0
    out = capsys.readouterr().out
    assert "expert labels" in out and "lqr" in out and "curve.png" in out
    run = tmp_path / "runs" / "d"
    for f in ("recipe.yaml", "metrics.csv", "eval.json", "curve.png", "checkpoints/last.pt", "dataset.npz", "dataset.json"):
        assert (run / f).exists(), f
    assert main(["eval", str(run), "--episodes", "2"]) == 0
    assert json.loads((run / "eval.json").read_text())["episodes"] == 2
    assert main(["export", str(run), "--onnx"]) == 0 and (run / "policy.onnx").exists()
    assert main(["play", str(run), "--gif", str(tmp_path / "p.gif")]) == 0
    assert main(["resume", str(run), "--no-progress", "--eval-episodes", "1"]) == 0  # finished: nothing left but the evaluation
    assert "resumed imitation finished" in capsys.readouterr().out


def test_collect_then_bc_from_the_dataset(tmp_path, capsys):
    out = tmp_path / "lqr.npz"
    assert main(["collect", "--expert", "lqr", "--env", "CartPole-v1", "--episodes", "2", "--out", str(out)]) == 0
    assert "1,000" in capsys.readouterr().out
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["expert"] == "lqr" and meta["env_id"] == "CartPole-v1" and meta["labels"] == 1000
    assert main(["imitate", "bc", "--dataset", str(out), "--env", "CartPole-v1", "--name", "b", "--runs-dir",
                 str(tmp_path / "runs"), "--no-progress", "--eval-episodes", "1"] + FAST) == 0
    assert "1,000" in capsys.readouterr().out


def test_errors_are_one_line(tmp_path, capsys):
    runs = str(tmp_path / "runs")
    cases = [
        (["imitate", "dagger", "--expert", "lqr", "--env", "Pendulum-v1", "--runs-dir", runs], "Box(4,)"),
        (["imitate", "dagger", "--expert", "nobody", "--env", "CartPole-v1", "--runs-dir", runs], "neither a built-in"),
        (["imitate", "bc", "--dataset", str(tmp_path / "none.npz"), "--env", "CartPole-v1", "--runs-dir", runs], "does not exist"),
        (["imitate", "bc", "--env", "CartPole-v1", "--runs-dir", runs], "give --expert"),
        (["collect", "--expert", "hover-pd", "--env", "CartPole-v1", "--episodes", "1"], "Box(12,)"),
    ]
    for argv, words in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("error: ") and words in err and err.count("\n") == 1, (argv, err)
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())  # no empty run left behind
