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
same way); only a dead worker is retried. A Ray task whose worker is lost (killed, out of memory, its
node gone) comes back as ``lost``: the driver records it in the store (the run ``pending`` again with
a ``worker lost: ...`` note; the retry's claim counts in ``attempts``) and hands it out again, up to
``max_retries`` times; the retry continues from the run's last checkpoint.

Interruption (Ctrl-C, SIGTERM, SIGHUP): a run that is training saves its last completed iteration
(the trainer does that on its own signal, or when the driver asks through :class:`Interrupt`) and is
recorded ``pending`` with an ``interrupted: ...`` note (not failed, not done), so the next ``run`` or
``resume`` continues it from that checkpoint. From the first interrupt on, no new run is claimed:
the driver cancels what it has not handed out, and a worker that was interrupted, or whose driver
was, refuses the tasks still queued for it. A second interrupt stops the driver at once (its
workers are killed; their runs stay ``running`` with a dead pid and are reclaimed, as after
``kill -9``).
"""

from __future__ import annotations

import os
import shutil
import signal
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from reciperl.experiments.spec import RunSpec, SweepError
from reciperl.experiments.store import HOST, Heartbeat, Store
from reciperl.io.checkpoint import write_atomic

OnResult = Callable[[dict[str, Any]], None]
INTERRUPTED = "interrupted"  # the note (error column) of a run that an interrupt sent back to pending
STOP_SIGNALS = tuple(s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None)


class Interrupt:
    """The driver's interruption state: ``signum`` of the first interrupt (None while there is none).

    The driver's signal handler (or a worker's ``interrupted`` result) calls :meth:`request`; the
    backends poll :attr:`requested`, stop handing out runs and let the running ones checkpoint.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.shared: Any = None  # the local pool's shared stop value, written at once (safe in a signal handler)

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def request(self, signum: int) -> None:
        if self.signum is None:
            self.signum = int(signum)
        if self.shared is not None:
            self.shared.value = self.signum

    @property
    def name(self) -> str:
        return signal_name(self.signum)


def signal_name(signum: int | None) -> str:
    try:
        return signal.Signals(signum).name  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return f"signal {signum}"


class _WorkerStop:
    """A pool worker's stop flag: set by the worker's own signal or by its driver (shared value)."""

    def __init__(self, shared: Any = None) -> None:
        self.signum: int | None = None
        self.shared = shared

    def request(self, signum: int) -> None:
        if self.signum is None:
            self.signum = int(signum)

    def poll(self) -> int | None:
        if self.signum is None and self.shared is not None and self.shared.value:
            self.signum = int(self.shared.value)
        return self.signum


_WORKER_STOP: _WorkerStop | None = None  # set in pool workers only (by _init_worker)


def checkpoint_step(run_dir: str | Path) -> int | None:
    """The env steps of the checkpoint in ``run_dir`` (None when there is none or it does not load)."""
    from reciperl.io.checkpoint import load_checkpoint
    from reciperl.io.rundir import checkpoint_path

    path = checkpoint_path(run_dir)
    if not path.exists():
        return None
    try:
        return int(load_checkpoint(path)["runner"]["counters"]["global_step"])
    except Exception:  # noqa: BLE001 - unreadable: the run starts over
        return None


def interrupted_note(signum: int | None, step: int | None, steps: int) -> str:
    where = (f"its checkpoint holds step {step:,} of {steps:,}" if step is not None
             else "it had no checkpoint yet and starts over")
    return f"{INTERRUPTED} by {signal_name(signum)}: {where}; `reciperl sweep resume` continues it"


def is_interrupted(row: dict[str, Any]) -> bool:
    """A run an interrupt sent back to ``pending`` (it continues from its checkpoint)."""
    return row["status"] == "pending" and str(row.get("error") or "").startswith(INTERRUPTED)


_STOP_CALLBACK: Any = None


def _stop_callback() -> Any:
    """A trainer callback that stops training (last completed iteration saved) once this worker must stop."""
    global _STOP_CALLBACK
    if _STOP_CALLBACK is None:
        from reciperl.learn.callbacks import Callback
        from reciperl.learn.runner import TrainingInterrupted

        class StopWhenAsked(Callback):
            def check(self) -> None:
                stop = _WORKER_STOP
                if stop is not None and stop.poll() is not None:  # this worker's signal, or the driver's request
                    raise TrainingInterrupted(stop.signum)  # type: ignore[arg-type]

            def on_training_start(self, runner: Any) -> None:
                self.check()

            def on_step(self, runner: Any, step: Any) -> None:
                self.check()

        _STOP_CALLBACK = StopWhenAsked
    return _STOP_CALLBACK()


