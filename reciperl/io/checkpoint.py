"""Checkpoints: the whole training state in one file, written atomically, verified and loaded safely.

Loading always uses ``torch.load(..., weights_only=True)``: a checkpoint holds only tensors and plain
Python containers, so a file carrying pickled code is rejected instead of executed. Every failure
mode (missing, truncated, corrupt, altered, foreign, malicious, NaN weights, disk full, read-only
directory) becomes one :class:`CheckpointError` whose message says what is wrong with which file.

Format 2 (this version) wraps the serialised state in an envelope with its SHA-256, verified on
load, so a file whose bytes were altered is refused instead of evaluating to another score::

    {"format": "reciperl-checkpoint", "format_version": 2, "sha256": hex, "payload": uint8 tensor}

and the state inside is ``{"recipe", "env_id", "seed", "policy" (spec: spaces, image block),
"learner" (model, optimisers, KL-beta, reward scaler, generator), "runner" (RNG streams, env state,
observations, counters, episode statistics), "version"}``. Format 1 files (a flat dict, no checksum)
are migrated on load by :func:`migrate`.

Writes go to a unique temporary file in the target folder, are fsynced, then renamed over the
target; the temporary file is removed on any failure.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import torch

FORMAT = "reciperl-checkpoint"
FORMAT_VERSION = 2


class CheckpointError(RuntimeError):
    """A checkpoint cannot be written or read; the message names the file and the fix."""


def _serialise(obj: Any) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write ``state`` to ``path`` atomically (a crash mid-write never leaves a half file behind)."""
    path = Path(path)
    data = _serialise(state)
    envelope = {"format": FORMAT, "format_version": FORMAT_VERSION, "sha256": hashlib.sha256(data).hexdigest(),
                "payload": torch.frombuffer(bytearray(data), dtype=torch.uint8)}
    write_atomic(path, _serialise(envelope), what="checkpoint")
    return path


def write_atomic(path: Path, data: bytes, what: str = "file", retry: str = "resume the run") -> None:
    """``data`` to ``path`` through a unique, fsynced temporary file; one clear error on any OS failure.

    Every file a run writes goes through here (checkpoints, exported policies, ``eval.json``, sweep and
    tournament reports), so a full disk (ENOSPC), a file-size limit (EFBIG), a read-only folder or a
    kill mid-write leaves the previous file whole and raises one :class:`CheckpointError` naming the
    file and the cause (``retry`` says what to do once the disk has room). The written file gets the mode an ordinary ``open()`` would give it
    (``0o666 & ~umask``), not ``mkstemp``'s private 0600, so a run shared through a group-readable
    folder stays readable.
    """
    path = Path(path)
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fchmod(f.fileno(), file_mode())
            os.fsync(f.fileno())
        os.replace(tmp, path)  # the folder is not fsynced: after a power cut the old file may be back, whole
        tmp = None
    except OSError as e:
        raise CheckpointError(f"cannot write the {what} {path}: {e.strerror or e} ({os_error_hint(e, retry)})") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def current_umask() -> int:
    """The process umask, read without changing it where Linux shows it (``/proc/self/status``).

    Elsewhere it falls back to ``os.umask(0); os.umask(old)``, which is racy against threads creating
    files at that instant (they would get mode 0666 for a moment); reciperl writes from one thread.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0)
    os.umask(old)
    return old


def file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would create: ``0o666`` less the umask."""
    return 0o666 & ~current_umask()


def os_error_hint(e: OSError, retry: str = "resume the run") -> str:
    """The cause of a failed write in words, and its fix (``retry``: what to do once there is room)."""
    import errno

    return {errno.ENOSPC: f"the disk is full: free space and {retry}",
            errno.EDQUOT: f"the disk quota is exceeded: free space and {retry}",
            errno.EFBIG: "the file is larger than the file-size limit (ulimit -f) or the file system allows: "
                         "raise the limit or write elsewhere",
            errno.EROFS: "the file system is read-only: give a writable --runs-dir",
            errno.EACCES: "permission denied: give a writable --runs-dir",
            errno.EPERM: "permission denied: give a writable --runs-dir",
            errno.ENOTDIR: "a part of the path is a file, not a folder: choose another --runs-dir or run name",
            errno.EISDIR: "the target is a folder"}.get(e.errno or 0, "check the path and the disk")


