"""No lost work: signals, divergence and progress outside a terminal.

Ctrl-C (SIGINT), SIGTERM and SIGHUP may land anywhere (mid-rollout, mid-update, between
iterations): the checkpoint left behind is the last completed iteration, and resuming it to N
steps equals an uninterrupted N-step run bit for bit.
"""

import io
import os
import signal

import gymnasium as gym
import pytest
import torch

from reciperl.io.checkpoint import load_checkpoint
from reciperl.io.rundir import checkpoint_path, create_run_dir
from reciperl.learn.callbacks import Callback
from reciperl.learn.monitors import Progress
from reciperl.learn.runner import Trainer, TrainingInterrupted
from reciperl.learn.updater import DivergenceError
from reciperl.recipe import load_recipe
from reciperl_test_data import NaNAfter

ENV = "reciperl/CartPole-v1"
R = ["rollout.num_envs=4", "rollout.steps_per_env=32", "update.epochs=2", "update.minibatches=4", "train.total_steps=768"]


def _weights(t):
    return torch.cat([v.flatten().double() for v in t.model.state_dict().values()])


class SignalAt(Callback):
    """Sends a real signal to this process at one moment of iteration 3 (0-based: the 4th)."""

    def __init__(self, sig, where):
        self.sig, self.where, self.iters = sig, where, 0

    def on_iteration_end(self, runner, stats):
        self.iters += 1
        if self.where == "between" and self.iters == 3:
            os.kill(os.getpid(), self.sig)

    def on_step(self, runner, step):
        if self.where == "rollout" and self.iters == 3 and step.t == 11:
            os.kill(os.getpid(), self.sig)

    def on_optimizer_step(self, event):
        if self.where == "update" and self.iters == 3 and event.index == 3:
            os.kill(os.getpid(), self.sig)


@pytest.fixture(scope="module")
def uninterrupted():
    t = Trainer(load_recipe("ppo", R), ENV, seed=4)
    t.learn()
    return t


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
@pytest.mark.parametrize("where", ["rollout", "update", "between"])
def test_a_signal_anywhere_leaves_the_last_completed_iteration(tmp_path, uninterrupted, sig, where):
    run = create_run_dir("sig", tmp_path)
    t = Trainer(load_recipe("ppo", R), ENV, seed=4, run_dir=run, callbacks=[SignalAt(sig, where)])
    with pytest.raises(KeyboardInterrupt) as info:
        t.learn()
    if sig != signal.SIGINT:
        assert isinstance(info.value, TrainingInterrupted) and info.value.signum == sig
    sd = load_checkpoint(checkpoint_path(run))
    assert sd["runner"]["counters"]["iteration"] == 3 and sd["runner"]["counters"]["global_step"] == 3 * 128
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers are restored
    resumed = Trainer.from_checkpoint(checkpoint_path(run), run_dir=run)
    resumed.learn()
    assert torch.equal(_weights(resumed), _weights(uninterrupted)) and resumed.global_step == uninterrupted.global_step


def test_divergence_always_leaves_a_resumable_last_good_state(tmp_path):
    run = create_run_dir("nan", tmp_path)
    r = load_recipe("ppo", ["rollout.num_envs=2", "rollout.steps_per_env=64", "update.epochs=2", "update.minibatches=2",
                            "train.total_steps=640", "train.checkpoint_every=0"])
    t = Trainer(r, lambda: NaNAfter(gym.make("CartPole-v1"), 200), seed=0, run_dir=run, env_id="nan-cartpole")
    with pytest.raises(DivergenceError, match="NaN/inf observation"):
        t.learn()
    sd = load_checkpoint(checkpoint_path(run))  # finite weights, or load_checkpoint would refuse it
    assert sd["runner"]["counters"]["iteration"] == 3  # each copy's 200th step falls in iteration 4


def test_progress_outside_a_terminal_prints_lines():
    out = io.StringIO()
    t = Trainer(load_recipe("ppo", R), ENV, seed=0, callbacks=[Progress(interval=0.0, stream=out, tty=False)])
    t.learn()
    lines = out.getvalue().splitlines()
    assert len(lines) == 6 and all("SPS" in x and "step" in x for x in lines)
    assert "step 768/768 (100%)" in lines[-1]


def test_the_interruption_names_the_run_to_resume(tmp_path):
    run = create_run_dir("named", tmp_path)
    t = Trainer(load_recipe("ppo", R), ENV, seed=4, run_dir=run, callbacks=[SignalAt(signal.SIGTERM, "between")])
    with pytest.raises(TrainingInterrupted) as info:
        t.learn()
    assert info.value.run_dir == run


class SignalInEvaluation(Callback):
    """SIGTERM while the second periodic evaluation runs (iteration 4 of 6, evaluating every 2)."""

    def __init__(self):
        self.evals = 0

    def on_evaluation(self, runner, result):
        self.evals += 1
        if self.evals == 2:
            os.kill(os.getpid(), signal.SIGTERM)


def test_a_signal_during_evaluation_loses_no_metrics_row(tmp_path):
    from reciperl.io.logging import read_metrics

    over = R + ["train.eval_every=2", "train.eval_episodes=2"]
    full_dir = create_run_dir("full", tmp_path)
    full = Trainer(load_recipe("ppo", over), ENV, seed=4, run_dir=full_dir)
    full.learn()
    full.close_logger()
    run = create_run_dir("cut", tmp_path)
    t = Trainer(load_recipe("ppo", over), ENV, seed=4, run_dir=run, callbacks=[SignalInEvaluation()])
    with pytest.raises(TrainingInterrupted):
        t.learn()
    t.close_logger()
    # the iteration whose evaluation was cut is not complete: the checkpoint is the one before it
    assert load_checkpoint(checkpoint_path(run))["runner"]["counters"]["iteration"] == 3
    resumed = Trainer.from_checkpoint(checkpoint_path(run), run_dir=run)
    resumed.learn()
    resumed.close_logger()
    steps = [int(row["global_step"]) for row in read_metrics(run / "metrics.csv")]
    assert steps == [int(row["global_step"]) for row in read_metrics(full_dir / "metrics.csv")] == [128 * i for i in range(1, 7)]
    evals = [row.get("eval/mean_return") for row in read_metrics(run / "metrics.csv")]
    assert evals == [row.get("eval/mean_return") for row in read_metrics(full_dir / "metrics.csv")]
    assert torch.equal(_weights(resumed), _weights(full))
