"""Imitation on the Runner: every callback moment fires, the supervised steps included, and an Information
Plane recorder follows a DAgger run epoch by epoch without changing a weight."""

from collections import Counter

import torch

from reciperl.analysis.recorder import InformationPlaneRecorder
from reciperl.experts.lqr import CartPoleLQR
from reciperl.imitation.run import ImitationRun
from reciperl.learn.callbacks import Callback
from reciperl.recipe.registry import load_recipe

TWIN = "reciperl/CartPole-v1"
OVER = ["rollout.num_envs=2", "imitation.rounds=1", "imitation.epochs=4", "imitation.patience=0",
        "imitation.batch_size=128", "imitation.eval_episodes=1"]


class Moments(Callback):
    def __init__(self):
        self.seen = Counter()

    def on_training_start(self, runner):
        self.seen["training_start"] += 1

    def on_rollout_start(self, runner):
        self.seen["rollout_start"] += 1

    def on_step(self, runner, step):
        self.seen["step"] += 1

    def on_rollout_end(self, runner, rollout):
        self.seen["rollout_end"] += 1

    def on_optimizer_step(self, event):
        assert event.which == "supervised" and event.steps_per_epoch and event.epochs == 4
        assert event.minibatch.obs.shape == (128, 4) and event.minibatch.expert_actions.shape == (128,)
        self.seen["supervised"] += 1

    def on_iteration_end(self, runner, stats):
        self.seen["iteration_end"] += 1

    def on_evaluation(self, runner, result):
        self.seen["evaluation"] += 1

    def on_training_end(self, runner):
        self.seen["training_end"] += 1


def test_every_moment_fires_for_an_imitation_run():
    cb = Moments()
    run = ImitationRun(load_recipe("dagger", OVER), TWIN, CartPoleLQR(), seed=0, callbacks=[cb])
    run.learn()
    s = cb.seen
    assert s["training_start"] == s["training_end"] == 1
    assert s["rollout_start"] == s["rollout_end"] == s["iteration_end"] == s["evaluation"] == 2  # rounds 0 and 1
    assert s["step"] * 2 >= run.labels  # one on_step per env step of the two envs
    assert s["supervised"] > 0


def test_the_recorder_follows_the_fit_epoch_by_epoch_and_changes_no_weight():
    plain = ImitationRun(load_recipe("dagger", OVER), TWIN, CartPoleLQR(), seed=1)
    plain.learn()
    rec = InformationPlaneRecorder(reference=None, probe=32, null=0)
    run = ImitationRun(load_recipe("dagger", OVER), TWIN, CartPoleLQR(), seed=1, callbacks=[rec])
    run.learn()
    assert len(rec.rows) == sum(int(h["fit/epochs"]) for h in run.history) == 2 * 4
    a, b = plain.model.state_dict(), run.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_the_validation_time_is_measured():
    run = ImitationRun(load_recipe("dagger", OVER), TWIN, CartPoleLQR(), seed=0)
    run.learn()
    assert all(h["time/validate_s"] > 0 for h in run.history)
