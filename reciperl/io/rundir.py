"""Run directories: ``runs/<name>/`` with recipe, metrics, events, checkpoints, eval and plots.

A run directory is never overwritten: if the name is taken, ``-1``, ``-2``, ... is appended.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

CHECKPOINT_DIR = "checkpoints"
LAST_CHECKPOINT = "last.pt"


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


def checkpoint_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR / LAST_CHECKPOINT


def resolve_run(run: str | Path, root: str | Path = "runs") -> Path:
    """Accept a run directory path or a bare run name under ``root``."""
    p = Path(run)
    if not p.exists() and (Path(root) / run).exists():
        p = Path(root) / run
    if not p.is_dir():
        raise FileNotFoundError(f"run directory {run} does not exist (looked in . and {root}/)")
    return p
