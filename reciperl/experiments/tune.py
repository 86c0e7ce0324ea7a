"""Hyperparameter search with Optuna: ``reciperl tune RECIPE --env ID --space FILE --trials N``.

A search-space YAML maps dotted recipe keys to distributions::

    steps: 50000            # env steps per trial (also the recipe's train.total_steps)
    eval_every: 4           # iterations between intermediate evaluations (pruning points)
    eval_episodes: 5        # deterministic episodes per evaluation
    seed: 0                 # training seed of every trial
    direction: maximize     # maximize | minimize
    pruner: median          # median | none, or {kind: median, n_startup_trials: 2, n_warmup_steps: 0}
    sampler_seed: 0         # TPE sampler seed
    overrides:              # fixed recipe overrides applied to every trial
      rollout.num_envs: 2
    params:                 # the search space (required)
      lr.lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
      update.epochs: {type: int, low: 1, high: 10, step: 1}
      advantage.kind: {type: categorical, choices: [gae, vtrace]}

Studies live in a persistent SQLite storage, so a second call with the same storage and study name
continues the study (``--trials N`` runs N more trials).  The best recipe is written as YAML.
"""

from __future__ import annotations

import csv
import math
import os
import re
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator


from reciperl.recipe.config import Recipe
from reciperl.recipe.overrides import RecipeError, apply_overrides, from_dict, get, read_yaml_mapping, save_yaml, to_dict
from reciperl.recipe.registry import load_recipe


class TuneError(ValueError):
    """A search-space file is malformed; the message names the entry and the fix."""


TOP_KEYS = ("steps", "eval_every", "eval_episodes", "seed", "direction", "pruner", "sampler_seed", "overrides", "params")
DIST_KEYS = {
    "float": {"type", "low", "high", "log", "step"},
    "int": {"type", "low", "high", "log", "step"},
    "categorical": {"type", "choices"},
}


def _import_optuna():  # noqa: ANN202
    try:
        import optuna
    except ImportError:
        raise ImportError("hyperparameter search needs Optuna: pip install 'reciperl[tune]'") from None
    return optuna


def _number(where: str, v: Any, kind: str) -> float | int:
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise TuneError(f"{where} must be a number, not {v!r}")
    try:
        x = float(v)
    except ValueError:
        raise TuneError(f"{where} must be a number, not {v!r}") from None
    if not math.isfinite(x):
        raise TuneError(f"{where} must be finite, not {v!r}")
    if kind == "int":
        if not x.is_integer():
            raise TuneError(f"{where}={v!r} must be an integer for type: int")
        return int(x)
    return x


def _check_dist(key: str, spec: Any) -> dict[str, Any]:
    """Validate one distribution entry; returns a normalised copy."""
    if not isinstance(spec, dict):
        raise TuneError(f"params.{key} must be a mapping like {{type: float, low: 0.0001, high: 0.01, log: true}}, not {spec!r}")
    kind = spec.get("type")
    if kind not in DIST_KEYS:
        raise TuneError(f"params.{key}: type must be one of float, int, categorical (got {kind!r})")
    extra = sorted(set(spec) - DIST_KEYS[kind])
    if extra:
        raise TuneError(f"params.{key}: unknown field(s) {', '.join(map(str, extra))} for type: {kind} "
                        f"(allowed: {', '.join(sorted(DIST_KEYS[kind]))})")
    if kind == "categorical":
        ch = spec.get("choices")
        if not isinstance(ch, list) or not ch:
            raise TuneError(f"params.{key}: categorical needs a non-empty list, e.g. choices: [a, b]")
        for c in ch:
            if c is not None and not isinstance(c, (bool, int, float, str)):
                raise TuneError(f"params.{key}: choice {c!r} must be a scalar (number, string, bool); "
                                "write tuples as strings, e.g. '64,64'")
        return {"type": kind, "choices": list(ch)}
    for f in ("low", "high"):
        if f not in spec:
            raise TuneError(f"params.{key}: type: {kind} needs low and high")
    low = _number(f"params.{key}.low", spec["low"], kind)
    high = _number(f"params.{key}.high", spec["high"], kind)
    if low > high:
        raise TuneError(f"params.{key}: low={low} is greater than high={high}")
    log = spec.get("log", False)
    if not isinstance(log, bool):
        raise TuneError(f"params.{key}.log must be true or false, not {log!r}")
    if log and low <= 0:
        raise TuneError(f"params.{key}: log: true needs low > 0 (got low={low})")
    step = spec.get("step")
    if step is not None:
        step = _number(f"params.{key}.step", step, kind)
        if step <= 0:
            raise TuneError(f"params.{key}.step must be > 0 (got {step})")
        if log:
            raise TuneError(f"params.{key}: step and log: true cannot be combined")
    out = {"type": kind, "low": low, "high": high, "log": log}
    if step is not None:
        out["step"] = step
    return out


