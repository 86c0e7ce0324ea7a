"""Every small file a run writes is atomic, names the file and the cause on a disk error, and follows the umask."""

from __future__ import annotations

import errno
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import reciperl.io.checkpoint as ckmod
from reciperl.io.checkpoint import CheckpointError

ROOT = Path(__file__).resolve().parents[2]


def _full_disk(monkeypatch, code=errno.ENOSPC):
    def fsync(fd):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(ckmod.os, "fsync", fsync)


def test_report_tables_survive_a_full_disk(tmp_path, monkeypatch):
    from reciperl.experiments.analysis import write_rows_csv

    path = write_rows_csv([{"a": 1, "b": {"x": 2}}], tmp_path / "t.csv")
    before = path.read_bytes()
    _full_disk(monkeypatch)
    with pytest.raises(CheckpointError, match=r"cannot write the report table .*t\.csv: No space left on device \(the disk is full"):
        write_rows_csv([{"a": 3}], path)
    monkeypatch.undo()
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["t.csv"]


def test_tournament_results_name_the_file_on_a_file_size_limit(tmp_path, monkeypatch):
    import numpy as np

    from reciperl.selfplay.tournament import OUTCOMES, TournamentResults, load_results, save_results

    res = TournamentResults.from_outcomes(["a"], ["d"], np.ones((1, 1, len(OUTCOMES)), np.int64), {})
    path = save_results(res, tmp_path / "res.json")
    before = path.read_bytes()
    _full_disk(monkeypatch, errno.EFBIG)
    with pytest.raises(CheckpointError, match=r"tournament results .*res\.json: File too large \(the file is larger than the file-size limit"):
        save_results(res, path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert load_results(path).total_games == res.total_games


def test_small_files_follow_the_umask(tmp_path):
    from reciperl.experiments.analysis import write_rows_csv
    from reciperl.io.rundir import write_eval

    old = os.umask(0o027)
    try:
        files = [write_eval(tmp_path, {"mean_return": 1.0}), write_rows_csv([{"a": 1}], tmp_path / "t.csv")]
    finally:
        os.umask(old)
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == 0o640, f


@pytest.mark.slow  # a subprocess or several runs: make test-slow
def test_a_full_disk_under_the_sweep_store_names_no_space_not_damage(tmp_path):
    """A real short write (RLIMIT_FSIZE in a child): SQLite's error is a full disk, not "damaged, move it aside"."""
    pytest.importorskip("resource")
    code = f"""
import resource, sys
sys.path.insert(0, {str(ROOT)!r}); sys.path.insert(0, {str(ROOT / 'tests' / 'experiments')!r})
from test_store import row
from reciperl.experiments.store import Store, StoreError
s = Store({str(tmp_path / 'results.sqlite')!r})
s.add_runs([row(0)])
resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, resource.RLIM_INFINITY))
try:
    for i in range(1, 100000):
        s.add_runs([row(i, recipe_yaml='x' * 4096)])
except StoreError as e:
    print(e)
    sys.exit(3)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 3, out.stdout + out.stderr
    msg = out.stdout.strip()
    assert msg.startswith(f"sweep store {tmp_path / 'results.sqlite'} cannot be written"), msg
    assert "free space" in msg and "move it aside" not in msg and "damaged" not in msg, msg


def test_damage_keeps_the_move_aside_advice():
    import sqlite3

    from reciperl.experiments.store import _store_error

    full = str(_store_error(Path("/s/results.sqlite"), sqlite3.OperationalError("database or disk is full")))
    assert "no space left" in full and "move it aside" not in full
    bad = str(_store_error(Path("/s/results.sqlite"), sqlite3.DatabaseError("file is not a database")))
    assert "damaged" in bad and "move it aside" in bad


def test_a_full_disk_under_a_tune_storage_names_no_space():
    import sqlite3

    pytest.importorskip("optuna")
    from reciperl.experiments.tune import TuneError, _storage_errors

    with pytest.raises(TuneError) as e:
        with _storage_errors(Path("/t/study.sqlite")):
            raise sqlite3.OperationalError("database or disk is full")
    msg = str(e.value)
    assert msg.startswith("--storage /t/study.sqlite cannot be written") and "no space left" in msg and "upgrade" not in msg
