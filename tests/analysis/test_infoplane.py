"""An interrupted Information Plane run resumes with its recorder and test stage, as if never interrupted.

The recorder's table (every column but its own timing), the test stages (returns, lengths, entropies,
the kept trajectories) and the trained weights of a run interrupted in the middle of an update and
continued with ``reciperl resume`` are bit for bit those of the uninterrupted run; so are they after a
``kill -9``-like loss (the last checkpoint older than the table on disk, which is cut back to it).
"""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from reciperl.analysis.infoplane import run_infoplane
from reciperl.cli import main
from reciperl.io.checkpoint import load_checkpoint
from reciperl.io.rundir import checkpoint_path
from reciperl.learn.learner import Learner

#: 4 iterations of 64 steps, 2 epochs each (8 rows), a test stage before each and one at the end
#: (5 stages, 2 of which keep their trajectories: chosen at the start over all 5)
OPTS = dict(steps=256, overrides=["rollout.steps_per_env=64", "update.epochs=2"], probe=32, figures=False,
            trajectory_stages=2, seed=3)


def _table(run: Path) -> list[dict[str, str]]:
    with open(run / "infoplane.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r.pop("recorder_s")  # the recorder's own wall time: the one column no two runs share
    return rows


def _same_outputs(a: Path, b: Path) -> None:
    assert _table(a) == _table(b)
    with np.load(a / "test_stage.npz") as za, np.load(b / "test_stage.npz") as zb:
        assert sorted(za.files) == sorted(zb.files)
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k], err_msg=k)
    wa, wb = (load_checkpoint(checkpoint_path(r))["learner"]["model"] for r in (a, b))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.fixture(scope="module")
def baseline(tmp_path_factory: pytest.TempPathFactory) -> Path:
    runs = tmp_path_factory.mktemp("ip")
    res = run_infoplane(runs_dir=runs, name="whole", **OPTS)
    assert len(res.rows) == 8 and len(res.test_stage.summaries) == 5 and len(res.test_stage.trajectories) == 2
    return runs / "whole"


