"""Weights & Biases logging of a run (``train.loggers`` entry ``wandb``; ``pip install 'reciperl[wandb]'``).

The same calls as TensorBoard's sink, under the same public tags (CleanRL's and Stable-Baselines3's
names, :data:`reciperl.io.logging.PUBLIC_TAGS`), so a W&B workspace made for either reads a reciperl
run. Every row carries ``global_step`` and every tag is plotted against it (``define_metric``): the
episodes of an iteration, logged at the env steps they ended, and the iteration's own row, at its
last step, keep their places on one axis.

W&B reads its own environment variables: ``WANDB_PROJECT`` (default here ``reciperl``),
``WANDB_ENTITY``, ``WANDB_MODE=offline`` (no network; ``wandb sync`` uploads later) or ``disabled``.
Its files go under ``<run>/wandb/``. The W&B run id is kept in ``<run>/wandb_id`` (written once,
atomically), so ``reciperl resume`` continues the same W&B run (``resume="allow"``).
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Any, Sequence

from reciperl.io.logging import EPISODE_LENGTH_TAG, EPISODE_RETURN_TAG, scalar_items

ID_FILE = "wandb_id"
DEFAULT_PROJECT = "reciperl"
STEP_KEY = "global_step"


def _wandb() -> Any:
    try:
        import wandb
    except ImportError:
        raise ImportError("train.loggers=wandb needs the wandb package: pip install 'reciperl[wandb]'") from None
    return wandb


def run_id(run_dir: Path) -> str:
    """The W&B run id of ``run_dir``: read from ``<run>/wandb_id``, or made (random hex) and written there."""
    from reciperl.io.checkpoint import write_atomic

    path = run_dir / ID_FILE
    if path.is_file():
        rid = path.read_text().strip()
        if rid:
            return rid
    rid = secrets.token_hex(8)  # not the global RNGs: logging leaves training's streams untouched
    write_atomic(path, rid.encode(), what="W&B run id")
    return rid


class WandbSink:
    """A :class:`~reciperl.io.logging.Sink` logging to a W&B run (created on construction)."""

    def __init__(self, run_dir: str | Path) -> None:
        wandb = _wandb()
        run_dir = Path(run_dir)
        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", DEFAULT_PROJECT), name=run_dir.name,
                              id=run_id(run_dir), resume="allow", dir=str(run_dir),
                              reinit="create_new")  # a self-play run has one W&B run per side, side by side
        self.run.define_metric(STEP_KEY)
        self.run.define_metric("*", step_metric=STEP_KEY)

    def scalars(self, step: int, metrics: dict[str, float]) -> None:
        self.run.log({STEP_KEY: int(step), **dict(scalar_items(metrics))})

    def episodes(self, rows: Sequence[tuple[int, float, float]]) -> None:
        for step, ret, length in rows:
            self.run.log({STEP_KEY: int(step), EPISODE_RETURN_TAG: float(ret), EPISODE_LENGTH_TAG: float(length)})

    def hparams(self, flat: dict[str, Any], text: str) -> None:
        self.run.config.update(flat, allow_val_change=True)

    def flush(self) -> None:
        """W&B streams its rows itself (offline: into ``<run>/wandb/``); nothing to force here."""

    def close(self) -> None:
        self.run.finish()


__all__ = ["WandbSink", "run_id"]