# --------------------------------------------------------------------------------------- the task
def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Execute one run of a sweep; returns ``{"run_id", "status": done|failed|interrupted|skipped|cancelled, ...}``.

    ``interrupted``: a signal (or the driver) stopped it; its last completed iteration is saved and,
    with ``db``, the run is back to ``pending`` with an ``interrupted`` note. ``cancelled``: this
    worker was stopped before it took the run (nothing was claimed, or the claim was given back).
    A pool worker that has been stopped adds ``worker_stopped`` (the signal number) to whatever it
    returns, even to a run that finished its evaluation after the signal: the driver stops the sweep.
    """
    res = _run_task(task)
    stop = _WORKER_STOP
    if stop is not None and stop.poll() is not None:
        res["worker_stopped"] = stop.signum
    return res


def _run_task(task: dict[str, Any]) -> dict[str, Any]:
    run = RunSpec.from_dict(task["run"])
    stop = _WORKER_STOP
    if stop is not None and stop.poll() is not None:  # interrupted: this worker starts nothing new
        return {"run_id": run.run_id, "status": "cancelled"}
    db = task.get("db")
    claim = task.get("claim")
    run_dir = str(Path(task["sweep_dir"]) / "runs" / run.run_id)
    store = beat = None
    if db:
        store = Store(db, stale_after=task.get("stale_after", 300.0))
        claim = store.claim(run.run_id)
        if claim is None:  # done, or held by a live worker elsewhere: never run twice
            store.close()
            return {"run_id": run.run_id, "status": "skipped"}
        beat = Heartbeat(db, {run.run_id: claim}, interval=task.get("heartbeat_s", 10.0))
    try:
        if stop is not None and store is not None and stop.poll() is not None:  # stopped while it claimed: give the run back
            beat.stop()  # type: ignore[union-attr]
            beat = None
            step = checkpoint_step(run_dir)
            note = interrupted_note(stop.signum, step, run.steps) if step is not None else None
            store.mark_interrupted(run.run_id, claim, note)  # type: ignore[arg-type]
            return {"run_id": run.run_id, "status": "cancelled"}
        try:
            result = execute_run(run, task["recipe"], Path(task["sweep_dir"]) / "runs")
        except KeyboardInterrupt as e:  # Ctrl-C, SIGTERM, SIGHUP or the driver: the trainer saved its last iteration
            signum = int(getattr(e, "signum", signal.SIGINT))
            if stop is not None:
                stop.request(signum)
            step = checkpoint_step(run_dir)
            result = {"run_id": run.run_id, "status": "interrupted", "signum": signum, "checkpoint_step": step,
                      "run_dir": run_dir, "note": interrupted_note(signum, step, run.steps)}
        except Exception as e:  # noqa: BLE001 - recorded, not raised: the sweep goes on
            tb = traceback.format_exc(limit=8)
            result = {"run_id": run.run_id, "status": "failed", "error": f"{type(e).__name__}: {e}\n{tb}",
                      "run_dir": run_dir}
        if beat is not None:
            beat.stop()
            beat = None
        if store is not None:
            if result["status"] == "done":
                result["recorded"] = store.mark_done(run.run_id, claim, result)
            elif result["status"] == "interrupted":
                result["recorded"] = store.mark_interrupted(run.run_id, claim, result["note"], run_dir)
            else:
                result["recorded"] = store.mark_failed(run.run_id, claim, result["error"], result.get("run_dir"))
        return result
    finally:
        if beat is not None:
            beat.stop()
        if store is not None:
            store.close()


def execute_run(run: RunSpec, recipe: dict[str, Any], runs_root: Path) -> dict[str, Any]:
    """Train (or resume) one run in ``runs_root/<run_id>`` and evaluate it deterministically.

    A multi-agent env id (``reciperl/Combat-v0``) makes it a self-play run: both sides learn
    (:func:`reciperl.selfplay.runner.execute_selfplay_run`).
    """
    import json

    from reciperl.api import finish
    from reciperl.envs.multiagent import MULTIAGENT_ENVS
    from reciperl.io.checkpoint import CheckpointError
    from reciperl.io.rundir import checkpoint_path, create_run_dir
    from reciperl.learn.runner import Trainer
    from reciperl.recipe.overrides import from_dict, save_yaml

    if run.env in MULTIAGENT_ENVS:  # both sides learn: a self-play run (reciperl.selfplay.runner)
        from reciperl.selfplay.runner import execute_selfplay_run

        return execute_selfplay_run(run, recipe, runs_root, callbacks=[_stop_callback()])
    t0 = time.perf_counter()
    run_dir = runs_root / run.run_id
    ckpt = checkpoint_path(run_dir)
    trainer = None
    resumed_from = 0
    if ckpt.exists():
        try:
            trainer = Trainer.from_checkpoint(ckpt, run_dir=run_dir, env=run.env, callbacks=[_stop_callback()])
            resumed_from = trainer.global_step
        except CheckpointError:
            trainer = None  # unreadable: start over (the run is deterministic, nothing is lost but time)
    if trainer is None:
        if run_dir.exists():  # interrupted before its first checkpoint
            shutil.rmtree(run_dir)
        r = from_dict(recipe)
        run_dir = create_run_dir(run.run_id, runs_root)
        save_yaml(r, run_dir / "recipe.yaml")
        write_atomic(run_dir / "run.json", json.dumps(run.to_dict(), indent=2, default=str).encode(), what="run metadata")
        trainer = Trainer(r, run.env, seed=run.seed, run_dir=run_dir, env_id=run.env, callbacks=[_stop_callback()])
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
def _init_worker(parent_pid: int, shared_stop: Any = None) -> None:
    """Pool worker start-up: one BLAS/OpenMP thread, exit when the driver dies (even by kill -9), stop on signals.

    SIGINT, SIGTERM and SIGHUP never kill a worker between two statements: while a run trains, the
    trainer's own handlers stop it (last completed iteration saved); anywhere else the signal only
    sets the stop flag, which ends training at its next step and makes the worker refuse new runs.
    The driver asks for the same through ``shared_stop`` (a shared int: the signal number).
    """
    global _WORKER_STOP
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    stop = _WorkerStop(shared_stop)
    _WORKER_STOP = stop

    def on_signal(signum: int, frame: Any) -> None:
        stop.request(signum)

    for sig in STOP_SIGNALS:
        try:
            signal.signal(sig, on_signal)
        except (ValueError, OSError):
            pass

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)  # orphaned: the run stays 'running' and is reclaimed on resume
            time.sleep(0.2)

    threading.Thread(target=watch, daemon=True, name="reciperl-orphan-watch").start()


def _kill_workers(ex: Any) -> None:
    for p in list((getattr(ex, "_processes", None) or {}).values()):
        try:
            p.kill()
        except (OSError, AttributeError):
            pass


def run_local(tasks: list[dict[str, Any]], workers: int, on_result: OnResult, interrupt: Interrupt | None = None,
              log: Callable[[str], None] | None = None) -> None:
    """Run ``tasks`` in a spawn-context process pool of ``workers`` processes.

    A worker that dies (OOM killer, segfault) breaks the pool; the runs it held stay ``running`` with a
    dead pid, and the driver's next round reclaims them. Once ``interrupt`` is requested (the driver's
    signal, or a worker's ``interrupted`` result) nothing new starts: tasks not handed out are
    cancelled, the workers are told to stop (their runs save the last completed iteration and are
    recorded as interrupted) and this returns when every running task has answered. An exception
    here (a second Ctrl-C) kills the workers at once.
    """
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    if not tasks:
        return
    workers = max(1, min(workers, len(tasks)))
    ctx = mp.get_context("spawn")
    shared_stop = ctx.Value("i", 0, lock=False)  # one int written by the driver only, read by the workers
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(os.getpid(), shared_stop))
    stopping = False
    if interrupt is not None:
        interrupt.shared = shared_stop
        if interrupt.requested:
            shared_stop.value = interrupt.signum
    pending: set[Any] = set()

    def check() -> bool:
        if interrupt is None or not interrupt.requested:
            return False
        shared_stop.value = interrupt.signum  # the workers stop training at their next env step and claim nothing
        for f in pending:
            f.cancel()  # not handed out yet (one handed out but not started: its worker refuses it)
        if log is not None:
            log(f"interrupted by {interrupt.name}: starting no new runs; the running ones save their last "
                f"completed iteration (interrupt again to stop at once)")
        return True

    try:
        pending = {ex.submit(run_task, t) for t in tasks}
        broken = False
        while pending and not broken:
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            if not stopping:
                stopping = check()
            for f in done:
                if f.cancelled():
                    continue
                try:
                    res = f.result()
                except BrokenProcessPool:
                    broken = True  # the remaining runs are picked up by the next round
                    break
                sig = res.get("worker_stopped") or (res.get("signum") if res["status"] == "interrupted" else None)
                if sig and interrupt is not None:
                    interrupt.request(sig)  # a worker was stopped by a signal: the whole sweep stops
                on_result(res)
    except BaseException as e:
        shared_stop.value = interrupt.signum if interrupt is not None and interrupt.signum else signal.SIGTERM
        if isinstance(e, KeyboardInterrupt):  # the second interrupt: stop at once (as safe as kill -9)
            _kill_workers(ex)
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        if interrupt is not None:
            interrupt.shared = None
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


LOST = "worker lost"  # the note (error column) of a run whose Ray worker died; the driver hands it out again


def run_ray(tasks: list[dict[str, Any]], workers: int | None, on_result: OnResult, address: str | None = None,
            max_retries: int = 2, interrupt: Interrupt | None = None, log: Callable[[str], None] | None = None) -> None:
    """Run ``tasks`` as Ray tasks (one CPU each); a task whose worker dies is reported ``lost``.

    Ray itself retries nothing (``max_retries=0`` on the task): a retry Ray made on its own would
    be invisible to the store, so the driver does it (:func:`reciperl.experiments.sweep.run` records
    each loss and hands the run out again, at most ``max_retries`` times, from its checkpoint).
    ``address`` joins an existing cluster (``ray://host:10001`` or ``auto``); otherwise a local Ray
    instance with ``workers`` CPUs is started. On a cluster the sweep directory must be on a file
    system every node sees (checkpoints and run directories are written by the workers), and reciperl
    must be installed on every node. Once ``interrupt`` is requested the remaining tasks are cancelled
    (a running one gets a KeyboardInterrupt: it saves its last completed iteration) and each is
    reported ``interrupted``.
    """
    ray = import_ray()
    if not tasks:
        return
    started = start_ray(address, workers or os.cpu_count() or 1)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        refs = {remote.remote(t): t for t in tasks}
        pending = list(refs)
        stopping = False
        while pending:
            if interrupt is not None and interrupt.requested and not stopping:
                stopping = True
                if log is not None:
                    log(f"interrupted by {interrupt.name}: starting no new runs; the running ones save their last "
                        f"completed iteration (interrupt again to stop at once)")
                cancel = getattr(ray, "cancel", None)
                for ref in pending if cancel is not None else ():
                    try:
                        cancel(ref)
                    except Exception:  # noqa: BLE001 - already finished
                        pass
            done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            for ref in done:
                t = refs[ref]
                run_dir = str(Path(t["sweep_dir"]) / "runs" / t["run"]["run_id"])
                try:
                    res = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - cancelled, or its worker died (run_task itself never raises)
                    if stopping:
                        res = {"run_id": t["run"]["run_id"], "status": "interrupted", "signum": interrupt.signum,  # type: ignore[union-attr]
                               "run_dir": run_dir}
                    else:
                        why = " ".join(str(e).split())[:300]
                        res = {"run_id": t["run"]["run_id"], "status": "lost", "run_dir": run_dir,
                               "checkpoint_step": checkpoint_step(run_dir), "error": f"{LOST}: {type(e).__name__}: {why}"}
                if res["status"] == "interrupted" and interrupt is not None:
                    interrupt.request(res.get("signum") or signal.SIGINT)
                on_result(res)
    finally:
        if started:
            ray.shutdown()


BACKENDS = ("local", "ray")

__all__ = ["run_task", "execute_run", "curve_summary", "run_local", "run_ray", "import_ray", "BACKENDS", "HOST", "LOST",
           "Interrupt", "INTERRUPTED", "STOP_SIGNALS", "checkpoint_step", "interrupted_note", "is_interrupted",
           "signal_name"]
