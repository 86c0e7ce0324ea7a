"""A callback that returns False stops training cleanly (as in Stable-Baselines3): the iteration completes,
is checkpointed, on_training_end runs, and resuming continues bit for bit."""

import pytest
import torch

from reciperl.io.checkpoint import load_checkpoint
from reciperl.io.rundir import checkpoint_path, create_run_dir
from reciperl.learn.callbacks import Callback
from reciperl.learn.runner import Trainer
from reciperl.recipe import load_recipe

ENV = "reciperl/CartPole-v1"
R = ["rollout.num_envs=4", "rollout.steps_per_env=32", "update.epochs=2", "update.minibatches=4", "train.total_steps=768"]


class StopAt(Callback):
    def __init__(self, where, iteration=3):
        self.where, self.at, self.ended = where, iteration, 0

    def on_step(self, runner, step):
        if self.where == "step" and runner.iteration == self.at - 1 and step.t == 5:
            return False
        return None

    def on_iteration_end(self, runner, stats):
        return False if self.where == "iteration" and runner.iteration == self.at else None

    def on_training_end(self, runner):
        self.ended += 1


def _weights(t):
    return torch.cat([v.flatten().double() for v in t.model.state_dict().values()])


@pytest.mark.parametrize("where", ["step", "iteration"])
def test_returning_false_stops_after_the_iteration_and_resumes_bit_for_bit(tmp_path, where):
    full = Trainer(load_recipe("ppo", R), ENV, seed=2)
    full.learn()
    run = create_run_dir("stop", tmp_path)
    cb = StopAt(where)
    t = Trainer(load_recipe("ppo", R), ENV, seed=2, run_dir=run, callbacks=[cb])
    out = t.learn()
    assert out["stopped_early"] and t.iteration == 3 and cb.ended == 1
    assert load_checkpoint(checkpoint_path(run))["runner"]["counters"]["iteration"] == 3
    t.close_logger()
    resumed = Trainer.from_checkpoint(checkpoint_path(run), run_dir=run)
    assert not resumed.learn()["stopped_early"] and resumed.iteration == full.iteration == 6
    assert torch.equal(_weights(resumed), _weights(full))


def test_a_callback_returning_none_or_true_never_stops():
    class Chatty(Callback):
        def on_step(self, runner, step):
            return True

        def on_iteration_end(self, runner, stats):
            return None

    t = Trainer(load_recipe("ppo", R), ENV, seed=0, callbacks=[Chatty()])
    assert not t.learn()["stopped_early"] and t.iteration == 6