def load_space(path: str | Path, recipe: Recipe) -> dict[str, Any]:
    """Read and validate a search-space YAML against ``recipe``; raises TuneError / RecipeError."""
    path = Path(path)
    data = read_yaml_mapping(path, "search-space file", TuneError, "a mapping with a 'params:' section", allow_empty=False)
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        raise TuneError(f"{path}: unknown top-level key '{unknown[0]}' (allowed: {', '.join(TOP_KEYS)}); "
                        "put distributions under 'params:'")
    params = data.get("params")
    if not isinstance(params, dict) or not params:
        raise TuneError(f"{path}: 'params:' must map recipe keys to distributions, e.g. lr.lr: {{type: float, low: 1.0e-4, high: 1.0e-2, log: true}}")
    overrides = data.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise TuneError(f"{path}: 'overrides:' must be a mapping of recipe keys to values")
    space: dict[str, Any] = {"params": {}, "overrides": dict(overrides)}
    for key, spec in params.items():
        get(recipe, str(key))  # unknown key -> RecipeError naming the nearest keys
        space["params"][str(key)] = _check_dist(str(key), spec)
    for k in overrides:
        get(recipe, str(k))
    for k, default in (("steps", None), ("eval_every", 4), ("eval_episodes", 5), ("seed", 0), ("sampler_seed", 0)):
        v = data.get(k, default)
        if v is not None:
            v = _number(k, v, "int")
            if k in ("steps", "eval_every", "eval_episodes") and v < 1:
                raise TuneError(f"{path}: {k} must be >= 1 (got {v})")
        space[k] = v
    direction = data.get("direction", "maximize")
    if direction not in ("maximize", "minimize"):
        raise TuneError(f"{path}: direction must be maximize or minimize (got {direction!r})")
    space["direction"] = direction
    pruner = data.get("pruner", "median")
    if isinstance(pruner, str):
        pruner = {"kind": pruner}
    if not isinstance(pruner, dict) or pruner.get("kind") not in ("median", "none"):
        raise TuneError(f"{path}: pruner must be median or none, or {{kind: median, n_startup_trials: 2, n_warmup_steps: 0}}")
    bad = sorted(set(pruner) - {"kind", "n_startup_trials", "n_warmup_steps"})
    if bad:
        raise TuneError(f"{path}: unknown pruner field(s) {', '.join(map(str, bad))}")
    space["pruner"] = pruner
    return space


def _suggest(trial: Any, key: str, d: dict[str, Any]) -> Any:
    if d["type"] == "categorical":
        return trial.suggest_categorical(key, d["choices"])
    fn = trial.suggest_float if d["type"] == "float" else trial.suggest_int
    kw: dict[str, Any] = {"log": d["log"]}
    if "step" in d:
        kw["step"] = d["step"]
    return fn(key, d["low"], d["high"], **kw)


def _make_pruner(optuna: Any, spec: dict[str, Any]) -> Any:
    if spec["kind"] == "none":
        return optuna.pruners.NopPruner()
    return optuna.pruners.MedianPruner(n_startup_trials=int(spec.get("n_startup_trials", 2)),
                                       n_warmup_steps=int(spec.get("n_warmup_steps", 0)))


