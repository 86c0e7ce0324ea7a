"""Data-parallel training (reciperl.learn.distributed): two Gloo ranks on the CPU against one process.

One spawn of two ranks (``distributed_worker.py``) runs every multi-process check; the tests read
what each rank saved. NCCL (CUDA) cannot be exercised on this machine: the same code paths run with
Gloo here, only the backend differs.
"""

from __future__ import annotations

import json
import socket
import sys
from pathlib import Path

import pytest
import torch

from reciperl.io.checkpoint import CheckpointError, load_checkpoint
from reciperl.learn.distributed import DistContext, DistributedError, merge_moments

HERE = Path(__file__).resolve().parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def worker():
    sys.path.insert(0, str(HERE))
    try:
        import distributed_worker
    finally:
        sys.path.remove(str(HERE))
    return distributed_worker


@pytest.fixture(scope="module")
def ranks(tmp_path_factory, worker):
    """What each of the two ranks saw (the spawn runs once for the module)."""
    import torch.multiprocessing as mp

    out = tmp_path_factory.mktemp("dist")
    sys.path.insert(0, str(HERE))  # the spawned children import distributed_worker by name
    try:
        mp.spawn(worker.spawned, args=(2, _free_port(), str(out)), nprocs=2, join=True)
    finally:
        sys.path.remove(str(HERE))
    return out, [torch.load(out / f"rank{r}.pt", weights_only=True) for r in range(2)]


# ---------------------------------------------------------------- the formulas, by hand (no process group)
def test_merge_moments_by_hand() -> None:
    # rank 0 holds [1, 3] (n 2, mean 2, M2 2), rank 1 holds [5] (n 1, mean 5, M2 0): all of [1, 3, 5]
    # have mean 3 and population variance ((1-3)^2 + 0 + (5-3)^2) / 3 = 8/3
    parts = [torch.tensor([2.0, 2.0, 2.0], dtype=torch.float64), torch.tensor([1.0, 5.0, 0.0], dtype=torch.float64)]
    mean, var, n = merge_moments(parts, 1)
    assert n == 3.0
    assert mean.item() == pytest.approx(3.0, abs=1e-15)
    assert var.item() == pytest.approx(8.0 / 3.0, abs=1e-15)


def test_merge_moments_skips_an_empty_rank() -> None:
    parts = [torch.tensor([0.0, 0.0, 0.0], dtype=torch.float64), torch.tensor([2.0, 4.0, 8.0], dtype=torch.float64)]
    mean, var, n = merge_moments(parts, 1)
    assert (n, mean.item(), var.item()) == (2.0, 4.0, 4.0)  # [2, 6]: mean 4, variance 4


def test_shares_and_seeds() -> None:
    ctx = DistContext(world_size=2, rank=1)
    assert ctx.shard(8) == 4
    with pytest.raises(DistributedError, match="rollout.num_envs=5 is not divisible by the 2 ranks"):
        ctx.shard(5)
    assert ctx.env_seed(10, 4) == 14  # rank 1's envs are global envs 4..7: seeds 14..17
    assert DistContext(world_size=2, rank=0).rank_seed(7) == 7  # rank 0 samples as a single process would
    assert ctx.rank_seed(7) != 7 and ctx.rank_seed(7) == DistContext(world_size=2, rank=1).rank_seed(7)
    assert not DistContext().active and DistContext().is_main


# ---------------------------------------------------------------- two ranks
def test_ranks_hold_identical_weights_after_every_update(ranks) -> None:
    _, (r0, r1) = ranks
    assert len(r0["after"]) == len(r1["after"]) == 4  # 512 steps / (4 envs x 32 steps)
    for a, b in zip(r0["after"], r1["after"]):
        assert torch.equal(a, b)
    assert not torch.equal(r0["after"][0], r0["after"][-1])  # and they did learn
    # early stopping on the global KL: the ranks stop after the same step (some update stops early)
    assert r0["optimizer_steps"] == r1["optimizer_steps"] and min(r0["optimizer_steps"]) < 4
    assert torch.equal(r0["update"]["weights"], r1["update"]["weights"])


def test_two_ranks_match_one_process_on_the_same_batch(ranks, worker) -> None:
    # One minibatch, global observation / value / reward moments, global advantage standardisation and
    # a global KL for the adaptive rate: the two ranks' averaged gradient is the one process's
    # gradient of the mean loss over the same 128 samples. Only the order of float reductions
    # differs (a mean of two 64-sample means, float64 merged moments), hence the tolerance.
    _, (r0, _) = ranks
    torch.set_num_threads(1)
    one = worker.scripted_update(None)
    two = r0["update"]
    for k in ("obs_mean", "obs_var", "value_mean", "reward_var"):
        torch.testing.assert_close(two[k], one[k], rtol=0, atol=1e-12)
    assert two["kl"] == pytest.approx(one["kl"], rel=1e-5)
    assert two["lr"] == one["lr"]
    torch.testing.assert_close(two["weights"], one["weights"], rtol=0, atol=1e-5)


def test_rank0_alone_writes_and_records_world_size(ranks) -> None:
    out, (r0, r1) = ranks
    assert r1["run_dir"] is None and Path(r0["run_dir"]).name == "a"
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["a", "b", "sp", "spb"]  # no run of rank 1 ("a-1")
    assert r0["eval"] == r1["eval"]  # rank 0 evaluated; rank 1 received its result
    sd = load_checkpoint(out / "runs" / "a" / "checkpoints" / "last.pt")
    assert sd["world_size"] == 2 and len(sd["distributed"]["ranks"]) == 2
    assert torch.equal(sd["distributed"]["ranks"][1]["generator"], r1["generator"])


