"""Run directories: ``runs/<name>/`` with recipe, metrics, events, checkpoints, eval and plots.

A run directory is never overwritten: if the name is taken, ``-1``, ``-2``, ... is appended.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

CHECKPOINT_DIR = "checkpoints"
LAST_CHECKPOINT = "last.pt"
#: the training state at the evaluation with the highest mean return so far (policy-gradient runs)
BEST_CHECKPOINT = "best.pt"
#: what ``which=`` (``--which``) may name: the latest checkpoint, or the best evaluation's
CHECKPOINTS = {"last": LAST_CHECKPOINT, "best": BEST_CHECKPOINT}


def default_name(recipe_name: str, env_id: str, seed: int) -> str:
    env = re.sub(r"[^A-Za-z0-9_.-]+", "_", env_id)
    return f"{recipe_name}_{env}_s{seed}_{time.strftime('%Y%m%d-%H%M%S')}"


def create_run_dir(name: str, root: str | Path = "runs") -> Path:
    if not re.fullmatch(r"[A-Za-z0-9_.\-]+", name) or name in (".", ".."):
        raise ValueError(f"run name {name!r} may only contain letters, digits, '_', '.', '-'")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    path = root / name
    k = 0
    while True:
        try:
            path.mkdir()
            break
        except FileExistsError:
            k += 1
            path = root / f"{name}-{k}"
    (path / CHECKPOINT_DIR).mkdir()
    return path


class RunDirError(ValueError):
    """A run directory cannot be used (another process trains it, or it cannot be written)."""


class RunLock:
    """An exclusive lock on a run directory while it trains (``.lock``, an ``flock``; freed by the OS on exit).

    Two ``resume``s of one run would write the same checkpoint and metrics: the second is refused
    with the first one's process id.
    """

    def __init__(self, run_dir: str | Path) -> None:
        self.path = Path(run_dir) / ".lock"
        self._fd: int | None = None

    def acquire(self) -> "RunLock":
        import fcntl
        import os

        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise RunDirError(f"cannot use the run directory {self.path.parent}: {e.strerror or e}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            other = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise RunDirError(f"run {self.path.parent} is being trained by another process (pid {other}); "
                              "wait for it to finish or stop it, then resume") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return self

    def release(self) -> None:
        import os

        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None


def write_eval(run_dir: str | Path, ev: dict[str, Any], which: str = "last") -> Path:
    """``<run>/eval.json`` (``eval_best.json`` for the best checkpoint's), atomically: a failed write leaves
    the previous file whole."""
    import json

    from reciperl.io.checkpoint import write_atomic

    path = Path(run_dir) / artefact_name("eval.json", which)
    write_atomic(path, json.dumps(ev, indent=2).encode(), what="evaluation file")
    return path


def checkpoint_path(run_dir: str | Path, which: str = "last") -> Path:
    """``<run>/checkpoints/last.pt`` (``which="last"``) or ``best.pt`` (``which="best"``); the file may not exist."""
    if which not in CHECKPOINTS:
        raise ValueError(f"which={which!r} names no checkpoint: choose 'last' (the latest) or 'best' (the best evaluation's)")
    return Path(run_dir) / CHECKPOINT_DIR / CHECKPOINTS[which]


def run_checkpoint(run_dir: str | Path, which: str = "last") -> Path:
    """:func:`checkpoint_path`, refusing ``which="best"`` in one line when the run has no ``best.pt`` yet.

    (A missing ``last.pt`` is left to :func:`~reciperl.io.checkpoint.load_checkpoint`, whose message
    already names the file.)
    """
    path = checkpoint_path(run_dir, which)
    if which == "best" and not path.is_file():
        raise FileNotFoundError(f"{run_dir} has no {CHECKPOINT_DIR}/{BEST_CHECKPOINT}: it is written by a policy-gradient run's "
                                "evaluations (every train.eval_every iterations, and the final one) and this run has not "
                                "evaluated yet; use the last checkpoint (--which last, which='last')")
    return path


def artefact_name(name: str, which: str = "last") -> str:
    """The file a command writes from a checkpoint: ``name`` for the last one, ``<stem>_best<suffix>`` for the best,
    so an evaluation or export of the best policy never overwrites the last one's."""
    if which == "last":
        return name
    p = Path(name)
    return f"{p.stem}_{which}{p.suffix}"


def resolve_run(run: str | Path, root: str | Path = "runs") -> Path:
    """Accept a run directory path or a bare run name under ``root``."""
    p = Path(run)
    if not p.exists() and (Path(root) / run).exists():
        p = Path(root) / run
    if not p.is_dir():
        raise FileNotFoundError(f"run directory {run} does not exist (looked in . and {root}/)")
    return p
