"""Checkpoints: the whole training state in one file, written atomically, loaded safely.

Loading always uses ``torch.load(..., weights_only=True)``: a checkpoint holds only tensors and plain
Python containers, so a file carrying pickled code is rejected instead of executed. Every failure
mode (missing, truncated, corrupt, foreign, malicious) becomes one :class:`CheckpointError` whose
message says what is wrong with which file.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

FORMAT = "reciperl-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint cannot be written or read; the message names the file and the fix."""


def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write ``state`` to ``path`` atomically (a crash mid-write never leaves a half file behind)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "format_version": FORMAT_VERSION, **state}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if path.is_dir():
        raise CheckpointError(f"{path} is a directory; pass a checkpoint file (or a run directory to `reciperl resume`)")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (the write was interrupted?); use an earlier checkpoint")
    if not zipfile.is_zipfile(path):
        # torch.save writes a zip archive; anything else is damaged or some other format
        raise CheckpointError(f"checkpoint {path} is corrupt or truncated, or not a torch checkpoint at all; use an earlier checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(
            f"checkpoint {path} holds objects other than tensors and plain containers and was refused by the "
            f"safe loader (weights_only=True); it is not a reciperl checkpoint or it was tampered with ({_short(e)})"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, KeyError) as e:
        raise CheckpointError(f"checkpoint {path} is corrupt or truncated and cannot be read ({_short(e)})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path} is a readable torch file but not a reciperl checkpoint (no '{FORMAT}' marker)")
    if state.get("format_version", 0) > FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {state['format_version']}, newer than this reciperl "
            f"understands ({FORMAT_VERSION}); upgrade reciperl"
        )
    return state


def _short(e: BaseException) -> str:
    msg = str(e).strip().splitlines()
    return msg[0][:200] if msg else type(e).__name__
