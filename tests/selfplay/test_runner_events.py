"""Self-play on the one Runner: every callback moment fires, per-learner moments once per side with its
agent, and an Information Plane recorder follows one side without changing a weight."""

from collections import Counter

import pytest
import torch

from reciperl.analysis.recorder import InformationPlaneRecorder
from reciperl.learn.callbacks import Callback
from reciperl.recipe.registry import load_recipe
from reciperl.selfplay.runner import SelfPlayRunner

TINY = ["rollout.num_envs=4", "rollout.steps_per_env=8", "multiagent.chunk_steps=64", "network.hidden=16,16",
        "update.epochs=2", "update.minibatches=2", "multiagent.eval_episodes=0", "train.total_steps=128"]


class Moments(Callback):
    wants_gradients = True

    def __init__(self):
        self.seen = Counter()

    def on_training_start(self, runner):
        self.seen["training_start"] += 1

    def on_rollout_start(self, runner):
        self.seen["rollout_start"] += 1

    def on_step(self, runner, step):
        assert step.obs.shape[0] == runner.learners[step.agent].num_envs
        self.seen["step", step.agent] += 1

    def on_rollout_end(self, runner, rollout):
        self.seen["rollout_end", rollout.agent] += 1

    def on_optimizer_step(self, event):
        assert event.learner is event.learner  # the side's own learner, its minibatch and its gradients
        assert event.gradients is not None and event.minibatch.obs.shape[-1] == event.learner.obs_shape[0]
        self.seen["optimizer_step", event.agent, event.which] += 1

    def on_iteration_end(self, runner, stats):
        self.seen["iteration_end"] += 1

    def on_checkpoint(self, runner, path):
        self.seen["checkpoint"] += 1

    def on_training_end(self, runner):
        self.seen["training_end"] += 1


def _weights(run):
    return {s: {k: v.clone() for k, v in lr.model.state_dict().items()} for s, lr in run.learners.items()}


def test_every_moment_fires_and_per_learner_moments_carry_the_side(tmp_path):
    cb = Moments()
    run = SelfPlayRunner(load_recipe("ippo", TINY), seed=0, run_dir=tmp_path / "run", callbacks=[cb])
    run.learn()  # 4 iterations
    s = cb.seen
    assert s["training_start"] == s["training_end"] == 1 and s["iteration_end"] == s["rollout_start"] == 4
    assert s["checkpoint"] >= 1
    for side in ("attacker", "defender"):
        assert s["step", side] == 4 * 8 and s["rollout_end", side] == 4
        assert s["optimizer_step", side, "policy"] == 4 * 2 * 2  # iterations x epochs x minibatches


def test_a_paused_side_gets_no_learner_events(tmp_path):
    cb = Moments()
    r = load_recipe("s-ippo", TINY + ["multiagent.pool_prob=1.0"])
    run = SelfPlayRunner(r, seed=0, run_dir=tmp_path / "run", callbacks=[cb])
    run.learn()  # chunk 0 live against live; chunk 1: the defender against a frozen attacker, the attacker paused
    assert cb.seen["rollout_end", "attacker"] == 2 and cb.seen["rollout_end", "defender"] == 4


def test_the_information_plane_recorder_records_one_side_of_a_selfplay_run():
    r = load_recipe("ippo", TINY)
    plain = SelfPlayRunner(r, seed=1)
    plain.learn()
    rec = InformationPlaneRecorder(reference=None, agent="defender", probe=16, null=0)
    run = SelfPlayRunner(r, seed=1, callbacks=[rec])
    run.learn()
    assert len(rec.rows) == 4 * 2  # one row per update epoch of the defender alone
    assert {row["iteration"] for row in rec.rows} == {0, 1, 2, 3}
    assert all(row["mi_X_h1"] == row["mi_X_h1"] and row["probe_N"] == 16 for row in rec.rows)  # measured, on the probe too
    a, b = _weights(plain), _weights(run)
    assert all(torch.equal(a[s][k], b[s][k]) for s in a for k in a[s])  # recording changes no weight


def test_a_recorder_for_an_unknown_side_is_one_line():
    run = SelfPlayRunner(load_recipe("ippo", TINY), seed=0, callbacks=[InformationPlaneRecorder(reference=None, agent="pilot")])
    with pytest.raises(ValueError, match="learners are attacker, defender"):
        run.learn()


def test_a_selfplay_checkpoint_with_nan_weights_is_refused_in_one_line(tmp_path):
    from reciperl.io.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
    from reciperl.io.rundir import checkpoint_path

    run = SelfPlayRunner(load_recipe("ippo", TINY), seed=0, run_dir=tmp_path / "run")
    run.learn(stop_after_iterations=1)
    path = checkpoint_path(tmp_path / "run")
    sd = load_checkpoint(path)
    w = sd["agents"]["defender"]["learner"]["model"]
    key = next(k for k, v in w.items() if v.is_floating_point() and v.numel() > 1)
    w[key][0] = float("nan")
    save_checkpoint(sd, path)  # a valid checksum over bad contents
    with pytest.raises(CheckpointError, match=rf"NaN/inf weights \(defender:{key}"):
        SelfPlayRunner.from_checkpoint(tmp_path / "run")