def test_resume_on_two_ranks_is_bit_exact(ranks) -> None:
    _, rs = ranks
    for r in rs:  # interrupted after 2 of 4 iterations, resumed: the uninterrupted run's weights and RNG
        assert r["resumed_steps"] == 512
        assert torch.equal(r["resumed"], r["after"][-1])
        assert torch.equal(r["resumed_generator"], r["generator"])


def test_a_two_rank_checkpoint_is_refused_in_one_process(ranks) -> None:
    from reciperl.learn.runner import Trainer

    out, _ = ranks
    with pytest.raises(CheckpointError, match="written by 2 process.*resume it on 2 processes"):
        Trainer.from_checkpoint(out / "runs" / "a" / "checkpoints" / "last.pt")


# ---------------------------------------------------------------- refusals (no process group started)
def test_selfplay_ranks_hold_identical_weights_of_both_sides(ranks) -> None:
    out, (r0, r1) = ranks
    assert len(r0["sp_after"]) == len(r1["sp_after"]) == 8  # 512 steps / (8 envs x 8 steps), counted over both ranks
    for a, b in zip(r0["sp_after"], r1["sp_after"]):
        for side in ("attacker", "defender"):
            assert torch.equal(a[side], b[side])
    for side in ("attacker", "defender"):
        assert not torch.equal(r0["sp_after"][0][side], r0["sp_after"][-1][side])  # both sides learned
    chunks = json.loads((out / "runs" / "sp" / "chunks.json").read_text())
    assert len(chunks) == 8 and any(c["pooled_side"] for c in chunks)  # pooled chunks: drawn alike on both ranks
    assert r0["sp_eval"] == r1["sp_eval"] and r0["sp_steps"] == r1["sp_steps"] == 512


def test_selfplay_rank0_alone_writes_and_resume_is_bit_exact(ranks) -> None:
    out, (r0, r1) = ranks
    assert r1["sp_run_dir"] is None and Path(r0["sp_run_dir"]).name == "sp"
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["a", "b", "sp", "spb"]
    sd = load_checkpoint(out / "runs" / "spb" / "checkpoints" / "last.pt")
    assert sd["world_size"] == 2 and len(sd["distributed"]["ranks"]) == 2
    for r in (r0, r1):  # interrupted after 3 of 8 iterations, resumed: the uninterrupted run's weights and RNG
        for side in ("attacker", "defender"):
            assert torch.equal(r["sp_resumed"][side], r["sp_after"][-1][side])
            assert torch.equal(r["sp_resumed_generators"][side], r["sp_generators"][side])
    assert not torch.equal(r0["sp_generators"]["attacker"], r1["sp_generators"]["attacker"])  # each rank samples its own


def test_world_size_without_torchrun_is_refused_in_one_line(monkeypatch) -> None:
    import reciperl

    for k in ("RANK", "MASTER_ADDR", "MASTER_PORT"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("WORLD_SIZE", "2")
    with pytest.raises(DistributedError, match="RANK, MASTER_ADDR, MASTER_PORT not set; launch with torchrun"):
        reciperl.train("ppo", env="CartPole-v1", steps=64, runs_dir=None)


def test_commands_other_than_train_and_resume_are_refused_under_torchrun(monkeypatch, capsys) -> None:
    from reciperl.cli import main

    monkeypatch.setenv("WORLD_SIZE", "2")
    assert main(["recipe", "list"]) == 2
    assert "only reciperl train, selfplay and resume run data-parallel" in capsys.readouterr().err


@pytest.mark.slow  # torchrun itself, twice: two launches of two ranks each (the spawned ranks above test the same code)
def test_torchrun_cli_train_and_resume(tmp_path) -> None:
    """The real launcher: ``torchrun -m reciperl train`` then ``resume``, and ``selfplay`` then ``selfplay --resume``,
    rank 0 printing each summary once."""
    import os
    import subprocess

    env = {**os.environ, "PYTHONPATH": str(HERE.parents[1])}
    base = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "reciperl"]
    common = ["--runs-dir", str(tmp_path), "--no-progress"]
    out = subprocess.run(base + ["train", "ppo", "--env", "CartPole-v1", "--steps", "512", "--name", "t", *common,
                                 "--set", "rollout.num_envs=4", "--set", "rollout.steps_per_env=64", "--set", "train.eval_episodes=1"],
                         env=env, capture_output=True, text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.count("training finished") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t"]
    out = subprocess.run(base + ["resume", "t", "--steps", "1024", *common], env=env, capture_output=True, text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.count("resumed run finished") == 1
    sd = load_checkpoint(tmp_path / "t" / "checkpoints" / "last.pt")
    assert sd["world_size"] == 2 and sd["runner"]["counters"]["global_step"] == 1024
    sp = ["--set", "rollout.num_envs=8", "--set", "rollout.steps_per_env=8", "--set", "multiagent.chunk_steps=64",
          "--set", "multiagent.eval_episodes=2"]
    out = subprocess.run(base + ["selfplay", "ippo", "--steps", "256", "--name", "s", *common, *sp], env=env,
                         capture_output=True, text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.count("self-play finished") == 1
    out = subprocess.run(base + ["selfplay", "--resume", "s", "--steps", "512", *common], env=env, capture_output=True,
                         text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.count("resumed self-play finished") == 1
    sd = load_checkpoint(tmp_path / "s" / "checkpoints" / "last.pt")
    assert sd["world_size"] == 2 and sd["runner"]["counters"]["global_step"] == 512
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s", "t"]
