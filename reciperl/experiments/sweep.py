"""Sweeps: plan, run, status and resume a sweep file.

A sweep lives in ``<root>/<name>/`` (``root`` = ``sweeps`` by default): ``results.sqlite`` (the
results store) and ``runs/<run_id>/`` (each run's directory: recipe, metrics, checkpoints, eval).
``run`` records the plan and executes every run that is not done; ``resume`` does the same after a
crash or ``kill -9`` of the driver and also retries failed runs. Done runs are skipped, interrupted
runs resume from their checkpoints, and runs still held by a live worker (another driver) are waited
for, never started twice.

Ctrl-C (SIGINT), SIGTERM or SIGHUP of the driver (or of a worker) stops the sweep cleanly: no new run
starts, running runs save their last completed iteration and are recorded as interrupted (pending,
resumable; neither failed nor done), and :func:`run` raises :class:`SweepInterrupted` once every
worker has answered. ``resume`` continues them; their results equal an uninterrupted sweep's. A
second interrupt stops at once (as safe as ``kill -9``: the runs are reclaimed on resume).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

from reciperl.experiments.backends import (BACKENDS, STOP_SIGNALS, Interrupt, checkpoint_step, import_ray,
                                           interrupted_note, is_interrupted, run_local, run_ray,
                                           signal_name)
from reciperl.experiments.spec import (RunSpec, SweepError, SweepSpec, base_recipe, build_recipe, expand, load_spec,
                                       make_check)
from reciperl.experiments.store import HOST, Heartbeat, Store
from reciperl.io.progress import eta_seconds, format_seconds
from reciperl.recipe.overrides import to_dict, to_yaml

DB_NAME = "results.sqlite"


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped by Ctrl-C, SIGTERM or SIGHUP: nothing new started, running runs checkpointed.

    ``signum``: the signal; ``summary``: the counts (``done``, ``interrupted``, ``pending``, ...).
    """

    def __init__(self, signum: int, summary: dict[str, Any]) -> None:
        self.signum, self.summary = signum, summary
        super().__init__(f"sweep {summary.get('name')} interrupted by {signal_name(signum)}")


@contextmanager
def _interruptible(intr: Interrupt) -> Iterator[None]:
    """The driver's SIGINT/SIGTERM/SIGHUP: the first one requests a clean stop, a second one raises at once."""
    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread owns signal handlers
        return

    def handler(signum: int, frame: Any) -> None:
        if intr.requested:
            raise KeyboardInterrupt  # the second interrupt: stop now
        intr.request(signum)  # nothing else here: the backends poll it and do the work outside the handler

    old: dict[int, Any] = {}
    for sig in STOP_SIGNALS:
        try:
            old[sig] = signal.signal(sig, handler)
        except (ValueError, OSError):
            pass
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def sweep_dir(spec: SweepSpec, root: str | Path = "sweeps") -> Path:
    return Path(root) / spec.name


def db_path(spec: SweepSpec, root: str | Path = "sweeps") -> Path:
    return sweep_dir(spec, root) / DB_NAME


# --------------------------------------------------------------------------------------- plan
def plan(file: str | Path, scale: float = 1.0) -> tuple[SweepSpec, list[RunSpec]]:
    """Parse, validate and expand a sweep file; runs nothing. Raises :class:`SweepError`."""
    spec = load_spec(file, scale)
    runs = expand(spec)
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):  # only possible through a hash collision
        raise SweepError(f"sweep file {file}: two runs share a run id; please report this")
    return spec, runs


