"""Interrupting a sweep (Ctrl-C, SIGTERM, SIGHUP): nothing new starts, running runs save their last completed
iteration and are recorded as interrupted (pending, resumable), and a resumed sweep equals an uninterrupted one."""

import os
import signal
import sqlite3
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest

from reciperl.experiments import backends, sweep
from reciperl.experiments.store import Store
from reciperl.learn.monitors import EpisodeStats


def _load_sibling(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"_reciperl_{name}", Path(__file__).with_name(f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_ts = _load_sibling("test_sweep")  # its TINY sweep, FakeRay and helpers
TINY, FakeRay, results, write = _ts.TINY, _ts.FakeRay, _ts.results, _ts.write

ONE = {**TINY, "seeds": 1, "grid": {"lr.lr": [1e-3]}, "checkpoint_every": 1}  # one run: 4 iterations of 128 steps
THREE = {**ONE, "name": "three", "seeds": [0, 1, 2]}


def _metrics_steps(run_dir):
    lines = (Path(run_dir) / "metrics.csv").read_text().splitlines()[1:]
    return [int(float(x.split(",")[0])) for x in lines]


def _task(tmp_path, spec, where):
    """A store with the runs of ``spec`` under ``tmp_path/where`` and one worker task per run."""
    f = write(tmp_path / f"{where}.yaml", spec)
    sp, runs = sweep.plan(f)
    rows, recipes = sweep._records(sp, runs)
    sdir = tmp_path / where
    db = sdir / "results.sqlite"
    with Store(db) as s:
        s.add_runs(rows)
    return db, [{"run": r.to_dict(), "recipe": recipes[r.run_id], "sweep_dir": str(sdir), "db": str(db)} for r in runs]


@pytest.fixture
def interrupt_mid_iteration(monkeypatch):
    """``arm(action, nth=1)``: call ``action()`` at env step 10 of the third iteration (after 256 steps) of the nth run."""
    state = {"action": None, "nth": 1, "seen": 0}
    real = EpisodeStats.on_step

    def on_step(self, runner, step):
        real(self, runner, step)
        if state["action"] is not None and runner.global_step == 256 and step.t == 10:
            state["seen"] += 1
            if state["seen"] == state["nth"]:
                action, state["action"] = state["action"], None
                action()

    monkeypatch.setattr(EpisodeStats, "on_step", on_step)

    def arm(action, nth=1):
        state.update(action=action, nth=nth, seen=0)

    return arm


@pytest.fixture
def no_signal_kills_pytest():
    """SIGINT/SIGTERM that landed outside the code under test are recorded, never fatal to the test session."""
    got = []
    old = {s: signal.signal(s, lambda signum, frame: got.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    yield got
    for s, h in old.items():
        signal.signal(s, h)


def test_sigterm_in_a_worker_keeps_the_last_iteration_records_it_resumable_and_resume_equals_uninterrupted(
        tmp_path, interrupt_mid_iteration, no_signal_kills_pytest):
    db, (task,) = _task(tmp_path, ONE, "a")
    ref_db, (ref_task,) = _task(tmp_path, ONE, "ref")
    rid = task["run"]["run_id"]
    interrupt_mid_iteration(lambda: os.kill(os.getpid(), signal.SIGTERM))
    try:
        out = backends.run_task(task)
    except KeyboardInterrupt as e:
        pytest.fail(f"the interrupt escaped the worker task ({e!r}): the run is left 'running' and its worker goes on")
    assert out["status"] == "interrupted" and out["signum"] == signal.SIGTERM and out["recorded"]
    assert out["checkpoint_step"] == 256  # the last completed iteration, not the torn third one
    row = results(db)[rid]
    assert row["status"] == "pending" and row["claim"] is None and row["completions"] == 0 and row["attempts"] == 1
    assert row["error"].startswith("interrupted by SIGTERM: its checkpoint holds step 256 of 512")
    assert backends.is_interrupted(row) and row["score_mean"] is None
    assert _metrics_steps(out["run_dir"]) == [128, 256]  # metrics agree with the checkpoint
    assert no_signal_kills_pytest == []  # the signal landed in the trainer, as it does in a worker

    again = backends.run_task(task)  # what `sweep resume` hands a worker
    assert again["status"] == "done" and again["resumed_from"] == 256
    ref = backends.run_task(ref_task)
    assert (again["score_mean"], again["score_std"], again["curve"]) == (ref["score_mean"], ref["score_std"], ref["curve"])
    row = results(db)[rid]
    assert row["status"] == "done" and row["attempts"] == 2 and row["completions"] == 1 and row["error"] is None
    assert (row["score_mean"], row["score_std"], row["curve"]) == (ref["score_mean"], ref["score_std"], ref["curve"])


def test_a_stop_requested_by_the_driver_ends_training_and_the_worker_claims_nothing_more(
        tmp_path, monkeypatch, interrupt_mid_iteration):
    db, tasks = _task(tmp_path, {**ONE, "seeds": [0, 1]}, "b")
    shared = types.SimpleNamespace(value=0)  # the pool's shared stop value, as the driver writes it
    monkeypatch.setattr(backends, "_WORKER_STOP", backends._WorkerStop(shared))
    interrupt_mid_iteration(lambda: setattr(shared, "value", int(signal.SIGINT)))
    first = backends.run_task(tasks[0])
    assert first["status"] == "interrupted" and first["signum"] == signal.SIGINT and first["checkpoint_step"] == 256
    second = backends.run_task(tasks[1])  # queued before the interrupt: refused, not claimed
    assert second == {"run_id": tasks[1]["run"]["run_id"], "status": "cancelled", "worker_stopped": signal.SIGINT}
    rows = results(db)
    a, b = rows[tasks[0]["run"]["run_id"]], rows[tasks[1]["run"]["run_id"]]
    assert a["status"] == "pending" and a["error"].startswith("interrupted by SIGINT: its checkpoint holds step 256")
    assert b["status"] == "pending" and b["attempts"] == 0 and b["error"] is None
    assert not (tmp_path / "b" / "runs" / b["run_id"]).exists()


@pytest.mark.slow  # a subprocess or several runs: make test-slow
def test_a_pool_worker_survives_a_signal_between_runs_and_then_starts_nothing(tmp_path):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    db, (task,) = _task(tmp_path, ONE, "c")
    ctx = mp.get_context("spawn")
    ex = ProcessPoolExecutor(1, mp_context=ctx, initializer=backends._init_worker,
                             initargs=(os.getpid(), ctx.Value("i", 0, lock=False)))
    try:
        assert ex.submit(signal.raise_signal, signal.SIGTERM).result(timeout=60) is None  # idle worker: not killed
        assert ex.submit(backends.run_task, task).result(timeout=60)["status"] == "cancelled"
    finally:
        ex.shutdown(wait=True)
    (row,) = results(db).values()
    assert row["status"] == "pending" and row["attempts"] == 0


def test_driver_signals_first_asks_for_a_clean_stop_then_stops_at_once():
    intr = backends.Interrupt()
    before = signal.getsignal(signal.SIGTERM)
    with sweep._interruptible(intr):
        signal.raise_signal(signal.SIGTERM)
        assert intr.signum == signal.SIGTERM and intr.name == "SIGTERM"
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    assert intr.signum == signal.SIGTERM and signal.getsignal(signal.SIGTERM) is before


@pytest.mark.slow  # a subprocess or several runs: make test-slow
def test_interrupted_then_resumed_sweep_equals_an_uninterrupted_one(tmp_path, monkeypatch, interrupt_mid_iteration):
    """Ctrl-C in the second of three runs (the in-process Ray path): the third never starts, resume finishes all."""
    f = write(tmp_path / "three.yaml", THREE)
    root, ref_root = tmp_path / "intr", tmp_path / "ref"
    fake = FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    interrupt_mid_iteration(lambda: signal.raise_signal(signal.SIGINT), nth=2)
    lines = []
    try:
        sweep.run(f, backend="ray", root=root, log=lines.append)
        pytest.fail("the sweep was not interrupted")
    except KeyboardInterrupt as e:
        exc = e
    db = root / "three" / "results.sqlite"
    before = results(db)
    _, runs = sweep.plan(f)
    first, second, third = (before[r.run_id] for r in runs)
    assert first["status"] == "done"
    assert second["status"] == "pending", "the interrupted run was not given back (resumable)"
    assert second["error"].startswith("interrupted by SIGINT: its checkpoint holds step 256")
    assert third["status"] == "pending" and third["error"] is None and third["completions"] == 0
    assert not (root / "three" / "runs" / third["run_id"]).exists()  # never started
    assert len(fake.cancelled) == 1
    assert type(exc).__name__ == "SweepInterrupted" and exc.signum == signal.SIGINT, repr(exc)
    assert {k: exc.summary[k] for k in ("done", "interrupted", "pending", "running", "failed")} == \
        {"done": 1, "interrupted": 1, "pending": 2, "running": 0, "failed": 0}
    assert lines[-1].startswith("sweep three: interrupted by SIGINT") and "sweep resume" in lines[-1]

    st = sweep.status(f, root=root)
    assert [r["run_id"] for r in st["rows"] if r["interrupted"]] == [second["run_id"]]
    out = sweep.format_status(st)
    assert "1/3 done" in out and "0 running, 1 interrupted, 0 failed, 1 pending" in out

    assert sweep.resume(f, backend="ray", root=root, log=lines.append)["done"] == 3
    sweep.run(f, backend="ray", root=ref_root, log=lines.append)
    after, ref = results(db), results(ref_root / "three" / "results.sqlite")
    assert set(after) == set(ref) and len(ref) == 3
    for k, r in after.items():
        assert r["status"] == "done" and r["completions"] == 1
        assert (r["score_mean"], r["score_std"], r["curve"]) == (ref[k]["score_mean"], ref[k]["score_std"], ref[k]["curve"])
    assert after[second["run_id"]]["resumed_from"] == 256 and after[second["run_id"]]["attempts"] == 2
    assert after[first["run_id"]]["finished_at"] == first["finished_at"]  # done runs are not run again
    assert _metrics_steps(after[second["run_id"]]["run_dir"])[:-1] == [128, 256, 384, 512]  # each iteration logged once


# ------------------------------------------------------------------------------------------ the real thing
SIX = {**ONE, "name": "six", "seeds": [0, 1, 2, 3, 4, 5], "steps": 1536}


def _started_sweep(tmp_path, root):
    """`reciperl sweep run` (2 local workers) in its own process group, as a shell runs a foreground job;
    returned once a run is done and the two running ones have a checkpoint, one of them early in training."""
    f = write(tmp_path / "six.yaml", SIX)
    proc = subprocess.Popen([sys.executable, "-m", "reciperl.cli", "sweep", "run", str(f), "--workers", "2",
                             "--sweeps-dir", str(root)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    db = root / "six" / "results.sqlite"
    deadline = time.time() + 120
    while True:
        assert time.time() < deadline, "the sweep did not get going"
        assert proc.poll() is None, f"the sweep ended before it could be interrupted: {proc.communicate()}"
        time.sleep(0.02)
        try:
            con = sqlite3.connect(db)
            rows = con.execute("SELECT run_id, status, worker_pid FROM runs").fetchall()
            con.close()
        except sqlite3.Error:
            continue
        running = sorted((r for r in rows if r[1] == "running"), key=lambda r: not _early(db.parent / "runs" / r[0]))
        if (any(r[1] == "done" for r in rows) and len(running) == 2 and _early(db.parent / "runs" / running[0][0])
                and (db.parent / "runs" / running[1][0] / "checkpoints" / "last.pt").exists()):
            return f, proc, db, running  # the early one first


def _early(run_dir):
    """A checkpoint, and not past half of the run (so that an interrupt lands in training, not in its evaluation)."""
    try:
        return (run_dir / "checkpoints" / "last.pt").exists() and 0 < _metrics_steps(run_dir)[-1] <= 768
    except (OSError, ValueError, IndexError):
        return False


@pytest.mark.slow
@pytest.mark.parametrize("how", ["ctrl-c", "sigterm-driver", "sigterm-worker"])
def test_interrupting_a_local_sweep_starts_nothing_new_and_resume_equals_uninterrupted(tmp_path, how):
    root = tmp_path / "intr"
    f, proc, db, running = _started_sweep(tmp_path, root)
    t_signal = time.time()
    if how == "ctrl-c":
        os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C: the driver and every worker get SIGINT
    elif how == "sigterm-driver":
        os.kill(proc.pid, signal.SIGTERM)  # only the driver: it tells its workers
    else:
        os.kill(running[0][2], signal.SIGTERM)  # only the worker of the early run: it stops, and so does the sweep
    try:
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    took = time.time() - t_signal
    rows = results(db)
    late = {k: r["status"] for k, r in rows.items() if r["started_at"] and r["started_at"] > t_signal}
    # claimed after the signal: only a claim racing the signal, given back untouched
    assert all(s == "pending" and not (db.parent / "runs" / k).exists() for k, s in late.items()), \
        f"runs started after the interrupt: {late}"
    assert not any(r["status"] in ("running", "failed") for r in rows.values()), {k: r["status"] for k, r in rows.items()}
    assert took < 30  # it stopped; it did not finish the queued runs first
    want = {"ctrl-c": "SIGINT", "sigterm-driver": "SIGTERM", "sigterm-worker": "SIGTERM"}[how]
    assert proc.returncode == 128 + getattr(signal, want), (out, err)  # 130 for Ctrl-C, 143 for SIGTERM
    assert err.strip().splitlines()[-1].startswith("interrupted: ") and "sweep resume" in err
    assert f"sweep six: interrupted by {want}" in out.strip().splitlines()[-1], out
    interrupted = {k: r for k, r in rows.items() if backends.is_interrupted(r)}
    assert running[0][0] in interrupted  # the early one was training (the other may have been evaluating: done)
    assert running[1][0] in interrupted or rows[running[1][0]]["status"] == "done"
    steps = {k: backends.checkpoint_step(r["run_dir"]) for k, r in interrupted.items()}
    for k, r in interrupted.items():  # each checkpoint loads and agrees with the run's metrics: nothing torn
        assert steps[k] is not None and f"holds step {steps[k]:,} of 1,536" in r["error"]
        assert _metrics_steps(r["run_dir"])[-1] == steps[k]
    done_before = {k: r["finished_at"] for k, r in rows.items() if r["status"] == "done"}

    assert sweep.resume(f, workers=2, root=root, log=lambda s: None)["done"] == 6
    sweep.run(f, workers=2, root=tmp_path / "ref", log=lambda s: None)
    after, ref = results(db), results(tmp_path / "ref" / "six" / "results.sqlite")
    for k, r in after.items():
        assert r["status"] == "done" and r["completions"] == 1
        assert (r["score_mean"], r["score_std"], r["curve"]) == (ref[k]["score_mean"], ref[k]["score_std"], ref[k]["curve"])
    assert all(after[k]["resumed_from"] == steps[k] and after[k]["attempts"] == 2 for k in interrupted)
    assert all(after[k]["finished_at"] == t for k, t in done_before.items())