SQLITE_MAGIC = b"SQLite format 3\x00"


def check_storage(path: str | Path, explicit: bool = True) -> Path:
    """A usable Optuna SQLite storage file: absent (a new study), or a SQLite database holding Optuna's tables.

    Raises TuneError naming ``--storage`` and the fix for a URL, a directory, a missing or non-folder
    parent (``explicit``: the user named the file, so a typo must not silently start a new study), a file
    that is not SQLite, and a SQLite database of something else (e.g. a sweep's results.sqlite).
    """
    import sqlite3

    text = str(path)
    if "://" in text:
        raise TuneError(f"--storage {text}: give the path of a SQLite file, not a URL "
                        f"(e.g. --storage {text.split(':///', 1)[-1] or 'tunes/study.sqlite'})")
    path = Path(path)
    if path.is_dir():
        raise TuneError(f"--storage {path} is a directory, not a SQLite file; give a file path such as {path / 'study.sqlite'}")
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise TuneError(f"--storage {path}: {parent} is a file, not a folder; put the storage file in a folder")
    if not parent.exists():
        if explicit:
            raise TuneError(f"--storage {path}: the folder {parent} does not exist; create it first (mkdir -p {parent}) "
                            "or leave --storage out to use tunes/<study>.sqlite")
        return path
    if not path.exists():
        return path
    try:
        with path.open("rb") as fh:
            head = fh.read(len(SQLITE_MAGIC))
    except OSError as e:
        raise TuneError(f"--storage {path} cannot be read ({e.strerror or e}); check its permissions or choose another file") from None
    if not head:
        return path  # an empty file: SQLite makes it a new database
    if head != SQLITE_MAGIC:
        raise TuneError(f"--storage {path} is not a SQLite database (it is some other file); point --storage at a new "
                        "file or at the .sqlite file of an existing study")
    try:
        con = sqlite3.connect(f"file:{path.resolve()}?mode=ro", uri=True)
        try:
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        finally:
            con.close()
    except sqlite3.Error as e:
        from reciperl.experiments.store import disk_fault

        fault = disk_fault(e)
        if fault is not None:
            raise TuneError(f"--storage {path} cannot be read ({e}): {fault}") from None
        raise TuneError(f"--storage {path} is a damaged SQLite database ({e}); move it aside and point --storage at "
                        "a new file") from None
    if tables and "studies" not in tables:
        raise TuneError(f"--storage {path} is a SQLite database but not an Optuna study storage (it holds the tables "
                        f"{', '.join(sorted(tables))}); point --storage at a new file or at an existing study's file")
    return path


@contextmanager
def _storage_errors(path: Path) -> Iterator[None]:
    """Opening the Optuna storage: a database error or an incompatible schema is one TuneError naming the file."""
    try:
        yield
    except (KeyError, ValueError):
        raise
    except Exception as e:  # noqa: BLE001 - SQLAlchemy's errors, Optuna's StorageInternalError and RuntimeError (old schema)
        mods = {type(x).__module__.split(".")[0] for x in (e, e.__cause__) if x is not None}
        if not (mods & {"sqlalchemy", "optuna", "sqlite3"} or isinstance(e, RuntimeError)):
            raise
        root: BaseException = e
        while root.__cause__ is not None:
            root = root.__cause__
        detail = (str(getattr(root, "orig", None) or root).strip().splitlines() or [type(root).__name__])[0]
        from reciperl.experiments.store import disk_fault

        fault = disk_fault(getattr(root, "orig", None) or root) or disk_fault(Exception(detail))
        if fault is not None:  # a full disk is not an incompatible or damaged storage
            raise TuneError(f"--storage {path} cannot be written ({detail}): {fault}") from None
        raise TuneError(f"--storage {path} cannot be used as an Optuna study storage ({detail}); point --storage at "
                        "a new file, or upgrade a study of an older Optuna with `optuna storage upgrade --storage "
                        f"sqlite:///{path}`") from None


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_") or "study"


