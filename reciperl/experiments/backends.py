"""Backends that execute a sweep's runs: ``local`` (a process pool) and ``ray`` (Ray tasks).

Both run the same task function, :func:`run_task`, on a task dict (picklable, JSON-like)::

    {"run": RunSpec.to_dict(), "recipe": to_dict(recipe), "sweep_dir": str,
     "db": str | None, "claim": str | None}

With ``db`` set (the local backend) the worker claims the run in the store itself, keeps the claim
fresh with a heartbeat thread and records the result; without it (Ray, whose workers may be on other
machines where SQLite's WAL is not safe) the driver has claimed the run and records what the task
returns. A run whose directory holds a checkpoint resumes from it (bit for bit on CPU); otherwise it
trains from scratch with ``train.checkpoint_every`` set, so an interrupted run loses at most a few
iterations. Training errors are recorded as ``failed`` (deterministic: retrying the same seed fails the
same way); only a dead worker is retried.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from reciperl.experiments.spec import RunSpec, SweepError
from reciperl.experiments.store import HOST, Heartbeat, Store

OnResult = Callable[[dict[str, Any]], None]


# --------------------------------------------------------------------------------------- the task
def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Execute one run of a sweep; returns ``{"run_id", "status": done|failed|skipped, ...}``."""
    run = RunSpec.from_dict(task["run"])
    db = task.get("db")
    claim = task.get("claim")
    store = beat = None
    if db:
        store = Store(db, stale_after=task.get("stale_after", 300.0))
        claim = store.claim(run.run_id)
        if claim is None:  # done, or held by a live worker elsewhere: never run twice
            store.close()
            return {"run_id": run.run_id, "status": "skipped"}
        beat = Heartbeat(db, {run.run_id: claim}, interval=task.get("heartbeat_s", 10.0))
    try:
        try:
            result = execute_run(run, task["recipe"], Path(task["sweep_dir"]) / "runs")
        except Exception as e:  # noqa: BLE001 - recorded, not raised: the sweep goes on
            tb = traceback.format_exc(limit=8)
            result = {"run_id": run.run_id, "status": "failed", "error": f"{type(e).__name__}: {e}\n{tb}",
                      "run_dir": str(Path(task["sweep_dir"]) / "runs" / run.run_id)}
        if beat is not None:
            beat.stop()
            beat = None
        if store is not None:
            if result["status"] == "done":
                result["recorded"] = store.mark_done(run.run_id, claim, result)
            else:
                result["recorded"] = store.mark_failed(run.run_id, claim, result["error"], result.get("run_dir"))
        return result
    finally:
        if beat is not None:
            beat.stop()
        if store is not None:
            store.close()


def execute_run(run: RunSpec, recipe: dict[str, Any], runs_root: Path) -> dict[str, Any]:
    """Train (or resume) one run in ``runs_root/<run_id>`` and evaluate it deterministically."""
    import json

    from reciperl.api import finish
    from reciperl.io.checkpoint import CheckpointError
    from reciperl.io.rundir import checkpoint_path, create_run_dir
    from reciperl.learn.runner import Trainer
    from reciperl.recipe.overrides import from_dict, save_yaml

    t0 = time.perf_counter()
    run_dir = runs_root / run.run_id
    ckpt = checkpoint_path(run_dir)
    trainer = None
    resumed_from = 0
    if ckpt.exists():
        try:
            trainer = Trainer.from_checkpoint(ckpt, run_dir=run_dir, env=run.env)
            resumed_from = trainer.global_step
        except CheckpointError:
            trainer = None  # unreadable: start over (the run is deterministic, nothing is lost but time)
    if trainer is None:
        if run_dir.exists():  # interrupted before its first checkpoint
            shutil.rmtree(run_dir)
        r = from_dict(recipe)
        run_dir = create_run_dir(run.run_id, runs_root)
        save_yaml(r, run_dir / "recipe.yaml")
        (run_dir / "run.json").write_text(json.dumps(run.to_dict(), indent=2, default=str))
        trainer = Trainer(r, run.env, seed=run.seed, run_dir=run_dir, env_id=run.env)
    res = finish(trainer, run.eval_episodes)
    ev = res.eval
    return {
        "run_id": run.run_id,
        "status": "done",
        "score_mean": float(ev["mean_return"]),
        "score_std": float(ev["std_return"]),
        "score_episodes": int(ev["episodes"]),
        "curve": curve_summary(run_dir / "metrics.csv"),
        "wall_time": time.perf_counter() - t0,
        "train_time": res.wall_time,
        "steps": res.steps,
        "run_dir": str(run_dir),
        "resumed_from": resumed_from,
    }


