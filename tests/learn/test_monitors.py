"""The runner's own monitors: the best-evaluation checkpoint (``checkpoints/best.pt``) and ``which=``."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import reciperl
from reciperl.api import finish
from reciperl.io.checkpoint import load_checkpoint
from reciperl.io.rundir import checkpoint_path
from reciperl.learn.callbacks import Callback
from reciperl.learn.monitors import BestCheckpoint
from reciperl.learn.runner import Trainer
from reciperl.recipe import load_recipe

TINY = {"train.total_steps": 256, "rollout.num_envs": 2, "rollout.steps_per_env": 32, "train.eval_episodes": 2,
        "network.hidden": [16]}


class Evaluations(Callback):
    """Every evaluation the runner makes, with the step it was made at."""

    def __init__(self) -> None:
        self.seen: list[tuple[int, float]] = []

    def on_evaluation(self, runner, result) -> None:
        self.seen.append((runner.global_step, float(result["mean_return"])))


def _weights(sd: dict) -> dict[str, torch.Tensor]:
    return sd["learner"]["model"]


def test_best_checkpoint_holds_the_best_evaluation_and_loads(tmp_path):
    evs = Evaluations()
    run = tmp_path / "run"
    t = Trainer(load_recipe("ppo", {**TINY, "train.eval_every": 1}), "CartPole-v1", run_dir=run, callbacks=[evs])
    res = finish(t)
    assert len(evs.seen) == 4  # iterations 1-3 periodically, the 4th by the final evaluation
    best_score = max(s for _, s in evs.seen)
    best_step = next(step for step, s in evs.seen if s == best_score)  # the first evaluation to reach it (strictly better only)
    sd = load_checkpoint(checkpoint_path(run, "best"))
    assert sd["best"]["mean_return"] == best_score and sd["best"]["global_step"] == best_step
    assert sd["best"]["episodes"] == 2
    # the last checkpoint is the end of training; load() picks either
    last = reciperl.load(run)
    best = reciperl.load(run, which="best")
    assert all(torch.equal(best.model.state_dict()[k], v) for k, v in _weights(sd).items())
    if best_step != res.steps:
        assert any(not torch.equal(last.model.state_dict()[k], v) for k, v in _weights(sd).items())
    # the best policy, evaluated as training did (same seed, same episodes), scores what best.pt says
    ev = reciperl.evaluate(run, episodes=2, which="best")
    assert ev["mean_return"] == best_score
    assert (run / "eval_best.json").is_file()


def test_only_a_strictly_better_evaluation_replaces_best_and_a_resume_reads_the_score_back(tmp_path):
    run = tmp_path / "run"
    t = Trainer(load_recipe("ppo", TINY), "CartPole-v1", run_dir=run)
    b = BestCheckpoint()
    assert b.consider(t, {"mean_return": 5.0, "std_return": 0.0, "episodes": 2})
    assert not b.consider(t, {"mean_return": 5.0})  # a tie keeps the earlier one
    assert not b.consider(t, {"mean_return": 4.0})
    assert not b.consider(t, {"mean_return": float("nan")})
    assert load_checkpoint(checkpoint_path(run, "best"))["best"]["mean_return"] == 5.0
    again = BestCheckpoint()  # a resumed run: the score to beat comes from best.pt
    assert not again.consider(t, {"mean_return": 4.5})
    assert again.consider(t, {"mean_return": 6.0})
    assert load_checkpoint(checkpoint_path(run, "best"))["best"]["mean_return"] == 6.0
    assert not BestCheckpoint().consider(Trainer(load_recipe("ppo", TINY), "CartPole-v1"), {"mean_return": 9.0})  # no run dir


def test_a_run_without_best_is_refused_in_one_line(tmp_path, capsys):
    run = tmp_path / "run"
    Trainer(load_recipe("ppo", TINY), "CartPole-v1", run_dir=run).learn()  # no evaluation ran (no finish, eval_every 0)
    assert checkpoint_path(run).is_file() and not checkpoint_path(run, "best").exists()
    with pytest.raises(FileNotFoundError, match="has no checkpoints/best.pt.*--which last"):
        reciperl.load(run, which="best")
    with pytest.raises(ValueError, match="names no checkpoint"):
        reciperl.load(run, which="worst")
    with pytest.raises(ValueError, match="checkpoint file already"):
        reciperl.load(checkpoint_path(run), which="best")
    from reciperl.cli import main

    for cmd in (["eval", str(run), "--which", "best"], ["export", str(run), "--torchscript", "--which", "best"],
                ["play", str(run), "--gif", str(tmp_path / "x.gif"), "--which", "best"]):
        assert main(cmd) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and "best.pt" in err[0]


def test_episode_stats_success_rate_over_the_reporting_episodes_of_the_last_window():
    from reciperl.learn.monitors import EpisodeStats

    es = EpisodeStats(window=4)
    nan = float("nan")

    def ended(success: list[float], step: int) -> None:
        n = len(success)
        es.record({"done": torch.ones(n, dtype=torch.bool), "episode_return": torch.arange(n, dtype=torch.float64),
                   "episode_length": torch.full((n,), 7), "episode_metrics": {"is_success": torch.tensor(success)}}, step)

    ended([1.0, nan, 0.0], 10)
    stats: dict[str, float] = {}
    es.on_iteration_end(None, stats)
    assert stats["rollout/success_rate"] == 0.5  # the NaN episode did not report: 1 of 2
    ended([1.0, 1.0, 1.0], 20)  # window 4: the last four reports are 0, 1, 1, 1
    es.on_iteration_end(None, stats)
    assert stats["rollout/success_rate"] == 0.75
    assert es.finished[:2] == [(10, 0.0, 7.0), (10, 1.0, 7.0)] and len(es.finished) == 6


def test_training_and_evaluation_log_the_success_rate(tmp_path):
    """CoinEnv's one-step episodes succeed exactly when the action is 1: the logged rates are action counts."""
    from reciperl_test_data import CoinEnv

    class Actions(Callback):
        def __init__(self) -> None:
            self.ones: list[float] = []

        def on_step(self, runner, step) -> None:
            self.ones.extend((step.actions == 1).to(torch.float64).tolist())

    acts = Actions()
    recipe = load_recipe("ppo", {"train.total_steps": 256, "rollout.num_envs": 2, "rollout.steps_per_env": 32,
                                 "train.eval_every": 2, "train.eval_episodes": 4, "network.hidden": [8]})
    t = Trainer(recipe, CoinEnv, run_dir=tmp_path / "run", callbacks=[acts])
    t.learn()
    t.close_logger()
    from reciperl.io.logging import read_metrics

    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    # after iteration i, 64 * i one-step episodes have ended: the rate is over the last 100 of them
    for i, row in enumerate(rows, start=1):
        assert row["rollout/success_rate"] == pytest.approx(float(np.mean(acts.ones[: 64 * i][-100:])))
    ev = t.evaluate(4)
    det = float(t.model.act_deterministic(torch.zeros(1, 1))[0] == 1)  # every eval episode starts from obs 0
    assert ev["metrics"]["is_success"] == det
    assert rows[1]["eval/success_rate"] == pytest.approx(rows[1]["eval/mean_return"])  # return 1 exactly on success
