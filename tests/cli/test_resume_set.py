"""`reciperl resume RUN --set key=value`: the keys that may change mid-run, refused keys, the run's history."""

from __future__ import annotations

import pytest

from reciperl.cli import main
from reciperl.io.checkpoint import load_checkpoint
from reciperl.io.history import RESUMABLE_KEYS, read_history
from reciperl.io.rundir import checkpoint_path
from reciperl.learn.runner import Trainer
from reciperl.recipe.overrides import apply_overrides, from_dict

TINY = ["--set", "rollout.num_envs=2", "--set", "rollout.steps_per_env=64", "--set", "lr.schedule=constant",
        "--no-progress", "--eval-episodes", "1"]


@pytest.fixture
def run(tmp_path, capsys):
    assert main(["train", "ppo", "--env", "CartPole-v1", "--steps", "256", "--name", "r", "--runs-dir",
                 str(tmp_path), *TINY]) == 0
    capsys.readouterr()
    return tmp_path / "r"


def _lr(sd):
    return sd["learner"]["optimizer"]["param_groups"][0]["lr"]


def test_a_new_learning_rate_is_used_recorded_and_saved(run, capsys):
    assert _lr(load_checkpoint(checkpoint_path(run))) == pytest.approx(3e-4)
    assert main(["resume", str(run), "--steps", "512", "--set", "lr.lr=1e-5", "--set", "objective.clip_eps=0.1",
                 "--no-progress", "--eval-episodes", "1"]) == 0
    assert "resuming with lr.lr 0.0003 -> 1e-05 from step 256" in capsys.readouterr().err
    sd = load_checkpoint(checkpoint_path(run))
    assert _lr(sd) == pytest.approx(1e-5)  # the optimiser's param group, not only the recipe
    assert sd["recipe"]["lr"]["lr"] == pytest.approx(1e-5) and sd["recipe"]["objective"]["clip_eps"] == pytest.approx(0.1)
    (entry,) = read_history(run)
    assert entry["step"] == 256 and entry["iteration"] == 2
    assert entry["changes"] == {"lr.lr": {"from": 3e-4, "to": 1e-5}, "objective.clip_eps": {"from": 0.2, "to": 0.1},
                                "steps": {"from": 256, "to": 512}}
    from reciperl.io.logging import read_metrics

    # the metrics show the rate each iteration trained with
    lrs = [r["charts/learning_rate"] for r in read_metrics(run / "metrics.csv") if "charts/learning_rate" in r]
    assert lrs[:2] == pytest.approx([3e-4, 3e-4]) and lrs[2:] == pytest.approx([1e-5, 1e-5])
    # a resume without --set continues with the saved (changed) recipe and adds no entry
    assert main(["resume", str(run), "--steps", "512", "--no-progress", "--eval-episodes", "1"]) == 0
    assert len(read_history(run)) == 1 and _lr(load_checkpoint(checkpoint_path(run))) == pytest.approx(1e-5)


def test_from_checkpoint_sets_the_new_rate_on_the_restored_optimizer(run):
    sd = load_checkpoint(checkpoint_path(run))
    recipe = apply_overrides(from_dict(sd["recipe"]), {"lr.lr": 2e-5, "code_level.entropy_coef": 0.01})
    t = Trainer.from_checkpoint(checkpoint_path(run), recipe=recipe)
    assert t.learner.state.optimizer.param_groups[0]["lr"] == pytest.approx(2e-5)
    assert t.recipe.code_level.entropy_coef == 0.01 and t.global_step == 256
    same = Trainer.from_checkpoint(checkpoint_path(run))
    assert same.learner.state.optimizer.param_groups[0]["lr"] == pytest.approx(3e-4)
    with pytest.raises(ValueError, match="cannot change network.hidden"):
        Trainer.from_checkpoint(checkpoint_path(run), recipe=apply_overrides(from_dict(sd["recipe"]), {"network.hidden": [8]}))


@pytest.mark.parametrize("key, value", [("rollout.num_envs", "4"), ("network.hidden", "[8, 8]"), ("optimizer.kind", "sgd")])
def test_a_key_that_would_break_the_state_is_refused_in_one_line(run, capsys, key, value):
    before = checkpoint_path(run).read_bytes()
    assert main(["resume", str(run), "--steps", "512", "--set", f"{key}={value}", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: cannot change {key} when resuming"), err
    assert all(k in err[0] for k in RESUMABLE_KEYS) and "--steps" in err[0]
    assert checkpoint_path(run).read_bytes() == before and read_history(run) == []


def test_an_unknown_key_gets_the_recipes_own_error(run, capsys):
    assert main(["resume", str(run), "--set", "lr.lrr=1e-4", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lr.lr" in err[0], err


def test_the_divergence_error_names_the_resume_fix():
    import torch

    from reciperl.learn.updater import DivergenceError, _check_finite

    with pytest.raises(DivergenceError, match=r"reciperl resume RUN --set lr\.lr="):
        _check_finite("the policy loss", torch.tensor(float("nan")))