def curve_summary(metrics_csv: str | Path, key: str = "charts/episodic_return") -> dict[str, Any]:
    """Final, best, first and step-normalised area under the curve of ``key`` in a metrics.csv."""
    from reciperl.io.logging import read_metrics

    path = Path(metrics_csv)
    if not path.exists():
        return {}
    pts = [(r["global_step"], r[key]) for r in read_metrics(path) if key in r and "global_step" in r]
    if not pts:
        return {"key": key, "points": 0}
    xs = [x for x, _ in pts]
    ys = [y for _, y in pts]
    if len(pts) > 1 and xs[-1] > xs[0]:
        area = sum((xs[i + 1] - xs[i]) * (ys[i] + ys[i + 1]) / 2 for i in range(len(pts) - 1))
        auc = area / (xs[-1] - xs[0])
    else:
        auc = ys[-1]
    return {"key": key, "points": len(pts), "first": ys[0], "final": ys[-1], "best": max(ys), "auc": auc,
            "final_step": int(xs[-1])}


# --------------------------------------------------------------------------------------- local
def _init_worker(parent_pid: int) -> None:
    """Pool worker start-up: one BLAS/OpenMP thread, and exit when the driver dies (even by kill -9)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)  # orphaned: the run stays 'running' and is reclaimed on resume
            time.sleep(0.2)

    threading.Thread(target=watch, daemon=True, name="reciperl-orphan-watch").start()


def run_local(tasks: list[dict[str, Any]], workers: int, on_result: OnResult) -> None:
    """Run ``tasks`` in a spawn-context process pool of ``workers`` processes.

    A worker that dies (OOM killer, segfault) breaks the pool; the runs it held stay ``running`` with a
    dead pid, and the driver's next round reclaims them.
    """
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    if not tasks:
        return
    workers = max(1, min(workers, len(tasks)))
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_init_worker, initargs=(os.getpid(),))
    try:
        futs = {ex.submit(run_task, t): t for t in tasks}
        for f in as_completed(futs):
            try:
                res = f.result()
            except BrokenProcessPool:
                break  # the remaining runs are picked up by the next round
            on_result(res)
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown(wait=True)


# --------------------------------------------------------------------------------------- ray
def import_ray() -> Any:
    try:
        import ray  # noqa: PLC0415
    except ImportError:
        raise SweepError("the ray backend needs Ray, which is not installed: pip install 'ray>=2.9' "
                         "(or use --backend local)") from None
    return ray


def start_ray(address: str | None, num_cpus: int) -> bool:
    """Join ``address`` or start a local Ray with ``num_cpus``; True when this call started it."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    return True


def run_ray(tasks: list[dict[str, Any]], workers: int | None, on_result: OnResult, address: str | None = None,
            max_retries: int = 2) -> None:
    """Run ``tasks`` as Ray tasks (one CPU each); a task whose worker dies is retried ``max_retries`` times.

    ``address`` joins an existing cluster (``ray://host:10001`` or ``auto``); otherwise a local Ray
    instance with ``workers`` CPUs is started. On a cluster the sweep directory must be on a file
    system every node sees (checkpoints and run directories are written by the workers), and reciperl
    must be installed on every node.
    """
    ray = import_ray()
    if not tasks:
        return
    started = start_ray(address, workers or os.cpu_count() or 1)
    try:
        remote = ray.remote(num_cpus=1, max_retries=max_retries)(run_task)
        refs = {remote.remote(t): t for t in tasks}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                t = refs[ref]
                try:
                    res = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - the worker died more than max_retries times
                    res = {"run_id": t["run"]["run_id"], "status": "failed",
                           "error": f"ray task failed after {max_retries} retries: {type(e).__name__}: {e}"}
                on_result(res)
    finally:
        if started:
            ray.shutdown()


BACKENDS = ("local", "ray")

__all__ = ["run_task", "execute_run", "curve_summary", "run_local", "run_ray", "import_ray", "BACKENDS", "HOST"]
