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


# ---------------------------------------------------------------------- resume --env
def test_resume_on_the_users_env_works_and_a_different_one_is_one_line(run, capsys):
    """``--env`` names the env to continue on (a run whose checkpoint id cannot be trusted, a custom env);
    an env whose spaces differ from the checkpoint's is refused in one line naming both, nothing written."""
    assert main(["resume", str(run), "--steps", "384", "--env", "CartPole-v1", "--no-progress", "--eval-episodes", "1"]) == 0
    assert load_checkpoint(checkpoint_path(run))["runner"]["counters"]["global_step"] == 384
    before = checkpoint_path(run).read_bytes()
    capsys.readouterr()
    assert main(["resume", str(run), "--steps", "512", "--env", "Acrobot-v1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "env Acrobot-v1 does not fit the run" in err[0], err
    assert "observation space is Box(6,), the checkpoint's is Box(4,)" in err[0] and "(CartPole-v1)" in err[0]
    assert checkpoint_path(run).read_bytes() == before


# ---------------------------------------------------------------------- self-play runs
SP_TINY = ["--set", "rollout.num_envs=4", "--set", "rollout.steps_per_env=8", "--set", "multiagent.chunk_steps=64",
           "--set", "network.hidden=16,16", "--set", "update.epochs=2", "--set", "multiagent.eval_episodes=0",
           "--set", "lr.schedule=constant"]


@pytest.fixture
def sp_run(tmp_path, capsys):
    assert main(["selfplay", "ippo", "--steps", "64", "--name", "sp", "--runs-dir", str(tmp_path), "--no-progress",
                 *SP_TINY]) == 0
    capsys.readouterr()
    return tmp_path / "sp"


def test_selfplay_resume_set_changes_every_side_and_is_recorded(sp_run, capsys):
    assert main(["resume", str(sp_run), "--steps", "128", "--set", "lr.lr=1e-5", "--set", "code_level.entropy_coef=0.01",
                 "--no-progress"]) == 0
    assert "resuming with lr.lr 0.0003 -> 1e-05 from step 64" in capsys.readouterr().err
    sd = load_checkpoint(checkpoint_path(sp_run))
    assert sd["recipe"]["lr"]["lr"] == pytest.approx(1e-5) and sd["recipe"]["code_level"]["entropy_coef"] == 0.01
    for side, a in sd["agents"].items():
        assert _lr(a) == pytest.approx(1e-5), side  # every side's restored optimiser
    (entry,) = read_history(sp_run)
    assert entry["step"] == 64 and entry["changes"]["lr.lr"] == {"from": 3e-4, "to": 1e-5}
    assert entry["changes"]["steps"] == {"from": 64, "to": 128}
    # `reciperl selfplay --resume` takes the same --set
    assert main(["selfplay", "--resume", str(sp_run), "--steps", "192", "--set", "multiagent.eval_episodes=1",
                 "--no-progress"]) == 0
    assert [e["changes"].get("multiagent.eval_episodes") for e in read_history(sp_run)] == [None, {"from": 0, "to": 1}]


def test_selfplay_resume_refuses_a_key_that_shapes_its_state(sp_run, capsys):
    from reciperl.io.history import SELFPLAY_RESUMABLE_KEYS

    before = checkpoint_path(sp_run).read_bytes()
    for key, value in (("rollout.num_envs", "8"), ("multiagent.chunk_steps", "32")):
        assert main(["resume", str(sp_run), "--steps", "128", "--set", f"{key}={value}", "--no-progress"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: cannot change {key} when resuming a self-play run"), err
        assert all(k in err[0] for k in SELFPLAY_RESUMABLE_KEYS) and "reciperl selfplay" in err[0]
    assert checkpoint_path(sp_run).read_bytes() == before and read_history(sp_run) == []


# ---------------------------------------------------------------------- imitation runs
IM_FAST = ["--set", "rollout.num_envs=1", "--set", "imitation.rounds=1", "--set", "imitation.epochs=3",
           "--set", "imitation.eval_episodes=1"]


@pytest.fixture
def im_run(tmp_path, capsys):
    assert main(["imitate", "dagger", "--expert", "lqr", "--env", "CartPole-v1", "--name", "d", "--runs-dir", str(tmp_path),
                 "--no-progress", "--eval-episodes", "1", *IM_FAST]) == 0
    capsys.readouterr()
    return tmp_path / "d"


def test_imitation_resume_set_changes_the_fit_and_is_recorded(im_run, capsys):
    assert main(["resume", str(im_run), "--rounds", "2", "--set", "imitation.epochs=2", "--set", "lr.lr=1e-4",
                 "--runs-dir", str(im_run.parent), "--no-progress", "--eval-episodes", "1"]) == 0
    assert "resuming with imitation.epochs 3 -> 2" in capsys.readouterr().err
    sd = load_checkpoint(checkpoint_path(im_run))
    assert sd["recipe"]["imitation"]["epochs"] == 2 and sd["recipe"]["imitation"]["rounds"] == 2
    assert _lr(sd) == pytest.approx(1e-4)
    assert sd["imitation"]["history"][-1]["fit/epochs"] <= 2  # round 2 fitted with the new epoch count
    (entry,) = read_history(im_run)
    assert entry["changes"] == {"imitation.epochs": {"from": 3, "to": 2}, "lr.lr": {"from": 1e-3, "to": 1e-4},
                                "rounds": {"from": 1, "to": 2}}


def test_imitation_resume_refuses_a_key_that_would_make_it_inconsistent(im_run, capsys):
    from reciperl.io.history import IMITATION_RESUMABLE_KEYS

    before = checkpoint_path(im_run).read_bytes()
    # the validation episodes choose the best round (returns on the same episodes); rounds: --rounds
    for key, value in (("imitation.eval_episodes", "5"), ("network.hidden", "[8]"), ("imitation.rounds", "3")):
        assert main(["resume", str(im_run), "--set", f"{key}={value}", "--no-progress"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: cannot change {key} when resuming an imitation run"), err
        assert all(k in err[0] for k in IMITATION_RESUMABLE_KEYS) and "--rounds" in err[0]
    assert checkpoint_path(im_run).read_bytes() == before and read_history(im_run) == []
