"""A real ``reciperl selfplay`` process stopped by SIGINT, SIGTERM or kill -9 resumes bit for bit.

The in-process resume test (tests/selfplay/test_runner.py) raises KeyboardInterrupt from a callback;
here a signal lands wherever the child process happens to be (mid-rollout, mid-update, in a chunk
end, in a checkpoint write), as Ctrl-C, a scheduler's SIGTERM or the OOM killer would. The run then
continues with ``reciperl selfplay --resume RUN`` and must end with every side's weights equal to an
uninterrupted run of the same seed, and ``metrics.csv`` must hold one row per iteration.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from reciperl import cli
from reciperl.io.checkpoint import load_checkpoint
from reciperl.io.rundir import checkpoint_path
from reciperl_test_data import assert_equal_tensors, child_env, csv_rows, interrupt_cli, nested_tensors

SIDES = ("attacker", "defender")
BATCH = 4 * 8  # env steps per iteration
ITERS = 24  # long enough that the signal lands well before the end, short enough to resume in about a second
# S-IPPO with pooled chunks on both sides: the pool generator, frozen opponents and population cut-back all matter
ARGS = ["s-ippo", "--env", "reciperl/Combat-v0", "--steps", str(ITERS * BATCH), "--seed", "3", "--no-progress",
        "--eval-episodes", "0", "--set", "rollout.num_envs=4", "--set", "rollout.steps_per_env=8",
        "--set", "multiagent.chunk_steps=64", "--set", "network.hidden=16,16", "--set", "update.epochs=2",
        "--set", "multiagent.eval_episodes=0", "--set", "multiagent.pool_prob=0.5", "--set", "multiagent.pool_sides=both"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same run, never interrupted (in this process: the same code the child runs)."""
    runs = tmp_path_factory.mktemp("ref")
    threads = torch.get_num_threads()  # the run sets train.torch_threads; the other tests keep their own
    try:
        assert cli.main(["selfplay", *ARGS, "--name", "ref", "--runs-dir", str(runs)]) == 0
    finally:
        torch.set_num_threads(threads)
    return runs / "ref"


@pytest.mark.slow  # real processes and signals: make test-slow (the fast suite interrupts in-process)
@pytest.mark.parametrize("sig, extra, status", [
    (signal.SIGINT, [], 130),
    (signal.SIGTERM, [], 128 + signal.SIGTERM),
    (signal.SIGKILL, ["--set", "train.checkpoint_every=1"], -signal.SIGKILL),  # nothing runs after a kill: the last periodic checkpoint
], ids=["SIGINT", "SIGTERM", "SIGKILL"])
def test_a_signalled_selfplay_process_resumes_to_the_uninterrupted_weights(tmp_path, uninterrupted, sig, extra, status):
    run = tmp_path / "cut"
    seen = 0

    def ready() -> bool:
        nonlocal seen
        seen = len(csv_rows(run / "metrics.csv"))
        return seen >= 2 and (sig != signal.SIGKILL or checkpoint_path(run).exists())

    rc, output = interrupt_cli(["selfplay", *ARGS, *extra, "--name", "cut", "--runs-dir", str(tmp_path)], tmp_path, ready, sig,
                            timeout=20)
    assert rc == status, f"exit status {rc}, not {status}:\n{output}"
    if sig != signal.SIGKILL:
        assert f"reciperl selfplay --resume {run}" in output and "Traceback" not in output, output
    sd = load_checkpoint(checkpoint_path(run))  # whole, with its checksum: resumable
    done = sd["runner"]["counters"]["iteration"]
    assert done < ITERS and sd["runner"]["counters"]["global_step"] == done * BATCH
    assert done >= seen - 1  # the last completed iteration (its metrics row may precede its snapshot by a moment)

    assert cli.main(["selfplay", "--resume", str(run), "--runs-dir", str(tmp_path), "--no-progress",
                     "--eval-episodes", "0"]) == 0

    for side in SIDES:  # every side's latest policy, and the whole learner state of the run's checkpoint
        got = load_checkpoint(checkpoint_path(run / side))["learner"]["model"]
        want = load_checkpoint(checkpoint_path(uninterrupted / side))["learner"]["model"]
        assert_equal_tensors(got, want, f"{side} policy")
    got, want = load_checkpoint(checkpoint_path(run)), load_checkpoint(checkpoint_path(uninterrupted))
    assert got["runner"]["counters"]["iteration"] == ITERS
    for side in SIDES:
        assert_equal_tensors(nested_tensors(got["agents"][side]["learner"]), nested_tensors(want["agents"][side]["learner"]),
                              f"{side} learner state")
    assert [c["members"] for c in got["callbacks"]["selfplay"]["chunks"]] == \
        [c["members"] for c in want["callbacks"]["selfplay"]["chunks"]]

    steps = [BATCH * (i + 1) for i in range(ITERS)]
    for d in ("", *SIDES):  # one row per iteration, none repeated, none missing, the same losses
        rows, ref = csv_rows(run / d / "metrics.csv"), csv_rows(uninterrupted / d / "metrics.csv")
        assert [int(r["global_step"]) for r in rows] == steps, f"{d or 'run'} metrics.csv"
        losses = [k for k in ref[0] if "losses/" in k]
        assert losses and [[r[k] for k in losses] for r in rows] == [[r[k] for k in losses] for r in ref]