#: the environment variable that raises (or lowers) :data:`MAX_CHECKPOINT_BYTES`, in bytes
MAX_CHECKPOINT_BYTES_ENV = "RECIPERL_MAX_CHECKPOINT_BYTES"
#: the largest checkpoint read, on disk and unpacked: 2 GiB, far above any policy reciperl trains
MAX_CHECKPOINT_BYTES = 2 * 1024**3


def max_checkpoint_bytes() -> int:
    """The size limit of :func:`load_checkpoint`: ``$RECIPERL_MAX_CHECKPOINT_BYTES`` or 2 GiB."""
    raw = os.environ.get(MAX_CHECKPOINT_BYTES_ENV)
    if raw is None or not raw.strip():
        return MAX_CHECKPOINT_BYTES
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value < 1:
        raise CheckpointError(f"{MAX_CHECKPOINT_BYTES_ENV}={raw!r} must be a whole number of bytes >= 1 "
                              f"(unset it for {MAX_CHECKPOINT_BYTES:,})")
    return value


def _check_size(src: Path | io.BytesIO, path: Path, limit: int) -> None:
    """Refuse a checkpoint larger than ``limit`` on disk or once unpacked, before anything is unpickled.

    A torch file is a zip archive whose central directory declares every member's unpacked size, and
    the loader allocates what it declares: a few-kilobyte zip bomb or a many-gigabyte file would take
    the machine's memory before any check on its contents could run.
    """
    size = path.stat().st_size if isinstance(src, Path) else len(src.getbuffer())
    unpacked = size
    try:
        with zipfile.ZipFile(src) as z:
            unpacked = sum(i.file_size for i in z.infolist())
    except (zipfile.BadZipFile, OSError, ValueError, EOFError):
        pass  # not a zip: _torch_load reports it as damaged
    finally:
        if not isinstance(src, Path):
            src.seek(0)
    if max(size, unpacked) > limit:
        what = f"{size:,} bytes" if size >= unpacked else f"{size:,} bytes that unpack to {unpacked:,}"
        raise CheckpointError(f"checkpoint {path} is {what}, over the {limit:,}-byte limit; it is not a reciperl "
                              f"policy (or was tampered with): if you trust it, raise {MAX_CHECKPOINT_BYTES_ENV}")