def format_plan(spec: SweepSpec, runs: list[RunSpec], limit: int | None = None) -> str:
    axes = list(spec.grid)
    toggles = [t.name for t in spec.toggles]
    head = ["#", "run_id", "env", "seed"] + axes + (["draw"] if spec.runs_per_cell > 1 else []) + (["toggles on"] if toggles else [])
    rows = []
    for i, r in enumerate(runs if limit is None else runs[:limit]):
        row = [str(i), r.run_id, r.env, str(r.seed)] + [_short(r.cell[a]) for a in axes]
        if spec.runs_per_cell > 1:
            row.append(str(r.draw))
        if toggles:
            row.append(",".join(n for n in toggles if r.toggles[n]) or "-")
        rows.append(row)
    out = [_table(head, rows)]
    if limit is not None and len(runs) > limit:
        out.append(f"... {len(runs) - limit} more")
    scaled = ""
    if spec.scale != 1:
        scaled = (f" (--scale {spec.scale:g}: steps {spec.full_steps:,} -> {spec.steps:,}, runs per cell "
                  f"{spec.full_runs_per_cell} -> {spec.runs_per_cell})")
    out.append(
        f"{len(runs)} runs = {len(spec.envs)} env(s) x {len(spec.cells)} grid cell(s) x {spec.runs_per_cell} draw(s) x "
        f"{len(spec.seeds)} seed(s); {spec.steps:,} steps each, {spec.steps * len(runs):,} in total; "
        f"base {spec.base_id}; final score over {spec.eval_episodes} deterministic episodes{scaled}"
    )
    return "\n".join(out)


def _short(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _table(head: list[str], rows: list[list[str]]) -> str:
    w = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(head)]
    line = lambda cells: "  ".join(c.ljust(w[i]) for i, c in enumerate(cells)).rstrip()  # noqa: E731
    return "\n".join([line(head), line(["-" * x for x in w])] + [line(r) for r in rows])


# --------------------------------------------------------------------------------------- run
def _records(spec: SweepSpec, runs: list[RunSpec]) -> tuple[list[dict[str, Any]], dict[str, dict[str, Any]]]:
    """Store rows and the exact recipe (as a dict) of every run."""
    base = base_recipe(spec)
    rows, recipes = [], {}
    cache: dict[str, tuple[dict[str, Any], str, str]] = {}
    for r in runs:
        key = json.dumps([r.overrides, r.steps, r.eval_episodes, r.checkpoint_every], sort_keys=True, default=str)
        if key not in cache:
            rec = build_recipe(r, base)
            y = to_yaml(rec)
            cache[key] = (to_dict(rec), y, hashlib.sha256(y.encode()).hexdigest()[:16])
        d, y, h = cache[key]
        recipes[r.run_id] = d
        rows.append({"run_id": r.run_id, "env": r.env, "seed": r.seed, "draw": r.draw, "base": r.base,
                     "overrides": r.overrides, "cell": r.cell, "toggles": r.toggles, "recipe_hash": h,
                     "recipe_yaml": y, "steps": r.steps, "eval_episodes": r.eval_episodes})
    return rows, recipes


def _open(spec: SweepSpec, root: str | Path, file: str | Path, create: bool) -> Store:
    path = db_path(spec, root)
    if not create and not path.exists():
        raise SweepError(f"no sweep at {path.parent} (nothing was run yet); start it with `reciperl sweep run {file}`")
    store = Store(path)
    scale = store.get_meta("scale")
    if scale is not None and abs(scale - spec.scale) > 1e-12:
        store.close()
        raise SweepError(
            f"{path.parent} was started with --scale {scale:g}, not {spec.scale:g}; continue it with "
            f"`reciperl sweep resume {file}`, or use another --sweeps-dir for the other scale")
    if scale is None:
        store.set_meta(name=spec.name, scale=spec.scale, created_at=time.time(), spec_file=str(file))
    store.set_meta(spec_text=spec.text, spec_sha=hashlib.sha256(spec.text.encode()).hexdigest()[:16])
    return store


