"""Sweeps end to end: a tiny local sweep, kill -9 of the driver then resume, status, the Ray path."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from reciperl.cli import main
from reciperl.experiments import sweep
from reciperl.experiments.store import Store, pid_alive

TINY = {
    "name": "tiny",
    "base": "ppo",
    "envs": ["CartPole-v1"],
    "seeds": 2,
    "steps": 512,
    "eval_episodes": 2,
    "grid": {"lr.lr": [3.0e-4, 1.0e-3]},
    "overrides": {"rollout": {"num_envs": 2, "steps_per_env": 64}, "update.epochs": 2},
}


def write(path, d):
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def results(db):
    with Store(db) as s:
        return {r["run_id"]: r for r in s.rows()}


@pytest.mark.slow
def test_tiny_local_sweep_runs_each_run_once(tmp_path, capsys):
    f = write(tmp_path / "tiny.yaml", TINY)
    root = tmp_path / "sweeps"
    assert main(["sweep", "status", str(f), "--sweeps-dir", str(root)]) == 0
    assert "not started (4 runs planned" in capsys.readouterr().out
    summary = sweep.run(f, workers=2, root=root)
    assert summary["done"] == summary["total"] == 4
    rows = results(root / "tiny" / "results.sqlite")
    _, runs = sweep.plan(f)
    assert set(rows) == {r.run_id for r in runs}
    for r in rows.values():
        assert r["status"] == "done" and r["completions"] == 1 and r["attempts"] == 1
        run_dir = Path(r["run_dir"])
        assert run_dir == (root / "tiny" / "runs" / r["run_id"]).resolve()
        ev = json.loads((run_dir / "eval.json").read_text())
        assert ev["episodes"] == 2 and r["score_mean"] == ev["mean_return"] and r["score_std"] == ev["std_return"]
        assert r["curve"]["final_step"] == 512 and r["curve"]["points"] == 4
        rec = yaml.safe_load(r["recipe_yaml"])
        assert rec["train"]["torch_threads"] == 1 and rec["train"]["total_steps"] == 512
        assert rec["train"]["checkpoint_every"] >= 1 and rec["lr"]["lr"] == r["cell"]["lr.lr"]
        assert (run_dir / "checkpoints" / "last.pt").exists() and (run_dir / "recipe.yaml").exists()
    # the same seeds give the same results with one worker per run after run
    again = results(root / "tiny" / "results.sqlite")
    assert sweep.run(f, workers=1, root=root)["done"] == 4  # nothing left to do: nothing re-run
    after = results(root / "tiny" / "results.sqlite")
    assert all(after[k]["completions"] == 1 and after[k]["finished_at"] == again[k]["finished_at"] for k in after)
    capsys.readouterr()
    assert main(["sweep", "status", str(f), "--sweeps-dir", str(root)]) == 0
    out = capsys.readouterr().out
    assert "4/4 done (100%)" in out and all(k in out for k in rows)
    # another scale is another experiment: refused on the same sweep directory
    assert main(["sweep", "run", str(f), "--scale", "0.5", "--sweeps-dir", str(root)]) == 2
    assert "was started with --scale 1" in capsys.readouterr().err
    assert main(["sweep", "resume", str(tmp_path / "tiny.yaml"), "--sweeps-dir", str(tmp_path / "elsewhere")]) == 2
    assert "nothing was run yet" in capsys.readouterr().err


KILL = {**TINY, "name": "kill", "grid": None, "seeds": [0, 1, 2, 3, 4, 5], "steps": 1536, "checkpoint_every": 1}
KILL = {k: v for k, v in KILL.items() if v is not None}


@pytest.mark.slow
def test_kill_driver_then_resume_completes_every_run_once_with_identical_results(tmp_path):
    f = write(tmp_path / "kill.yaml", KILL)
    killed_root, ref_root = tmp_path / "killed", tmp_path / "ref"
    db = killed_root / "kill" / "results.sqlite"
    proc = subprocess.Popen([sys.executable, "-m", "reciperl.cli", "sweep", "run", str(f), "--workers", "1",
                             "--sweeps-dir", str(killed_root)], cwd=tmp_path, stdout=subprocess.DEVNULL)
    deadline = time.time() + 90
    victim = None
    try:
        while victim is None:
            assert time.time() < deadline, "the sweep did not get going"
            assert proc.poll() is None, "the sweep finished before it could be killed"
            time.sleep(0.02)
            if not db.exists():
                continue
            try:
                con = sqlite3.connect(db)
                rows = con.execute("SELECT run_id, status, worker_pid FROM runs").fetchall()
                con.close()
            except sqlite3.Error:
                continue
            done = [r for r in rows if r[1] == "done"]
            running = [r for r in rows if r[1] == "running"]
            # kill after the first run is done, while the next one has a checkpoint (mid-run)
            if done and running and (db.parent / "runs" / running[0][0] / "checkpoints" / "last.pt").exists():
                victim = running[0]
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    # the orphaned pool worker notices and exits; its run stays 'running' until resume reclaims it
    t = time.time()
    while pid_alive(victim[2]) and time.time() - t < 10:
        time.sleep(0.05)
    assert not pid_alive(victim[2])
    before = results(db)
    assert before[victim[0]]["status"] == "running"
    done_before = {k for k, r in before.items() if r["status"] == "done"}
    assert 1 <= len(done_before) < 6
    eval_mtimes = {k: os.stat(Path(before[k]["run_dir"]) / "eval.json").st_mtime_ns for k in done_before}

    st = sweep.status(f, root=killed_root)
    assert {r["run_id"] for r in st["rows"] if r["interrupted"]} == {victim[0]}
    assert sweep.resume(f, workers=1, root=killed_root)["done"] == 6
    after = results(db)

    sweep.run(f, workers=2, root=ref_root)  # the same sweep, uninterrupted
    ref = results(ref_root / "kill" / "results.sqlite")
    assert set(after) == set(ref) and len(after) == 6
    for k, r in after.items():
        assert r["status"] == "done" and r["completions"] == 1
        assert (r["score_mean"], r["score_std"], r["curve"]) == (ref[k]["score_mean"], ref[k]["score_std"], ref[k]["curve"])
    for k in done_before:  # finished runs were not run again
        assert after[k]["attempts"] == 1 and after[k]["finished_at"] == before[k]["finished_at"]
        assert os.stat(Path(after[k]["run_dir"]) / "eval.json").st_mtime_ns == eval_mtimes[k]
    v = after[victim[0]]
    assert v["attempts"] == 2 and v["resumed_from"] > 0  # resumed from its checkpoint, not restarted
    steps = [int(x.split(",")[0]) for x in (Path(v["run_dir"]) / "metrics.csv").read_text().splitlines()[1:]]
    assert steps[:-1] == list(range(128, 1537, 128))  # every iteration logged once (the last row is the eval)


class _Ref:
    """A task's result, computed when the driver first waits for it (as Ray runs tasks while the driver waits)."""

    def __init__(self, fn, args):
        self.fn, self.args = fn, args
        self.state = "pending"  # -> done | cancelled
        self.value = None

    def resolve(self):
        if self.state == "pending":
            self.value, self.state = self.fn(*self.args), "done"