def load_checkpoint(path: str | Path, check_finite: bool = True) -> dict[str, Any]:
    """Read, verify and migrate a checkpoint; returns the format-2 state dict (plus ``format`` keys)."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if path.is_dir():
        raise CheckpointError(f"{path} is a directory; pass a checkpoint file (or a run directory to `reciperl resume`)")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (the write was interrupted?); use an earlier checkpoint")
    limit = max_checkpoint_bytes()
    _check_size(path, path, limit)
    outer = _torch_load(path, path)
    if not isinstance(outer, dict) or outer.get("format") != FORMAT:
        raise CheckpointError(f"{path} is a readable torch file but not a reciperl checkpoint (no '{FORMAT}' marker)")
    version = outer.get("format_version", 0)
    if version > FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {version}, newer than this reciperl understands ({FORMAT_VERSION}); upgrade reciperl")
    if version >= 2:
        payload = outer.get("payload")
        if not isinstance(payload, torch.Tensor) or payload.dtype != torch.uint8 or "sha256" not in outer:
            raise CheckpointError(f"checkpoint {path} has no payload or checksum; the file is damaged, use an earlier checkpoint")
        data = payload.numpy().tobytes()
        if hashlib.sha256(data).hexdigest() != outer["sha256"]:
            raise CheckpointError(f"checkpoint {path} fails its checksum: its bytes were altered or damaged; use an earlier checkpoint")
        inner = io.BytesIO(data)
        _check_size(inner, path, limit)  # the payload is itself a zip archive (a crafted one can be a bomb too)
        state = _torch_load(inner, path)
        if not isinstance(state, dict):
            raise CheckpointError(f"checkpoint {path} holds no training state")
    else:
        state = migrate(outer)
    check_layout(state, path)
    if check_finite:
        bad = [k for k, v in _model_tensors(state) if v.is_floating_point() and not torch.isfinite(v).all()]
        if bad:
            raise CheckpointError(f"checkpoint {path} holds NaN/inf weights ({', '.join(bad[:3])}); it cannot act or resume. "
                                  "Use an earlier checkpoint")
    state["format"], state["format_version"] = FORMAT, FORMAT_VERSION
    return state


#: what each part of a checkpoint (where present) must be: a wrong type there is a crafted or damaged
#: file, refused here in one line rather than met later as a TypeError deep in a loader
_MAPPING = (dict,)
_LAYOUT: dict[str, tuple[tuple[type, ...], str]] = {
    "recipe": (_MAPPING, "a mapping of recipe sections"),
    "env_id": ((str, type(None)), "an env id (text)"),
    "seed": ((int,), "a non-negative integer"),
    "policy": ((dict, type(None)), "a policy spec (a mapping)"),
    "learner": (_MAPPING, "a learner state (a mapping)"),
    "runner": (_MAPPING, "a runner state (a mapping)"),
    "agents": (_MAPPING, "a mapping of agents to their policy and learner"),
    "callbacks": (_MAPPING, "a mapping of callback states"),
    "imitation": (_MAPPING, "an imitation state (a mapping)"),
    "version": ((str,), "a version (text)"),
}
_LEARNER_PARTS = ("optimizer", "value_optimizer", "kl_beta", "reward_scaler")
_COUNTERS = ("global_step", "iteration", "total_steps")


def check_layout(state: dict[str, Any], path: Any) -> None:
    """Refuse a checkpoint whose parts have the wrong type (a recipe that is text, a seed that is not a
    number, weights that are no mapping of tensors, ...), naming the part: a file with a valid
    checksum can still have been crafted, and without this check its parts fail later as a
    ``TypeError`` or ``AttributeError`` traceback deep inside a loader, or are silently used.
    """
    def refuse(where: str, what: str, value: Any) -> None:
        raise CheckpointError(f"checkpoint {path} is damaged or crafted: its {where} is a {type(value).__name__}, not {what}; "
                              "use an earlier checkpoint")

    for key, (types, what) in _LAYOUT.items():
        if key in state and (not isinstance(state[key], types) or isinstance(state[key], bool)):
            refuse(f"'{key}'", what, state[key])
    if isinstance(state.get("seed"), int) and state["seed"] < 0:
        raise CheckpointError(f"checkpoint {path} is damaged or crafted: its seed {state['seed']} is negative; use an earlier checkpoint")

    def learner(where: str, lr: Any) -> None:
        if not isinstance(lr, dict):
            refuse(where, "a learner state (a mapping)", lr)
        model = lr.get("model")
        if not isinstance(model, dict):
            refuse(f"{where}.model", "a mapping of weight names to tensors", model)
        bad = next((k for k, v in model.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)), None)
        if bad is not None:
            refuse(f"{where}.model[{bad!r}]", "a tensor", model[bad])
        for part in _LEARNER_PARTS:
            if lr.get(part) is not None and not isinstance(lr[part], dict):
                refuse(f"{where}.{part}", "a state (a mapping)", lr[part])
        if "generator" in lr and not (isinstance(lr["generator"], torch.Tensor) and lr["generator"].dtype == torch.uint8):
            refuse(f"{where}.generator", "a generator state (a uint8 tensor)", lr["generator"])

    if "learner" in state:
        learner("learner", state["learner"])
    for agent, entry in (state.get("agents") or {}).items():
        if not isinstance(entry, dict):
            refuse(f"agents[{agent!r}]", "a mapping with its policy and learner", entry)
        if not isinstance(entry.get("policy"), (dict, type(None))):
            refuse(f"agents[{agent!r}].policy", "a policy spec (a mapping)", entry.get("policy"))
        learner(f"agents[{agent!r}].learner", entry.get("learner"))
    runner = state.get("runner")
    if isinstance(runner, dict):
        counters = runner.get("counters")
        if not isinstance(counters, dict):
            refuse("runner.counters", "a mapping of counters", counters)
        for k in _COUNTERS:
            v = counters.get(k, 0)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise CheckpointError(f"checkpoint {path} is damaged or crafted: its runner counter {k} is {v!r}, not a "
                                      "non-negative integer; use an earlier checkpoint")
        if not isinstance(runner.get("rng", {}), dict):
            refuse("runner.rng", "a mapping of RNG states", runner.get("rng"))
    for key, st in (state.get("callbacks") or {}).items():
        if not isinstance(st, dict):
            refuse(f"callbacks[{key!r}]", "a callback state (a mapping)", st)


class WeightsError(ValueError):
    """Weights that do not fit the network they are loaded into (names, shapes or dtypes)."""


def load_weights(model: torch.nn.Module, weights: Any) -> None:
    """``model.load_state_dict(weights)`` after checking every name, shape and dtype, so a crafted file
    is refused in one line naming the first difference: ``load_state_dict`` itself would copy integer
    or float64 tensors into float32 parameters without a word, and words its refusals over many lines."""
    if not isinstance(weights, dict):
        raise WeightsError(f"the weights are a {type(weights).__name__}, not a mapping of tensors")
    own = model.state_dict()
    missing, extra = [k for k in own if k not in weights], [k for k in weights if k not in own]
    if missing or extra:
        parts = ([f"missing {', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''}"] if missing else []) + \
                ([f"unexpected {', '.join(map(str, extra[:3]))}{' ...' if len(extra) > 3 else ''}"] if extra else [])
        raise WeightsError(f"the weights do not fit the recipe's network: {'; '.join(parts)}")
    for k, t in own.items():
        v = weights[k]
        if not isinstance(v, torch.Tensor):
            raise WeightsError(f"weight {k} is a {type(v).__name__}, not a tensor")
        if v.dtype != t.dtype:
            raise WeightsError(f"weight {k} is {str(v.dtype).replace('torch.', '')}, the network's is {str(t.dtype).replace('torch.', '')}")
        if v.shape != t.shape:
            raise WeightsError(f"weight {k} has shape {list(v.shape)}, the network's {list(t.shape)}")
    model.load_state_dict(weights)


def _model_tensors(state: dict[str, Any]) -> list[tuple[str, torch.Tensor]]:
    """Every learner's model tensors: the one learner's, each agent's of a multi-agent run (``agent:key``)."""
    def model_of(learner: Any) -> dict[str, Any]:
        m = learner.get("model", {}) if isinstance(learner, dict) else {}
        return m if isinstance(m, dict) else {}

    out = [(k, v) for k, v in model_of(state.get("learner")).items()]
    agents = state.get("agents")
    if not isinstance(agents, dict) and isinstance(state.get("selfplay"), dict):  # the layout before the one Runner
        agents = {a: {"learner": lr} for a, lr in (state["selfplay"].get("learners") or {}).items()}
    for a, entry in (agents.items() if isinstance(agents, dict) else ()):
        out += [(f"{a}:{k}", v) for k, v in model_of(entry.get("learner") if isinstance(entry, dict) else None).items()]
    return [(k, v) for k, v in out if isinstance(v, torch.Tensor)]


