"""metrics.csv: append-only, constant memory, late keys kept, fsynced at checkpoints, cut by byte offset on resume."""

from __future__ import annotations

import csv
import os
import tracemalloc

import pytest

from reciperl.io import logging as lg
from reciperl.io.logging import MetricLogger, extra_path, read_metrics


def _stats(i: int) -> dict[str, float]:
    return {f"losses/k{j}": i * 0.001 + j for j in range(20)}


def test_memory_stays_flat_over_ten_thousand_iterations(tmp_path):
    log = MetricLogger(tmp_path, tensorboard=False, columns=["eval/mean_return"])
    for i in range(200):  # warm-up: the header, caches, the late-key file
        log.log(i, {**_stats(i), **({"late/x": 1.0} if i == 100 else {})})
    tracemalloc.start()
    try:
        base, _ = tracemalloc.get_traced_memory()
        for i in range(200, 10_200):
            extra = {"eval/mean_return": 1.0} if i % 500 == 0 else {}
            log.log(i, {**_stats(i), **extra, **({"late/y": 2.0} if i % 1000 == 0 else {})})
        now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # the old logger kept every row (~1.6 KB each: ~16 MB here); this one keeps the column names only
    assert now - base < 64 * 1024 and peak - base < 256 * 1024, (now - base, peak - base)
    rows = read_metrics(tmp_path / "metrics.csv")
    assert len(rows) == 10_200 and rows[-1]["global_step"] == 10_199 and rows[1000]["late/y"] == 2.0


def test_the_file_is_only_appended_to_and_late_keys_read_back(tmp_path):
    log = MetricLogger(tmp_path, tensorboard=False, columns=["eval/mean_return"])
    log.log(1, {"a": 1.0, "b": 2.0})
    path = tmp_path / "metrics.csv"
    first, ino = path.read_bytes(), path.stat().st_ino
    log.log(2, {"a": 3.0, "eval/mean_return": 9.0})
    log.log(3, {"a": 4.0, "late": 5.0})  # a key the header does not have
    log.log(3, {"late": 6.0, "b": 7.0})
    assert path.read_bytes().startswith(first) and path.stat().st_ino == ino  # never rewritten
    with path.open() as f:  # metrics.csv alone is a valid CSV, one row per log call
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["global_step", "a", "b", "eval/mean_return"] and len(rows) == 4
    assert read_metrics(path) == [{"global_step": 1, "a": 1, "b": 2}, {"global_step": 2, "a": 3, "eval/mean_return": 9},
                                  {"global_step": 3, "a": 4, "late": 5}, {"global_step": 3, "late": 6, "b": 7}]
    assert extra_path(path).name == "metrics_extra.csv"


def test_resume_cuts_both_files_by_byte_offset(tmp_path):
    log = MetricLogger(tmp_path, tensorboard=False)
    for s in range(10, 110, 10):
        log.log(s, {"a": float(s), **({"late": s / 10} if s >= 40 else {})})
    path = tmp_path / "metrics.csv"
    header = path.read_bytes().splitlines(keepends=True)[0]
    with path.open("ab") as f:
        f.write(b"110,1.")  # a row torn by a crash
    again = MetricLogger(tmp_path, tensorboard=False)
    again.truncate_after(55)
    lines = path.read_bytes().splitlines(keepends=True)
    assert lines[0] == header and [int(x.split(b",")[0]) for x in lines[1:]] == [10, 20, 30, 40, 50]
    again.log(60, {"a": 60.0, "late": 6.0})
    rows = read_metrics(path)
    assert [r["global_step"] for r in rows] == [10, 20, 30, 40, 50, 60]
    assert [r.get("late") for r in rows] == [None, None, None, 4.0, 5.0, 6.0]
    again.truncate_after(5)  # before every row: the header alone is left
    assert path.read_bytes() == header and read_metrics(path) == []


def test_a_checkpoint_fsyncs_the_metrics(tmp_path, monkeypatch):
    from reciperl.learn.runner import Trainer
    from reciperl.recipe import load_recipe

    synced: list[str] = []
    real = os.fsync

    def spy(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}") if os.path.exists(f"/proc/self/fd/{fd}") else str(fd))
        return real(fd)

    monkeypatch.setattr(lg.os, "fsync", spy)
    r = load_recipe("ppo", {"train.total_steps": 512, "rollout.num_envs": 2, "rollout.steps_per_env": 64,
                            "train.checkpoint_every": 2})
    t = Trainer(r, "CartPole-v1", run_dir=tmp_path / "run")
    t.learn()
    t.close_logger()
    hits = [p for p in synced if p.endswith("metrics.csv")]
    assert len(hits) >= 2  # iterations 2 and 4, and the final save
    assert len(read_metrics(tmp_path / "run" / "metrics.csv")) == 4


@pytest.mark.parametrize("declared", [(), ("charts/episodic_return",)])
def test_declared_columns_follow_the_first_rows_keys(tmp_path, declared):
    log = MetricLogger(tmp_path, tensorboard=False, columns=declared)
    log.log(0, {"x": 1.0})
    head = (tmp_path / "metrics.csv").read_text().splitlines()[0].split(",")
    assert head == ["global_step", "x", *declared]