class TaskCancelledError(Exception):
    pass


class FakeRay:
    """Stands in for Ray when it is not installed: runs each task inline, in this process, one at a time."""

    def __init__(self):
        self.initialized = False
        self.init_kwargs = None
        self.options = None
        self.cancelled = []

    def is_initialized(self):
        return self.initialized

    def init(self, **kw):
        self.initialized, self.init_kwargs = True, kw

    def shutdown(self):
        self.initialized = False

    def remote(self, **options):
        self.options = options

        def wrap(fn):
            class Remote:
                @staticmethod
                def remote(*args):
                    return _Ref(fn, args)

            return Remote

        return wrap

    def wait(self, refs, num_returns=1, timeout=None):
        refs[0].resolve()
        return refs[:num_returns], refs[num_returns:]

    def cancel(self, ref):
        if ref.state == "pending":
            ref.state = "cancelled"
            self.cancelled.append(ref)

    def get(self, ref):
        if ref.state == "cancelled":
            raise TaskCancelledError("cancelled")
        return ref.value


@pytest.mark.slow
def test_ray_backend_path_records_the_same_results(tmp_path, monkeypatch):
    f = write(tmp_path / "tiny.yaml", {**TINY, "seeds": 1})
    fake = FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    res = sweep.run(f, backend="ray", workers=2, root=tmp_path / "ray", address="ray://head:10001", max_retries=3)
    assert res["done"] == 2
    # Ray retries nothing itself (a retry the store cannot see): the driver does, recording each loss
    assert fake.options == {"num_cpus": 1, "max_retries": 0} and fake.init_kwargs["address"] == "ray://head:10001"
    assert not fake.initialized  # the backend shut down the Ray it started
    got = results(tmp_path / "ray" / "tiny" / "results.sqlite")
    assert all(r["status"] == "done" and r["completions"] == 1 and r["attempts"] == 1 for r in got.values())
    monkeypatch.delitem(sys.modules, "ray")
    sweep.run(f, workers=1, root=tmp_path / "local")
    ref = results(tmp_path / "local" / "tiny" / "results.sqlite")
    assert {k: (r["score_mean"], r["score_std"]) for k, r in got.items()} == {k: (r["score_mean"], r["score_std"]) for k, r in ref.items()}