def _torch_load(src: Any, path: Path) -> Any:
    if isinstance(src, Path) and not zipfile.is_zipfile(src):
        # torch.save writes a zip archive; anything else is damaged or some other format
        raise CheckpointError(f"checkpoint {path} is corrupt or truncated, or not a torch checkpoint at all; use an earlier checkpoint")
    try:
        return torch.load(src, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(
            f"checkpoint {path} holds objects other than tensors and plain containers and was refused by the "
            f"safe loader (weights_only=True); it is not a reciperl checkpoint or it was tampered with ({_short(e)})"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, KeyError) as e:
        raise CheckpointError(f"checkpoint {path} is corrupt or truncated and cannot be read ({_short(e)})") from None


_V1_LEARNER = ("model", "optimizer", "value_optimizer", "kl_beta", "reward_scaler")


def migrate(sd: dict[str, Any]) -> dict[str, Any]:
    """A format-1 state (one flat dict) in the format-2 layout; keys it lacks stay absent (errors name them)."""
    if "learner" in sd or "model" not in sd:
        return dict(sd)
    rng = dict(sd.get("rng", {}))
    learner = {k: sd[k] for k in _V1_LEARNER if k in sd}
    if "generator" in rng:
        learner["generator"] = rng.pop("generator")
    counters = dict(sd.get("counters", {}))
    recent = sd.get("recent", {})
    episode_stats = {"episodes": counters.pop("episodes", 0), "returns": recent.get("returns", []),
                     "lengths": recent.get("lengths", []), "metrics": recent.get("metrics", {})}
    out = {k: sd[k] for k in ("recipe", "env_id", "seed", "version") if k in sd}
    out["policy"] = None  # format 1 stored no spec: flat policies are rebuilt from their weights
    out["learner"] = learner
    out["runner"] = {"rng": rng, "env": sd.get("env"), "obs": sd.get("obs"), "counters": counters, "episode_stats": episode_stats}
    return out


def one_line(e: BaseException, limit: int = 300) -> str:
    """An exception's message on one line (whitespace runs collapsed), at most ``limit`` characters."""
    msg = " ".join(str(e).split()) or type(e).__name__
    return msg if len(msg) <= limit else msg[: limit - 3] + "..."


def _short(e: BaseException) -> str:
    msg = str(e).strip().splitlines()
    return msg[0][:200] if msg else type(e).__name__