STALL_SCRIPT = r'''
import os, signal, sys, time
from reciperl.learn.callbacks import Callback
from reciperl.recipe.registry import load_recipe
from reciperl.selfplay.runner import SelfPlayRunner

TINY = ["rollout.num_envs=4", "rollout.steps_per_env=8", "multiagent.chunk_steps=64", "network.hidden=16,16",
        "update.epochs=2", "multiagent.eval_episodes=0", "train.total_steps=256"]
armed = []

def hook(frame, event, arg):
    # the moment: Condition.notify (called by Queue.put, the TensorBoard writer's queue) has just released the
    # sleeping writer thread's waiter and not yet removed it from its list
    if armed and event == "c_return" and getattr(arg, "__name__", "") == "release" and frame.f_code.co_name == "notify" \
            and frame.f_back is not None and frame.f_back.f_code.co_name == "put" \
            and frame.f_back.f_code.co_filename.endswith("queue.py"):
        armed.clear()
        os.kill(os.getpid(), signal.SIGTERM)  # raised by the runner's handler right after release() returns

class Arm(Callback):
    def on_iteration_end(self, runner, stats):
        if runner.iteration == 3:
            armed.append(True)

run = SelfPlayRunner(load_recipe("ippo", TINY), seed=0, run_dir=sys.argv[1], callbacks=[Arm()])
sys.setprofile(hook)
try:
    run.learn()
except KeyboardInterrupt:
    print("interrupted")
'''


@pytest.mark.slow  # the stall makes it run into its 30 s limit
def test_a_signal_inside_a_tensorboard_write_does_not_delay_the_exit(tmp_path):
    """Deterministically, the moment the randomised SIGINT/SIGTERM cases above used to hit now and then: the run must
    stop within seconds, as it does when the signal lands anywhere else. Without signals held while metrics are
    written, a SIGINT/SIGTERM raised inside TensorBoard's queue (threading.Condition.notify, between releasing the  writer thread's waiter and removing it) leaves a stale waiter; SelfPlayRunner.learn's finally then closes  the TensorBoard writers (AgentMetricLogging.close -> SummaryWriter.close -> writer thread join), and the  writer thread sleeps out the rest of its flush_secs (up to 120 s) before it sees the shutdown: the process exits that much later."""
    script = tmp_path / "stall.py"
    script.write_text(STALL_SCRIPT)
    try:
        res = subprocess.run([sys.executable, str(script), str(tmp_path / "run")], env=child_env(), capture_output=True,
                             text=True, timeout=30, check=False)
    except subprocess.TimeoutExpired:
        pytest.fail("the run did not stop within 30 s of the SIGTERM")
    assert res.returncode == 0 and "interrupted" in res.stdout, res.stderr