def run(file: str | Path, backend: str = "local", workers: int | None = None, scale: float = 1.0,
        address: str | None = None, root: str | Path = "sweeps", retry_failed: bool = False, max_retries: int = 2,
        log: Callable[[str], None] | None = None, stale_after: float = 300.0) -> dict[str, Any]:
    """Execute every run of the sweep that is not done yet; returns a summary dict."""
    if backend not in BACKENDS:
        raise SweepError(f"unknown backend '{backend}'; choose one of {', '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise SweepError(f"--workers must be >= 1, got {workers}")
    if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
        raise SweepError(f"--max-retries must be a whole number >= 0, got {max_retries!r} (0: a run whose worker died is not retried)")
    if backend == "ray":
        import_ray()  # fail before anything is written
    log = log or (lambda s: print(s, flush=True))
    workers = workers or os.cpu_count() or 1
    spec, runs = plan(file, scale)
    for env in spec.envs:
        make_check(env, f"sweep file {file}")
    rows, recipes = _records(spec, runs)
    sdir = sweep_dir(spec, root).resolve()
    (sdir / "runs").mkdir(parents=True, exist_ok=True)
    store = _open(spec, root, file, create=True)
    t0 = time.time()
    try:
        added = store.add_runs(rows)
        ids = [r.run_id for r in runs]
        stored = {row["run_id"]: row["recipe_hash"] for row in store.rows(ids)}
        changed = [row["run_id"] for row in rows if stored[row["run_id"]] != row["recipe_hash"]]
        if changed:
            raise SweepError(
                f"the recipe of {len(changed)} recorded run(s) (e.g. {changed[0]}) differs from what {file} now "
                f"builds (was the base recipe file edited?); give the sweep a new name to run the new recipe")
        by_id = {r.run_id: r for r in runs}
        if retry_failed:
            n = store.reset_failed(ids)
            if n:
                log(f"retrying {n} failed run(s)")
        extra = len(store.rows()) - len(ids)
        c = store.counts(ids)
        n_intr = sum(1 for row in store.rows(ids) if is_interrupted(row) or store.reclaimable(row))
        resumes = f" ({n_intr} interrupted: they continue from their checkpoints)" if n_intr else ""
        log(f"sweep {spec.name}: {len(ids)} runs ({added} new), {c['done']} done, {c['failed']} failed, "
            f"{c['running']} running, {c['pending']} pending{resumes}; backend {backend}, {workers} worker(s); {sdir}")
        if extra > 0:
            log(f"note: {extra} run(s) in the store are no longer in the sweep file; they are kept and not run")
        submitted: dict[str, int] = {}
        total = len(ids)
        n_done = [c["done"]]

        def on_result(res: dict[str, Any]) -> None:
            if res["status"] in ("skipped", "cancelled"):
                return
            rid = res["run_id"]
            r = by_id[rid]
            if res["status"] == "interrupted" and "note" not in res:  # a cancelled Ray task (it may not have started)
                res["checkpoint_step"] = step = checkpoint_step(res["run_dir"])
                res["note"] = interrupted_note(res.get("signum"), step, r.steps) if step is not None else None
            if backend == "ray":  # the driver holds the claim and records the result
                beat.remove(rid)
                claim = claims.pop(rid)
                if res["status"] == "done":
                    res["recorded"] = store.mark_done(rid, claim, res)
                elif res["status"] == "lost":  # pending again, the loss noted: the loop hands it out again
                    res["recorded"] = store.mark_interrupted(rid, claim, res["error"], res.get("run_dir"))
                elif res["status"] == "interrupted":
                    res["recorded"] = store.mark_interrupted(rid, claim, res["note"], res.get("run_dir"))
                else:
                    res["recorded"] = store.mark_failed(rid, claim, res["error"], res.get("run_dir"))
            if res["status"] == "done" and res.get("recorded"):
                n_done[0] += 1
            done = n_done[0]
            if res["status"] == "done":
                resumed = f", resumed from step {res['resumed_from']:,}" if res.get("resumed_from") else ""
                eta = eta_seconds(time.time() - t0, done, total, initial=c["done"])  # this invocation's rate
                log(f"[{done}/{total}] done   {rid} {r.env} seed {r.seed}: {res['score_mean']:.2f} ± "
                    f"{res['score_std']:.2f} ({res['wall_time']:.1f} s{resumed})"
                    f"{f' | ETA {format_seconds(eta)}' if eta is not None and done < total else ''}")
            elif res["status"] == "lost":
                step = res.get("checkpoint_step")
                where = f"its checkpoint at step {step:,}" if step is not None else "the start (no checkpoint yet)"
                again = (f"retrying from {where}" if submitted.get(rid, 0) <= max_retries
                         else f"not retried: it was handed out {submitted.get(rid, 0)} times")
                log(f"[{done}/{total}] LOST   {rid} {r.env} seed {r.seed}: {res['error']}; {again}")
            elif res["status"] == "interrupted":
                if res["note"] is None:
                    return  # never trained: plain pending again
                step = res.get("checkpoint_step")
                where = f"checkpoint at step {step:,} of {r.steps:,}" if step is not None else "no checkpoint yet"
                log(f"[{done}/{total}] interrupted {rid} {r.env} seed {r.seed}: {where}")
            else:
                first = res.get("error", "").strip().splitlines()[0] if res.get("error") else "?"
                log(f"[{done}/{total}] FAILED {rid} {r.env} seed {r.seed}: {first}")

        def _loop(intr: Interrupt) -> None:
            while not intr.requested:  # after an interrupt nothing new is handed out
                cur = {row["run_id"]: row for row in store.rows(ids)}
                todo, waiting = [], []
                for rid in ids:
                    row = cur[rid]
                    if row["status"] == "pending" or store.reclaimable(row):
                        if submitted.get(rid, 0) > max_retries:
                            claim = store.claim(rid)
                            if claim is not None:
                                store.mark_failed(rid, claim, f"its worker died {submitted[rid]} times in this sweep run")
                                log(f"FAILED {rid}: its worker died {submitted[rid]} times")
                            continue
                        todo.append(rid)
                    elif row["status"] == "running":
                        waiting.append(rid)
                if not todo:
                    if not waiting:
                        break
                    for _ in range(10):  # runs held by live workers of another driver: wait for them
                        if intr.requested:
                            break
                        time.sleep(0.1)
                    continue
                tasks = []
                for rid in todo:
                    submitted[rid] = submitted.get(rid, 0) + 1
                    task = {"run": by_id[rid].to_dict(), "recipe": recipes[rid], "sweep_dir": str(sdir),
                            "db": None, "claim": None, "stale_after": stale_after}
                    if backend == "ray":
                        claim = store.claim(rid)
                        if claim is None:
                            continue
                        claims[rid] = claim
                        beat.add(rid, claim)  # type: ignore[union-attr]
                        task["claim"] = claim
                    else:
                        task["db"] = str(store.path)
                    tasks.append(task)
                if backend == "ray":
                    run_ray(tasks, workers, on_result, address=address, max_retries=max_retries, interrupt=intr, log=log)
                else:
                    run_local(tasks, workers, on_result, interrupt=intr, log=log)

        claims: dict[str, str] = {}
        beat = Heartbeat(store.path, interval=10.0) if backend == "ray" else None
        intr = Interrupt()
        try:
            with _interruptible(intr):
                _loop(intr)
        finally:
            if beat is not None:
                beat.stop()
        c = store.counts(ids)
        summary = {"name": spec.name, "sweep_dir": str(sdir), "total": total, **c, "wall_time": time.time() - t0}
        if intr.requested and c["done"] < total:  # (an interrupt after the last result changes nothing)
            rows_now = store.rows(ids)
            summary["interrupted"] = n_i = sum(1 for row in rows_now if is_interrupted(row))
            summary["signum"] = intr.signum
            log(f"sweep {spec.name}: interrupted by {intr.name} after {summary['wall_time']:.1f} s: {c['done']}/{total} done, "
                f"{n_i} interrupted (checkpointed), {c['pending'] - n_i} not started, {c['failed']} failed; "
                f"no run was started after the interrupt; continue with `reciperl sweep resume {file}`")
            raise SweepInterrupted(intr.signum, summary)  # type: ignore[arg-type]
        msg = f"sweep {spec.name}: {c['done']}/{total} done"
        if c["failed"]:
            msg += f", {c['failed']} failed (see `reciperl sweep status {file}`; retry with `reciperl sweep resume {file}`)"
        log(msg + f" in {summary['wall_time']:.1f} s; results in {store.path}")
        return summary
    finally:
        store.close()


def resume(file: str | Path, backend: str = "local", workers: int | None = None, address: str | None = None,
           root: str | Path = "sweeps", max_retries: int = 2, log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Continue a sweep after a crash or an interrupt: skip done runs, resume interrupted ones from their
    checkpoints (results equal an uninterrupted sweep's), retry failed ones."""
    spec0 = load_spec(file)
    path = db_path(spec0, root)
    if not path.exists():
        raise SweepError(f"no sweep at {path.parent} (nothing was run yet); start it with `reciperl sweep run {file}`")
    with Store(path) as s:
        scale = s.get_meta("scale", 1.0)
    return run(file, backend=backend, workers=workers, scale=scale, address=address, root=root, retry_failed=True,
               max_retries=max_retries, log=log)


# --------------------------------------------------------------------------------------- status
def status(file: str | Path, root: str | Path = "sweeps") -> dict[str, Any]:
    """Progress of a sweep: counts per status and every planned run's row (no run is started)."""
    spec0 = load_spec(file)
    path = db_path(spec0, root)
    if not path.exists():
        spec, runs = plan(file)
        return {"name": spec.name, "started": False, "total": len(runs), "counts": {"pending": len(runs)}, "rows": [],
                "sweep_dir": str(path.parent)}
    with Store(path) as s:
        scale = s.get_meta("scale", 1.0)
        spec, runs = plan(file, scale)
        ids = [r.run_id for r in runs]
        rows = s.rows(ids)
        known = {r["run_id"] for r in rows}
        counts = s.counts(ids)
        counts["pending"] += len(ids) - len(known)  # added to the file since the sweep started
        for r in rows:  # interrupted: sent back to pending by a signal, or held by a dead worker (kill -9)
            r["interrupted"] = is_interrupted(r) or s.reclaimable(r)
        extra = len(s.rows()) - len(rows)
    return {"name": spec.name, "started": True, "scale": scale, "total": len(ids), "counts": counts, "rows": rows,
            "not_in_file": extra, "sweep_dir": str(path.parent), "host": HOST}


def format_status(st: dict[str, Any], show_all: bool = False, limit: int = 40) -> str:
    c = st["counts"]
    if not st["started"]:
        return f"sweep {st['name']}: not started ({st['total']} runs planned; {st['sweep_dir']} does not exist)"
    total = st["total"]
    done = c.get("done", 0)
    rows = st["rows"]
    held = sum(1 for r in rows if r["interrupted"] and r["status"] == "running")  # their worker died
    given_back = sum(1 for r in rows if r["interrupted"] and r["status"] == "pending")  # stopped by a signal
    out = [f"sweep {st['name']} ({st['sweep_dir']}, scale {st['scale']:g}): {done}/{total} done ({100 * done / max(1, total):.0f}%), "
           f"{c.get('running', 0) - held} running, {held + given_back} interrupted, {c.get('failed', 0)} failed, "
           f"{c.get('pending', 0) - given_back} pending"]
    walls = [r["wall_time"] for r in rows if r["status"] == "done" and r["wall_time"]]
    if walls:
        out.append(f"mean wall time per done run {sum(walls) / len(walls):.1f} s")
    shown = rows if show_all else rows[:limit]
    table = []
    for r in shown:
        state = "interrupted" if r["interrupted"] else r["status"]
        score = f"{r['score_mean']:.2f} ± {r['score_std']:.2f}" if r["score_mean"] is not None else "-"
        final = (r["curve"] or {}).get("final")
        table.append([r["run_id"], r["env"], str(r["seed"]), state, str(r["attempts"]), score,
                      f"{final:.1f}" if final is not None else "-",
                      f"{r['wall_time']:.1f}" if r["wall_time"] else "-"])
    out.append(_table(["run_id", "env", "seed", "status", "attempts", "score (det.)", "train return", "wall s"], table))
    if len(rows) > len(shown):
        out.append(f"... {len(rows) - len(shown)} more (--all shows every run)")
    for r in rows:
        if r["status"] == "failed" and r["error"]:
            out.append(f"failed {r['run_id']}: {r['error'].strip().splitlines()[0]}")
        elif r["interrupted"] and r["status"] == "pending":
            out.append(f"{r['run_id']}: {r['error'].strip().splitlines()[0]}")
    if st.get("not_in_file"):
        out.append(f"{st['not_in_file']} run(s) in the store are no longer in the sweep file")
    return "\n".join(out)


__all__ = ["plan", "run", "resume", "status", "format_plan", "format_status", "sweep_dir", "db_path", "SweepInterrupted"]