class WorkerCrashedError(Exception):
    """What ``ray.get`` raises for a task whose worker process died (named as Ray names it)."""


class DyingRay(FakeRay):
    """FakeRay whose first ``deaths`` tasks lose their worker before they run."""

    def __init__(self, deaths):
        super().__init__()
        self.deaths = deaths

    def wait(self, refs, num_returns=1, timeout=None):
        if self.deaths > 0 and refs[0].state == "pending":
            self.deaths -= 1
            refs[0].state = "dead"
            return refs[:num_returns], refs[num_returns:]
        return super().wait(refs, num_returns, timeout)

    def get(self, ref):
        if ref.state == "dead":
            raise WorkerCrashedError("The worker died unexpectedly while executing this task. (SIGKILL)")
        return super().get(ref)


def test_a_lost_ray_worker_is_recorded_and_its_run_retried_once(tmp_path, monkeypatch):
    f = write(tmp_path / "tiny.yaml", {**TINY, "seeds": 1, "grid": {"lr.lr": [1e-3]}, "steps": 128})
    monkeypatch.setitem(sys.modules, "ray", DyingRay(deaths=1))
    lines = []
    res = sweep.run(f, backend="ray", root=tmp_path / "s", log=lines.append)
    assert res["done"] == 1 and res["failed"] == 0
    (row,) = results(tmp_path / "s" / "tiny" / "results.sqlite").values()
    # two claims (the lost attempt and its retry), one result
    assert row["status"] == "done" and row["attempts"] == 2 and row["completions"] == 1 and row["error"] is None
    lost = [x for x in lines if "LOST" in x]
    assert len(lost) == 1 and "worker lost: WorkerCrashedError: The worker died" in lost[0], lines
    assert "retrying from the start (no checkpoint yet)" in lost[0]


def test_a_run_whose_worker_keeps_dying_fails_after_max_retries(tmp_path, monkeypatch):
    f = write(tmp_path / "tiny.yaml", {**TINY, "seeds": 1, "grid": {"lr.lr": [1e-3]}, "steps": 128})
    monkeypatch.setitem(sys.modules, "ray", DyingRay(deaths=5))
    lines = []
    res = sweep.run(f, backend="ray", root=tmp_path / "s", max_retries=1, log=lines.append)
    assert res["failed"] == 1 and res["done"] == 0
    (row,) = results(tmp_path / "s" / "tiny" / "results.sqlite").values()
    assert row["status"] == "failed" and "its worker died 2 times" in row["error"] and row["attempts"] == 3
    assert sum("LOST" in x for x in lines) == 2 and "not retried: it was handed out 2 times" in lines[-3] + lines[-2], lines


