"""Labelled datasets of imitation learning, on disk as ``.npz`` (numpy's zip of arrays) plus JSON provenance.

One sample per visited state (time-major within a round: step t of env 0, env 1, ..., then step t + 1):

==================  =========================  ==================================================
array               dtype, shape               meaning
==================  =========================  ==================================================
``obs``             float32 [N, D]             the env's observation (the learner's input)
``expert_actions``  int64 [N] / float32 [N, A] the expert's deterministic action: the label
``learner_actions`` like ``expert_actions``    what the learner would have done (sampled or its mode)
``expert_acted``    bool [N]                   the mixture let the expert act at this step
``episode_start``   bool [N]                   first step of an episode (a reset came before it)
``episode``         int64 [N]                  episode id, unique within the dataset
``env_index``       int64 [N]                  which parallel env visited the state
``round``           int64 [N]                  the DAgger round (0 = the expert's round; BC: 0)
``beta``            float32 [N]                the round's β (probability that the expert acts)
==================  =========================  ==================================================

Beside ``NAME.npz`` lies ``NAME.json``: ``format`` (this layout's version), ``expert``, ``env_id``,
``env_options``, ``seed``, ``observation_dim``, ``action_space``, ``labels`` (total) and
``labels_per_round``, and anything else the writer adds. Any numpy (``np.load(path)``) reads it; no
reciperl needed. :func:`load_dataset` checks the file, the arrays' shapes and the provenance and
answers a damaged or mismatched dataset with one :class:`DatasetError` line.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

DATASET_FORMAT = 1
ARRAYS = ("obs", "expert_actions", "learner_actions", "expert_acted", "episode_start", "episode", "env_index", "round", "beta")


class DatasetError(ValueError):
    """A dataset that cannot be used (missing, damaged, or for another env); the message names the fix."""


@dataclass
class Dataset:
    """Labelled states (see the module docstring for the fields); tensors on the CPU."""

    obs: Tensor
    expert_actions: Tensor
    learner_actions: Tensor
    expert_acted: Tensor
    episode_start: Tensor
    episode: Tensor
    env_index: Tensor
    round: Tensor
    beta: Tensor
    provenance: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    @property
    def num_episodes(self) -> int:
        return int(self.episode.unique().numel()) if len(self) else 0

    def labels_per_round(self) -> dict[int, int]:
        r, c = torch.unique(self.round, return_counts=True)
        return {int(a): int(b) for a, b in zip(r, c)}

    def arrays(self) -> dict[str, Tensor]:
        return {k: getattr(self, k) for k in ARRAYS}

    @classmethod
    def empty(cls, observation_dim: int, action_shape: tuple[int, ...], discrete: bool,
              provenance: dict[str, Any] | None = None) -> "Dataset":
        adt = torch.int64 if discrete else torch.float32
        z = lambda dt, *s: torch.zeros(0, *s, dtype=dt)  # noqa: E731
        return cls(z(torch.float32, observation_dim), z(adt, *action_shape), z(adt, *action_shape), z(torch.bool),
                   z(torch.bool), z(torch.int64), z(torch.int64), z(torch.int64), z(torch.float32), dict(provenance or {}))

    def extend(self, other: "Dataset") -> "Dataset":
        """This dataset with ``other``'s samples appended (DAgger's aggregation D ← D ∪ D_i); episode ids
        of ``other`` are shifted past this one's so they stay unique."""
        shift = int(self.episode.max()) + 1 if len(self) else 0
        parts = {k: torch.cat((getattr(self, k), getattr(other, k) + (shift if k == "episode" else 0))) for k in ARRAYS}
        return Dataset(**parts, provenance=dict(self.provenance))

    def head(self, n: int) -> "Dataset":
        """The first ``n`` samples."""
        return Dataset(**{k: getattr(self, k)[:n] for k in ARRAYS}, provenance=dict(self.provenance))

    # ------------------------------------------------------------------ disk
    def save(self, path: str | Path) -> Path:
        """Write ``path`` (``.npz``) and its ``.json`` provenance beside it, each atomically."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": DATASET_FORMAT, **self.provenance, "samples": len(self), "episodes": self.num_episodes,
                "labels": len(self), "labels_per_round": {str(k): v for k, v in self.labels_per_round().items()}}
        _atomic(path, lambda f: np.savez(f, **{k: v.numpy() for k, v in self.arrays().items()}))
        _atomic(path.with_suffix(".json"), lambda f: f.write(json.dumps(meta, indent=2, default=str).encode()))
        return path


def _atomic(path: Path, write: Any) -> None:
    """Stream ``write(file)`` into a temporary file beside ``path``, fsync, rename (a dataset can be large: it is
    not built in memory first, unlike small files); the result gets the umask's mode, not ``mkstemp``'s 0600."""
    from reciperl.io.checkpoint import CheckpointError, file_mode, os_error_hint

    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        raise CheckpointError(f"cannot write the dataset {path}: {e.strerror or e} ({os_error_hint(e)})") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_dataset(path: str | Path, env_id: str | None = None, observation_dim: int | None = None) -> Dataset:
    """Read a dataset written by :meth:`Dataset.save`; ``env_id`` / ``observation_dim`` check it fits the env.

    ``"minari:ID"`` reads the local Minari dataset ``ID`` instead (:func:`reciperl.imitation.minari_io.load_minari`)."""
    if isinstance(path, str) and path.startswith("minari:"):
        from reciperl.imitation.minari_io import load_minari

        return load_minari(path[len("minari:"):], env_id, observation_dim)
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    if not path.is_file():
        raise DatasetError(f"dataset {path} does not exist; record one with `reciperl collect --expert EXPERT --env ID`")
    meta_path = path.with_suffix(".json")
    try:
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    except (OSError, ValueError) as e:
        raise DatasetError(f"dataset provenance {meta_path} is not valid JSON ({e}); restore it or record the dataset again") from None
    if meta.get("format", DATASET_FORMAT) != DATASET_FORMAT:
        raise DatasetError(f"dataset {path} has format {meta.get('format')}, this reciperl reads format {DATASET_FORMAT}")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ARRAYS if k not in z.files]
            if missing:
                raise DatasetError(f"dataset {path} lacks the arrays {', '.join(missing)}; it was not written by reciperl collect/imitate")
            raw = {k: np.array(z[k]) for k in ARRAYS}
        # real numbers only: strings have no tensor, and complex observations or labels would slip
        # through as tensors no network or loss of reciperl can use
        odd = [f"{k} ({v.dtype})" for k, v in raw.items() if v.dtype.kind not in "biuf"]
        if odd:
            raise DatasetError(f"dataset {path} holds non-numeric or complex arrays: {', '.join(odd)}; "
                               "a reciperl dataset holds real numbers only: record it again with `reciperl collect`")
        arrays = {k: torch.from_numpy(v) for k, v in raw.items()}
    except DatasetError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise DatasetError(f"dataset {path} is damaged ({type(e).__name__}: {e}); record it again") from None
    n = arrays["obs"].shape[0]
    bad = [k for k, v in arrays.items() if v.shape[:1] != (n,)]
    if arrays["obs"].dim() != 2 or bad:
        raise DatasetError(f"dataset {path} is inconsistent: obs is {tuple(arrays['obs'].shape)} and "
                           f"{', '.join(bad) or 'obs'} do not have {n} rows; record it again")
    if not torch.isfinite(arrays["obs"]).all():
        raise DatasetError(f"dataset {path} holds NaN/inf observations; record it again")
    if env_id is not None and meta.get("env_id") not in (None, env_id):
        raise DatasetError(f"dataset {path} was recorded on {meta.get('env_id')}, not {env_id}; pass --env {meta.get('env_id')} "
                           "or record a dataset on this env")
    if observation_dim is not None and arrays["obs"].shape[1] != observation_dim:
        raise DatasetError(f"dataset {path} holds {arrays['obs'].shape[1]}-value observations but the env has {observation_dim}")
    meta = {k: v for k, v in meta.items() if k not in ("format", "samples", "episodes", "labels", "labels_per_round")}
    return Dataset(**arrays, provenance=meta)


__all__ = ["ARRAYS", "DATASET_FORMAT", "Dataset", "DatasetError", "load_dataset"]