def _interrupted(runs: Path, monkeypatch: pytest.MonkeyPatch, at_update: int) -> Path:
    """The same run, stopped by a Ctrl-C right after the ``at_update``-th update (its rows recorded,
    its iteration not complete: the checkpoint is the previous iteration's)."""
    calls = {"n": 0}
    update = Learner.update

    def interrupting(self, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        out = update(self, *a, **k)
        calls["n"] += 1
        if calls["n"] == at_update:
            raise KeyboardInterrupt
        return out

    with monkeypatch.context() as m:
        m.setattr(Learner, "update", interrupting)
        with pytest.raises(KeyboardInterrupt):
            run_infoplane(runs_dir=runs, name="cut", **OPTS)
    run = runs / "cut"
    sd = load_checkpoint(checkpoint_path(run))
    assert sd["runner"]["counters"]["iteration"] == at_update - 1 and {"infoplane", "test_stage"} <= set(sd["callbacks"])
    assert len(_table(run)) == 2 * (at_update - 1)  # the interrupted update's rows are not in the table
    return run


def test_resume_restores_the_recorders_bit_for_bit(baseline: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    run = _interrupted(tmp_path, monkeypatch, at_update=3)
    capsys.readouterr()
    assert main(["resume", str(run), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "resumed information plane run finished" in out and "epochs (rows)" in out and "5 stages" in out
    _same_outputs(baseline, run)


@pytest.mark.slow  # three runs (~2.5 s on a 2-core shared CPU); the fast suite keeps the interrupted-and-resumed one
def test_a_checkpoint_older_than_the_table_cuts_the_table_back(baseline: Path, tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """As after a kill -9: the table on disk holds rows the last checkpoint does not count."""
    run = _interrupted(tmp_path, monkeypatch, at_update=2)
    old = tmp_path / "old.pt"
    shutil.copy(checkpoint_path(run), old)
    assert main(["resume", str(run), "--no-progress"]) == 0
    assert len(_table(run)) == 8
    shutil.copy(old, checkpoint_path(run))  # the run "died" after iteration 1; its table went on to the end
    assert main(["resume", str(run), "--no-progress"]) == 0
    _same_outputs(baseline, run)


def test_a_plain_resume_of_an_infoplane_checkpoint_is_refused_naming_the_command(baseline: Path) -> None:
    """From Python without the recorders: refused in one line naming the command that restores them."""
    from reciperl.io.checkpoint import CheckpointError
    from reciperl.learn.runner import Trainer

    with pytest.raises(CheckpointError, match=r"infoplane, infoplane_run, test_stage, which this run was not given.*`reciperl resume RUN`"):
        Trainer.from_checkpoint(checkpoint_path(baseline))


def test_a_python_reference_policy_cannot_be_restored_by_the_command_line(tmp_path: Path) -> None:
    from reciperl.analysis.infoplane import infoplane_callbacks
    from reciperl.analysis.recorder import InformationPlaneRecorder

    rec = InformationPlaneRecorder(reference=lambda obs: (obs[:, 2] > 0).long(), probe=None)
    with pytest.raises(ValueError, match="a Python policy as its reference.*Trainer.from_checkpoint"):
        infoplane_callbacks({"infoplane": rec.state_dict()}, tmp_path, "ck.pt")


def test_the_recorder_state_round_trip_cuts_the_table_back(tmp_path: Path) -> None:
    """state_dict / load_state_dict without training: the generator, the probe, the counters, and the
    CSV cut back to the rows the state counts (a row written after it is dropped, the rest read back)."""
    from reciperl.analysis.recorder import InformationPlaneRecorder

    path = tmp_path / "infoplane.csv"
    rec = InformationPlaneRecorder(reference=None, probe=torch.ones(3, 4), path=path, seed=5)
    # rows as the recorder closes them (``_probed``: the update's probe was measured)
    rec._pending = [{"iteration": 0, "epoch": e, "mi_X_h1": 0.5 + e, "estimator": "mixed", "N": 64, "_probed": True}
                    for e in range(2)]
    rec._global_epoch = 2
    torch.rand(3, generator=rec.generator)  # the generator moved on
    state = rec.state_dict()  # closes (writes) the pending rows first
    assert state["rows_written"] == 2 and state["columns"] == ["iteration", "epoch", "mi_X_h1", "estimator", "N"]
    rec._pending = [{"iteration": 1, "epoch": 0, "mi_X_h1": 9.0, "estimator": "mixed", "N": 64, "_probed": True}]
    rec.flush()  # a row the checkpoint does not count (written before a kill -9)
    assert len(path.read_text().splitlines()) == 4
    fresh = InformationPlaneRecorder(reference=None, probe=8, path=path, seed=5)
    fresh.load_state_dict(state)
    assert path.read_text().splitlines() == ["iteration,epoch,mi_X_h1,estimator,N", "0,0,0.5,mixed,64", "0,1,1.5,mixed,64"]
    assert [r["mi_X_h1"] for r in fresh.rows] == [0.5, 1.5] and fresh.rows[0]["estimator"] == "mixed"
    assert torch.equal(fresh.probe, torch.ones(3, 4)) and fresh._global_epoch == 2
    assert torch.equal(torch.rand(3, generator=fresh.generator), torch.rand(3, generator=rec.generator))
    fresh._pending = [{"iteration": 1, "epoch": 0, "mi_X_h1": 2.5, "estimator": "mixed", "N": 64, "_probed": True}]
    fresh.flush()  # appends under the restored header, never a new file
    assert path.read_text().splitlines()[-1] == "1,0,2.5,mixed,64" and len(path.read_text().splitlines()) == 4


def test_a_table_shorter_than_the_checkpoint_is_refused(tmp_path: Path) -> None:
    from reciperl.analysis.recorder import InformationPlaneRecorder

    path = tmp_path / "infoplane.csv"
    rec = InformationPlaneRecorder(reference=None, probe=None, path=path)
    rec._pending = [{"a": 1}, {"a": 2}]
    state = rec.state_dict()
    path.write_text("a\r\n1\r\n")  # a row lost
    with pytest.raises(ValueError, match="fewer than the 2 the checkpoint counts"):
        InformationPlaneRecorder(reference=None, probe=None, path=path).load_state_dict(state)


def test_the_test_stage_state_round_trip(tmp_path: Path) -> None:
    """The stages so far, the kept trajectories and the kept-stage plan come back as they were."""
    from reciperl.analysis.test_stage import TestStage, TestStageRecorder, TestStageResult

    def result(x: float) -> TestStageResult:
        return TestStageResult([1, 2], np.array([x, x + 1]), np.array([3, 4]), np.full((2, 4, 4), x, np.float32),
                               np.zeros((2, 4), np.int64), np.full((2, 4, 2), 0.5, np.float32), np.ones((2, 4), np.float32))

    ts = TestStageRecorder(TestStage(episodes=2), trajectory_stages=2)
    ts._keep = {0, 4}
    for i, x in enumerate((1.0, 2.0)):
        r = result(x)
        ts.summaries.append({"stage": i, "iteration": i, "global_step": 64 * i, "after_training": False,
                             "returns": r.returns, "lengths": r.lengths, "entropy": r.episode_entropy()})
        ts.last = r
    ts.trajectories.append((0, result(1.0)))
    fresh = TestStageRecorder(TestStage(episodes=2), trajectory_stages=2)
    fresh.load_state_dict(load_checkpoint_roundtrip(ts.state_dict(), tmp_path))
    assert fresh._keep == {0, 4} and fresh.last.mean_return == ts.last.mean_return == 2.5
    for k, v in ts.arrays().items():
        np.testing.assert_array_equal(fresh.arrays()[k], v, err_msg=k)


def load_checkpoint_roundtrip(state: dict, tmp_path: Path) -> dict:
    """``state`` through a checkpoint file (it must load with weights_only)."""
    from reciperl.io.checkpoint import save_checkpoint

    save_checkpoint({"callbacks": {"test_stage": state}}, tmp_path / "ck.pt")
    return load_checkpoint(tmp_path / "ck.pt")["callbacks"]["test_stage"]
