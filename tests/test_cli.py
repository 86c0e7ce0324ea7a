"""The command line: train -> eval -> resume -> export -> play, recipe commands, clear errors."""

import json

import pytest

from reciperl.cli import main

FAST = ["--set", "rollout.num_envs=2", "--set", "rollout.steps_per_env=64", "--set", "update.epochs=2"]


def test_train_eval_resume_export_play(tmp_path, capsys):
    runs = str(tmp_path / "runs")
    assert main(["train", "ppo", "--env", "CartPole-v1", "--steps", "256", "--name", "r", "--runs-dir", runs,
                 "--no-progress", "--eval-episodes", "2"] + FAST) == 0
    out = capsys.readouterr().out
    assert "SPS" in out and "eval return" in out and "curve.png" in out
    run = tmp_path / "runs" / "r"
    for f in ("recipe.yaml", "metrics.csv", "eval.json", "curve.png", "checkpoints/last.pt"):
        assert (run / f).exists(), f
    assert main(["eval", str(run), "--episodes", "3"]) == 0
    ev = json.loads((run / "eval.json").read_text())
    assert ev["episodes"] == 3 and {"mean_return", "std_return"} <= set(ev)
    assert main(["resume", str(run), "--steps", "512", "--no-progress", "--eval-episodes", "2"]) == 0
    assert "512" in capsys.readouterr().out
    assert main(["export", str(run), "--onnx", "--torchscript"]) == 0
    assert (run / "policy.onnx").exists() and (run / "policy.pt").exists()
    assert main(["play", str(run), "--gif", str(tmp_path / "p.gif")]) == 0
    assert (tmp_path / "p.gif").stat().st_size > 0
    # the same name again never overwrites
    assert main(["train", "ppo", "--env", "CartPole-v1", "--steps", "128", "--name", "r", "--runs-dir", runs,
                 "--no-progress", "--eval-episodes", "1"] + FAST) == 0
    assert (tmp_path / "runs" / "r-1").is_dir()


def test_recipe_commands(capsys):
    assert main(["recipe", "list"]) == 0
    out = capsys.readouterr().out
    assert "trpo" in out and "sipga-ppo" in out
    assert main(["recipe", "show", "trpo"]) == 0
    assert "trust_region.delta" in capsys.readouterr().out
    assert main(["recipe", "diff", "npg", "trpo"]) == 0
    assert "trust_region.kind" in capsys.readouterr().out
    assert main(["recipe", "show", "ppo", "--yaml", "--set", "advantage.lam=0.5"]) == 0
    assert "lam: 0.5" in capsys.readouterr().out


@pytest.mark.parametrize("argv, msg", [
    (["train", "ppo", "--env", "CartPole-v1", "--set", "advantage.lamda=1"], "Did you mean: advantage.lam"),
    (["train", "nope", "--env", "CartPole-v1"], "unknown recipe 'nope'"),
    (["train", "ppo", "--env", "NoSuchEnv-v0", "--steps", "10"], "unknown environment"),
    (["eval", "/nonexistent/run"], "does not exist"),
    (["resume", "/nonexistent/run"], "does not exist"),
    (["recipe", "diff", "ppo"], "usage"),
])
def test_bad_input_is_one_clear_line(argv, msg, capsys, tmp_path):
    assert main(argv + (["--runs-dir", str(tmp_path)] if argv[0] == "train" else [])) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and msg in err and "Traceback" not in err


def test_corrupt_checkpoint_via_cli(tmp_path, capsys):
    run = tmp_path / "bad"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.pt").write_bytes(b"junk")
    assert main(["eval", str(run)]) == 2
    assert "corrupt or truncated" in capsys.readouterr().err


def test_eval_play_export_run_on_one_torch_thread_by_default(tmp_path, monkeypatch):
    """As training does (train.torch_threads=1): two threads on small networks only contend on a small machine."""
    import torch

    from reciperl.cli import main

    assert main(["train", "ppo", "--env", "reciperl/CartPole-v1", "--steps", "256", "--name", "t", "--runs-dir", str(tmp_path),
                 "--no-progress", "--eval-episodes", "1", "--set", "rollout.num_envs=2", "--set", "rollout.steps_per_env=128"]) == 0
    seen = []
    real = torch.set_num_threads
    monkeypatch.setattr(torch, "set_num_threads", lambda n: (seen.append(n), real(n)))
    assert main(["eval", "t", "--runs-dir", str(tmp_path), "--episodes", "1"]) == 0
    assert main(["eval", "t", "--runs-dir", str(tmp_path), "--episodes", "1", "--threads", "2"]) == 0
    assert seen[:2] == [1, 2]
    assert main(["eval", "t", "--runs-dir", str(tmp_path), "--threads", "0"]) == 2


def test_train_runs_selfplay_and_imitation_recipes_with_their_summaries(tmp_path, capsys):
    from reciperl.cli import main

    common = ["--runs-dir", str(tmp_path), "--no-progress"]
    assert main(["train", "ippo", "--env", "reciperl/Combat-v0", "--steps", "256", "--set", "rollout.num_envs=4",
                 "--set", "rollout.steps_per_env=8", "--set", "multiagent.chunk_steps=128", "--set", "multiagent.eval_episodes=1",
                 "--set", "network.hidden=[16]", *common]) == 0
    out = capsys.readouterr().out
    assert "self-play finished" in out and "defender population" in out
    assert main(["train", "dagger", "--env", "reciperl/CartPole-v1", "--expert", "lqr", "--set", "imitation.rounds=1",
                 "--set", "rollout.num_envs=1", "--set", "imitation.epochs=2", "--eval-episodes", "1", *common]) == 0
    out = capsys.readouterr().out
    assert "imitation finished" in out and "expert labels" in out
    assert main(["train", "ppo", "--env", "reciperl/CartPole-v1", "--steps", "3000", "--eval-episodes", "1", *common]) == 0
    assert "4,096 (3,000 asked: rounded up to whole rollouts)" in capsys.readouterr().out


def test_eval_prints_a_summary_table_or_json(tmp_path, capsys):
    import json

    from reciperl.cli import main

    assert main(["train", "ppo", "--env", "reciperl/CartPole-v1", "--steps", "256", "--name", "e", "--runs-dir", str(tmp_path),
                 "--no-progress", "--eval-episodes", "1", "--set", "rollout.num_envs=2", "--set", "rollout.steps_per_env=128"]) == 0
    capsys.readouterr()
    assert main(["eval", "e", "--runs-dir", str(tmp_path), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("evaluation finished") and "eval return" in out and "(2 det. episodes)" in out
    assert main(["eval", "e", "--runs-dir", str(tmp_path), "--episodes", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 2