def _check_direction(study: Any, direction: str, study_name: str, storage_path: Path, space_file: str | Path) -> None:
    """Refuse resuming a study whose stored direction differs from the space file's.

    Optuna keeps a loaded study's direction and silently ignores the one asked for, so a space file
    switched to ``minimize`` would go on maximising and report the "best" trial of the old sense.
    The fix is a new study (another ``--study`` name or storage) or the old direction back.
    """
    stored = [d.name.lower() for d in study.directions]
    if stored != [direction]:
        raise TuneError(f"{space_file}: direction {direction} but study {study_name!r} in {storage_path} was created to "
                        f"{' and '.join(stored)}; a study keeps its direction: set direction: {' and '.join(stored)} back, "
                        f"or start a new study with --study NAME (or another --storage)")


def tune(
    recipe: str | Recipe,
    env: str | Callable[..., Any],
    space_file: str | Path,
    trials: int,
    storage_path: str | Path | None = None,
    study_name: str | None = None,
    out: str | Path | None = None,
    steps: int | None = None,
    overrides: dict[str, Any] | list[str] | None = None,
    pruner: Any = None,
    tunes_dir: str | Path = "tunes",
    verbose: bool = False,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run ``trials`` more Optuna trials of ``recipe`` on ``env`` over the space in ``space_file``.

    Returns ``{"best_value", "best_params", "best_recipe", "trials_csv", "n_trials", "storage", "study"}``.
    ``pruner`` (an Optuna pruner) replaces the one the space file names. ``workers > 1`` shares the
    trials out over that many processes (the local backend of the sweeps: spawned workers, one torch
    thread each) on the same storage; ``backend="ray"`` runs the shares as Ray tasks (``address``
    joins a cluster, else a local Ray starts; the storage must then be on a shared file system); any number of ``reciperl tune`` calls on other machines can
    join the same study through a shared storage file as well.
    """
    optuna = _import_optuna()
    from reciperl.learn.runner import env_name

    if trials < 1:
        raise TuneError(f"--trials must be >= 1 (got {trials})")
    if workers < 1:
        raise TuneError(f"--workers must be >= 1 (got {workers})")
    base = load_recipe(recipe, overrides)
    space = load_space(space_file, base)
    base = apply_overrides(base, space["overrides"])
    steps = steps if steps is not None else space["steps"]
    if steps is not None:
        if steps < 1:
            raise TuneError(f"steps must be >= 1 (got {steps})")
        base = apply_overrides(base, {"train.total_steps": steps})
    env_id = env_name(env)
    study_name = study_name or _slug(f"{base.name}-{env_id}-{Path(space_file).stem}")
    explicit = storage_path is not None
    storage_path = check_storage(storage_path if explicit else Path(tunes_dir) / f"{study_name}.sqlite", explicit)
    storage_path.parent.mkdir(parents=True, exist_ok=True)
    out = Path(out) if out is not None else Path(tunes_dir) / study_name
    out.mkdir(parents=True, exist_ok=True)
    # per-trial internals: no in-loop evaluations or checkpoints (the tuner evaluates itself)
    run_base = apply_overrides(base, {"train.eval_every": 0, "train.checkpoint_every": 0})
    eval_every, eval_episodes, seed = space["eval_every"], space["eval_episodes"], space["seed"]

    if not verbose:
        optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = f"sqlite:///{storage_path}"
    # offset the sampler seed by the trials already stored, so a resumed study does not replay its samples
    with _storage_errors(storage_path):
        try:
            existing = optuna.load_study(study_name=study_name, storage=storage)
        except KeyError:
            existing = None
        done_before = len(existing.trials) if existing is not None else 0
        if existing is not None:
            _check_direction(existing, space["direction"], study_name, storage_path, space_file)
        sampler = optuna.samplers.TPESampler(seed=space["sampler_seed"] + done_before)
        study = optuna.create_study(study_name=study_name, storage=storage, load_if_exists=True, sampler=sampler,
                                    pruner=pruner if pruner is not None else _make_pruner(optuna, space["pruner"]),
                                    direction=space["direction"])

    job = {"study_name": study_name, "storage": storage, "space": space, "run_base": to_dict(run_base), "env": env,
           "env_id": env_id, "seed": seed, "eval_every": eval_every, "eval_episodes": eval_episodes,
           "direction": space["direction"], "verbose": verbose, "progress": progress}
    if backend not in ("local", "ray"):
        raise TuneError(f"unknown backend '{backend}'; choose local or ray")
    if backend == "ray":
        if not isinstance(env, str):
            raise TuneError("the ray backend needs an environment id (a callable cannot be sent to Ray workers)")
        from reciperl.experiments.backends import import_ray, start_ray

        ray = import_ray()
        # the same storage file is shared by every task: on a cluster it must be on a shared file system
        n_tasks = max(1, min(workers, trials)) if workers > 1 else min(trials, os.cpu_count() or 1)
        shares = [trials // n_tasks + (1 if i < trials % n_tasks else 0) for i in range(n_tasks)]
        started = start_ray(address, n_tasks)
        try:
            remote = ray.remote(num_cpus=1)(_optimize)
            ray.get([remote.remote({**job, "sampler_seed": space["sampler_seed"] + done_before + 7919 * (i + 1),
                                    "pruner_spec": space["pruner"], "custom_pruner": pruner}, n)
                     for i, n in enumerate(shares) if n > 0])
        finally:
            if started:
                ray.shutdown()
        study = optuna.load_study(study_name=study_name, storage=storage)
    elif workers <= 1:
        _optimize(job, trials, study=study)
    else:
        if not isinstance(env, str):
            raise TuneError("--workers > 1 needs an environment id (a callable cannot be sent to worker processes)")
        import concurrent.futures as cf
        import multiprocessing as mp

        # trials shared out over worker processes on one Optuna storage (SQLite serialises the
        # writes); each worker has its own sampler seed so they do not propose the same points
        shares = [trials // workers + (1 if i < trials % workers else 0) for i in range(workers)]
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            futs = [pool.submit(_optimize, {**job, "sampler_seed": space["sampler_seed"] + done_before + 7919 * (i + 1),
                                            "pruner_spec": space["pruner"], "custom_pruner": pruner}, n)
                    for i, n in enumerate(shares) if n > 0]
            for f in futs:
                f.result()
        study = optuna.load_study(study_name=study_name, storage=storage)

    trials_csv = write_trials_csv(study, out / "trials.csv")
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    result: dict[str, Any] = {"n_trials": len(study.trials), "storage": storage_path, "study": study,
                              "trials_csv": trials_csv, "best_value": None, "best_params": None, "best_recipe": None}
    if not complete:
        return result
    best = study.best_trial
    best_recipe = apply_overrides(base, {**best.params,
                                         "description": f"{base.name} tuned on {env_id} by `reciperl tune` "
                                                        f"(study {study_name}, trial {best.number}, value {best.value:.4g})"})
    path = out / "best_recipe.yaml"
    save_yaml(best_recipe, path)
    result.update(best_value=best.value, best_params=dict(best.params), best_recipe=path, best_trial=best.number)
    return result


def _optimize(job: dict[str, Any], n_trials: int, study: Any = None) -> None:
    """Run ``n_trials`` trials of one study (in this process, or in a worker process of ``tune``)."""
    optuna = _import_optuna()
    from reciperl.learn.runner import Trainer
    from reciperl.learn.updater import DivergenceError

    if not job["verbose"]:
        optuna.logging.set_verbosity(optuna.logging.WARNING)
    if study is None:
        pruner = job["custom_pruner"] if job.get("custom_pruner") is not None else _make_pruner(optuna, job["pruner_spec"])
        study = optuna.load_study(study_name=job["study_name"], storage=job["storage"],
                                  sampler=optuna.samplers.TPESampler(seed=job["sampler_seed"]), pruner=pruner)
    space, env, env_id = job["space"], job["env"], job["env_id"]
    run_base = from_dict(job["run_base"])
    eval_every, eval_episodes, seed = job["eval_every"], job["eval_episodes"], job["seed"]

    def objective(trial: Any) -> float:
        params = {k: _suggest(trial, k, d) for k, d in space["params"].items()}
        try:
            r = apply_overrides(run_base, params)
        except RecipeError as e:
            trial.set_user_attr("error", f"invalid combination: {e}")
            raise optuna.TrialPruned(f"invalid combination: {e}") from None
        trainer = Trainer(r, env, seed=seed, run_dir=None, env_id=env_id)
        try:
            while trainer.iteration < trainer.num_iterations:
                trainer.learn(stop_after_iterations=eval_every)
                if trainer.iteration >= trainer.num_iterations:
                    break
                value = trainer.evaluate(eval_episodes)["mean_return"]
                trial.report(value, step=trainer.global_step)
                if trial.should_prune():
                    trial.set_user_attr("pruned_at_step", trainer.global_step)
                    raise optuna.TrialPruned(f"pruned at step {trainer.global_step} (eval {value:.2f})")
            final = trainer.evaluate(eval_episodes)["mean_return"]
        except DivergenceError as e:
            trial.set_user_attr("error", f"diverged: {e}")
            return float("nan")  # Optuna records a NaN objective as a failed trial
        finally:
            trainer.env.close()
        trial.set_user_attr("steps", trainer.global_step)
        return float(final)

    from reciperl.io.progress import ProgressDisplay

    display = ProgressDisplay(f"tune {job['study_name']}", n_trials, "trial", stream=sys.stdout, tty=False, interval=0.0)

    def report(study: Any, trial: Any) -> None:
        """One progress line per finished trial (every worker prints its own, with its ETA), in logs and terminals alike."""
        if not job.get("progress", True):
            return
        value = "-" if trial.value is None else f"{trial.value:.2f}"
        why = trial.user_attrs.get("error") or (f"pruned at step {trial.user_attrs['pruned_at_step']:,}" if "pruned_at_step" in trial.user_attrs else "")
        try:
            best = f"{study.best_value:.2f}"
        except ValueError:  # no complete trial yet
            best = "-"
        params = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in trial.params.items())
        display.update(display.done + 1, {"": f"#{trial.number} {trial.state.name.lower()}: {value} (best {best})"
                                              f"{' | ' + why if why else ''} | {params}"})

    study.optimize(objective, n_trials=n_trials, gc_after_trial=False, callbacks=[report])


def write_trials_csv(study: Any, path: str | Path) -> Path:
    """One row per trial: number, state, value, duration, every param and the error/prune reason.

    The table is built in memory and written atomically: a full disk keeps the previous ``trials.csv``.
    """
    import io

    from reciperl.io.checkpoint import write_atomic

    path = Path(path)
    keys = sorted({k for t in study.trials for k in t.params})
    fh = io.StringIO(newline="")
    w = csv.writer(fh)
    w.writerow(["number", "state", "value", "duration_s", "last_step", *keys, "note"])
    for t in study.trials:
        dur = (t.datetime_complete - t.datetime_start).total_seconds() if t.datetime_complete and t.datetime_start else ""
        last = max(t.intermediate_values) if t.intermediate_values else ""
        note = t.user_attrs.get("error") or (f"pruned at step {t.user_attrs['pruned_at_step']}" if "pruned_at_step" in t.user_attrs else "")
        w.writerow([t.number, t.state.name, "" if t.value is None else t.value, f"{dur:.2f}" if dur != "" else "", last,
                    *[t.params.get(k, "") for k in keys], note])
    write_atomic(path, fh.getvalue().encode(), what="trials table", retry="run the command again")
    return path


__all__ = ["TuneError", "check_storage", "load_space", "tune", "write_trials_csv"]