@pytest.mark.slow  # starts a real local Ray (~10 s on a 2-core shared CPU) and trains a run twice
def test_real_ray_worker_killed_is_retried_and_recorded(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    from reciperl.experiments import backends

    real = backends.run_task

    def killed_once(task):  # a nested function: Ray ships it by value, the worker runs it
        import os
        import signal as sig
        from pathlib import Path as P

        mark = P(task["sweep_dir"]) / "killed-once"
        if not mark.exists():
            mark.write_text(str(os.getpid()))
            os.kill(os.getpid(), sig.SIGKILL)  # the worker process dies, as under the OOM killer or kill -9
        return real(task)

    monkeypatch.setattr(backends, "run_task", killed_once)
    f = write(tmp_path / "tiny.yaml", {**TINY, "seeds": 1, "grid": {"lr.lr": [1e-3]}, "steps": 128})
    lines = []
    res = sweep.run(f, backend="ray", workers=1, root=tmp_path / "s", log=lines.append)
    assert res["done"] == 1
    (row,) = results(tmp_path / "s" / "tiny" / "results.sqlite").values()
    assert row["status"] == "done" and row["attempts"] == 2 and row["completions"] == 1
    assert sum("LOST" in x for x in lines) == 1 and (tmp_path / "s" / "tiny" / "killed-once").exists()


def test_ray_missing_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    f = write(tmp_path / "tiny.yaml", TINY)
    assert main(["sweep", "run", str(f), "--backend", "ray", "--sweeps-dir", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "pip install 'ray>=2.9'" in err
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
def test_real_ray_agrees_with_local(tmp_path):
    pytest.importorskip("ray")
    f = write(tmp_path / "tiny.yaml", {**TINY, "seeds": 1})
    sweep.run(f, backend="ray", workers=2, root=tmp_path / "ray")
    sweep.run(f, workers=2, root=tmp_path / "local")
    got, ref = (results(tmp_path / d / "tiny" / "results.sqlite") for d in ("ray", "local"))
    assert {k: r["score_mean"] for k, r in got.items()} == {k: r["score_mean"] for k, r in ref.items()}
    assert all(r["status"] == "done" and r["completions"] == 1 for r in got.values())


def test_failed_runs_are_recorded_and_retried_by_resume(tmp_path, monkeypatch, capsys):
    from reciperl.experiments import backends

    f = write(tmp_path / "tiny.yaml", {**TINY, "seeds": 1, "grid": {"lr.lr": [1e-3]}})
    real = backends.execute_run

    def boom(run, recipe, runs_root):
        raise RuntimeError("diverged on purpose")

    monkeypatch.setitem(sys.modules, "ray", FakeRay())  # in-process tasks, so the patch applies
    monkeypatch.setattr(backends, "execute_run", boom)
    res = sweep.run(f, backend="ray", root=tmp_path / "s")
    assert res["failed"] == 1 and res["done"] == 0
    (row,) = results(tmp_path / "s" / "tiny" / "results.sqlite").values()
    assert row["status"] == "failed" and "diverged on purpose" in row["error"] and row["completions"] == 0
    capsys.readouterr()
    assert main(["sweep", "status", str(f), "--sweeps-dir", str(tmp_path / "s")]) == 0
    assert "RuntimeError: diverged on purpose" in capsys.readouterr().out
    # run does not retry a failed run; resume does
    assert sweep.run(f, backend="ray", root=tmp_path / "s")["failed"] == 1
    monkeypatch.setattr(backends, "execute_run", real)
    assert sweep.resume(f, backend="ray", root=tmp_path / "s")["done"] == 1
    (row,) = results(tmp_path / "s" / "tiny" / "results.sqlite").values()
    assert row["status"] == "done" and row["attempts"] == 2 and row["completions"] == 1 and row["error"] is None


def test_worker_task_claims_runs_once(tmp_path):
    from reciperl.experiments.backends import run_task
    from reciperl.experiments.sweep import _records

    f = write(tmp_path / "tiny.yaml", {**TINY, "seeds": 1, "grid": {"lr.lr": [1e-3]}})
    spec, (r,) = sweep.plan(f)
    rows, recipes = _records(spec, [r])
    db = tmp_path / "results.sqlite"
    with Store(db) as s:
        s.add_runs(rows)
    task = {"run": r.to_dict(), "recipe": recipes[r.run_id], "sweep_dir": str(tmp_path), "db": str(db)}
    out = run_task(task)
    assert out["status"] == "done" and out["recorded"] and out["resumed_from"] == 0
    assert run_task(task) == {"run_id": r.run_id, "status": "skipped"}  # done: never run twice
    row = results(db)[r.run_id]
    assert row["completions"] == 1 and row["score_mean"] == out["score_mean"]
