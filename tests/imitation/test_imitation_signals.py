"""A real ``reciperl imitate`` process stopped by SIGINT, SIGTERM or kill -9 resumes bit for bit.

tests/imitation/test_run.py interrupts a run in-process (an expert that raises KeyboardInterrupt);
here a signal lands wherever the child process happens to be (collecting a round, fitting,
validating, writing the dataset or the checkpoint). ``reciperl resume RUN`` then continues from the
last completed round, and the run must end with the learner, the imitation state and the dataset
equal to an uninterrupted run of the same seed, with one ``metrics.csv`` row per round.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
import torch

from reciperl import cli
from reciperl.imitation.dataset import load_dataset
from reciperl.io.checkpoint import load_checkpoint
from reciperl.io.rundir import checkpoint_path
from reciperl_test_data import assert_equal_tensors, csv_rows, interrupt_cli, nested_tensors

ROUNDS = 5  # DAgger rounds after round 0: ROUNDS + 1 rows
ARGS = ["dagger", "--expert", "lqr", "--env", "reciperl/CartPole-v1", "--seed", "2", "--no-progress",
        "--eval-episodes", "1", "--set", "rollout.num_envs=1", "--set", f"imitation.rounds={ROUNDS}",
        "--set", "imitation.epochs=2", "--set", "imitation.eval_episodes=1"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same run, never interrupted (in this process: the same code the child runs)."""
    runs = tmp_path_factory.mktemp("ref")
    threads = torch.get_num_threads()  # the run sets train.torch_threads; the other tests keep their own
    try:
        assert cli.main(["imitate", *ARGS, "--name", "ref", "--runs-dir", str(runs)]) == 0
    finally:
        torch.set_num_threads(threads)
    return runs / "ref"


@pytest.mark.slow  # real processes and signals: make test-slow (the fast suite interrupts in-process)
@pytest.mark.parametrize("sig, status", [
    (signal.SIGINT, 130),
    (signal.SIGTERM, 128 + signal.SIGTERM),
    (signal.SIGKILL, -signal.SIGKILL),  # nothing runs after a kill: the checkpoint every round writes
], ids=["SIGINT", "SIGTERM", "SIGKILL"])
def test_a_signalled_imitation_process_resumes_to_the_uninterrupted_run(tmp_path, uninterrupted, sig, status):
    run = tmp_path / "cut"
    seen = 0

    def ready() -> bool:  # round 0 is complete and checkpointed
        nonlocal seen
        seen = len(csv_rows(run / "metrics.csv"))
        return seen >= 1 and checkpoint_path(run).exists()

    rc, output = interrupt_cli(["imitate", *ARGS, "--name", "cut", "--runs-dir", str(tmp_path)], tmp_path, ready, sig)
    assert rc == status, f"exit status {rc}, not {status}:\n{output}"
    if sig != signal.SIGKILL:
        assert f"reciperl resume {run}" in output and "Traceback" not in output, output
    sd = load_checkpoint(checkpoint_path(run))  # whole, with its checksum: resumable
    done = sd["imitation"]["round"]
    assert done <= ROUNDS and not sd["imitation"]["finished"]
    assert done >= seen - 1  # the last completed round (its metrics row may precede its snapshot by a moment)

    assert cli.main(["resume", str(run), "--runs-dir", str(tmp_path), "--no-progress", "--eval-episodes", "1"]) == 0

    got, want = load_checkpoint(checkpoint_path(run)), load_checkpoint(checkpoint_path(uninterrupted))
    assert_equal_tensors(got["learner"]["model"], want["learner"]["model"], "the student policy")
    assert_equal_tensors(nested_tensors(got["learner"]), nested_tensors(want["learner"]), "the learner state")
    assert_equal_tensors(nested_tensors(got["imitation"]), nested_tensors(want["imitation"]), "the imitation state")
    assert got["imitation"]["round"] == ROUNDS + 1 and got["imitation"]["finished"]
    assert got["imitation"]["labels"] == want["imitation"]["labels"]
    d, ref = load_dataset(run / "dataset.npz"), load_dataset(uninterrupted / "dataset.npz")
    assert torch.equal(d.obs, ref.obs) and torch.equal(d.expert_actions, ref.expert_actions)

    rows, ref_rows = csv_rows(run / "metrics.csv"), csv_rows(uninterrupted / "metrics.csv")
    assert [int(r["imitation/round"]) for r in rows] == list(range(ROUNDS + 1))  # one row per round, none repeated
    same = ["global_step", "imitation/labels", "fit/train_loss", "fit/val_loss", "eval/mean_return"]
    assert [[r[k] for k in same] for r in rows] == [[r[k] for k in same] for r in ref_rows]


def test_a_signal_during_a_rounds_checkpoint_write_keeps_that_round(tmp_path, monkeypatch):
    """The checkpoint after round 1 is being written when SIGTERM arrives: the signal waits for the write, and
    the run must stop with that checkpoint (rounds 0 and 1) on disk, not an older one."""
    import reciperl.learn.runner as runner_module
    from reciperl.experts.lqr import CartPoleLQR
    from reciperl.imitation.run import ImitationRun
    from reciperl.learn.runner import TrainingInterrupted
    from reciperl.recipe import load_recipe

    real, sent = runner_module.save_checkpoint, []

    def save_checkpoint(sd, path):
        if sd.get("imitation", {}).get("round") == 2 and not sent:  # the periodic checkpoint after round 1
            sent.append(True)
            os.kill(os.getpid(), signal.SIGTERM)  # held: a checkpoint write is under way
        return real(sd, path)

    monkeypatch.setattr(runner_module, "save_checkpoint", save_checkpoint)
    r = load_recipe("dagger", ["rollout.num_envs=1", "imitation.rounds=3", "imitation.epochs=2", "imitation.eval_episodes=1"])
    run = ImitationRun(r, "reciperl/CartPole-v1", CartPoleLQR(), seed=2, run_dir=tmp_path)
    with pytest.raises(TrainingInterrupted):
        run.learn()
    assert sent and load_checkpoint(checkpoint_path(tmp_path))["imitation"]["round"] == 2
