"""Metric logging to CSV (one row per iteration, env steps as x-axis) and TensorBoard.

``metrics.csv`` is append-only and the logger holds no rows in memory: a run of any length costs
the same few kilobytes (the column names), and a kill loses at most the rows after the last
checkpoint, never the file. The rules:

* **Header.** The header is written once, with the first row: ``global_step``, the first row's keys,
  then the keys the run declares up front (``columns=``: the evaluation and episode keys a trainer
  logs only later) that the first row lacks. It is never rewritten.
* **Late keys.** A key first seen after the header was written cannot get a column of its own
  without rewriting the file. Such values go, from that row on, to ``metrics_extra.csv`` next to it,
  one ``row,global_step,key,value`` line each (``row``: the 0-based data row of ``metrics.csv`` they
  belong to). :func:`read_metrics` merges them back, so every reader gets each row with every key,
  exactly as a file with a wider header would give it; ``metrics.csv`` alone stays a valid CSV file
  with a row per iteration (the declared columns keep the common late keys in it).
* **Durability.** Each row is flushed to the OS as it is logged; :meth:`MetricLogger.sync` fsyncs
  both files (the runner calls it whenever it writes a checkpoint), so a row a checkpoint counts is
  on disk with it.
* **Resume.** :meth:`MetricLogger.truncate_after` cuts both files, by byte offset, after the last row
  whose step is at most the checkpoint's (the header stays): a resumed run repeats no row.

Beside the CSV file, every row goes to the run's *sinks* (``train.loggers``: ``tensorboard``, the
default, and ``wandb``), which all take the same calls (:class:`Sink`). The CSV columns are
reciperl's own names, kept stable for every reader (plots, sweeps, the experiment store); the sinks
show the names CleanRL and Stable-Baselines3 users know, where the meaning is theirs
(:data:`PUBLIC_TAGS`): ``charts/SPS``, ``losses/policy_loss``, ``losses/value_loss``,
``eval/mean_reward``, ``rollout/ep_rew_mean`` (the mean over the last 100 episodes, the CSV's
``charts/episodic_return``), and, as CleanRL logs them, ``charts/episodic_return`` /
``charts/episodic_length`` once per finished episode at the env step it ended.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any, Iterable, Iterator, Protocol, Sequence

EXTRA_SUFFIX = "_extra"
EXTRA_HEADER = ["row", "global_step", "key", "value"]


def extra_path(path: str | Path) -> Path:
    """The late-key file that belongs to a metrics CSV: ``metrics.csv`` -> ``metrics_extra.csv``."""
    path = Path(path)
    return path.with_name(f"{path.stem}{EXTRA_SUFFIX}{path.suffix}")


#: CSV column (reciperl's name) -> the tag the sinks log it under: CleanRL's names for the iteration's
#: charts and losses (``ppo_continuous_action.py``), Stable-Baselines3's for the rolling episode means and
#: the evaluation (``rollout/ep_rew_mean``, ``eval/mean_reward``: its ``Monitor`` and ``EvalCallback``).
#: Keys not listed (``losses/entropy``, ``losses/approx_kl``, ``losses/clipfrac``, ``charts/learning_rate``,
#: ``losses/explained_variance``, ``rollout/success_rate``, ...) already have those names and keep them.
PUBLIC_TAGS = {
    "charts/sps": "charts/SPS",
    "losses/policy": "losses/policy_loss",
    "losses/value": "losses/value_loss",
    "charts/episodic_return": "rollout/ep_rew_mean",
    "charts/episodic_length": "rollout/ep_len_mean",
    "eval/mean_return": "eval/mean_reward",
    "eval/std_return": "eval/std_reward",  # the name of SB3's evaluate_policy's second value (it logs no std tag)
}
#: the tags of one finished training episode (CleanRL's), logged at the env step where it ended
EPISODE_RETURN_TAG = "charts/episodic_return"
EPISODE_LENGTH_TAG = "charts/episodic_length"
#: what ``train.loggers`` may name (metrics.csv is always written)
LOGGERS = ("tensorboard", "wandb")


def public_tag(key: str) -> str:
    """The sink tag of a CSV column (:data:`PUBLIC_TAGS`; other keys unchanged)."""
    return PUBLIC_TAGS.get(key, key)


def scalar_items(metrics: dict[str, Any]) -> list[tuple[str, float]]:
    """``(tag, value)`` for every finite number of an iteration's metrics, under its public tag."""
    return [(public_tag(k), float(v)) for k, v in metrics.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]


class Sink(Protocol):
    """Where the rows of a :class:`MetricLogger` go besides ``metrics.csv`` (TensorBoard, Weights & Biases).

    ``scalars``: one iteration's metrics under their CSV names (a sink maps them with
    :func:`public_tag`); ``episodes``: the training episodes that ended since the last call as
    ``(env step, return, length)``; ``hparams``: the run's recipe once, flat (``{"lr.lr": 3e-4, ...}``),
    and as the YAML ``reciperl recipe show`` prints.
    """

    def scalars(self, step: int, metrics: dict[str, float]) -> None: ...

    def episodes(self, rows: Sequence[tuple[int, float, float]]) -> None: ...

    def hparams(self, flat: dict[str, Any], text: str) -> None: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...


def check_loggers(names: Iterable[str]) -> None:
    """Refuse, before any work, a ``train.loggers`` name that is unknown or whose package is missing."""
    for name in names:
        if name not in LOGGERS:
            raise ValueError(f"train.loggers names {name!r}; choose from {', '.join(LOGGERS)} (metrics.csv is always written)")
        if name == "wandb":
            from reciperl.io.wandb_sink import _wandb

            _wandb()


def make_sinks(run_dir: str | Path, names: Iterable[str] = ("tensorboard",)) -> list[Sink]:
    """The sinks ``train.loggers`` names, writing under ``run_dir``."""
    check_loggers(names)
    out: list[Sink] = []
    for name in dict.fromkeys(names):
        if name == "tensorboard":
            from reciperl.io.tensorboard_sink import TensorBoardSink

            sink = TensorBoardSink.open(run_dir)
            if sink is not None:
                out.append(sink)
        elif name == "wandb":
            from reciperl.io.wandb_sink import WandbSink

            out.append(WandbSink(run_dir))
    return out


def _line(values: list[Any]) -> bytes:
    """One CSV line, formatted exactly as ``csv.writer`` does (floats by ``repr``, quoting when needed)."""
    buf = io.StringIO()
    csv.writer(buf).writerow(values)
    return buf.getvalue().encode()


def _append(path: Path, data: bytes) -> None:
    with path.open("ab") as f:
        f.write(data)


def _fsync(path: Path) -> None:
    if path.exists():
        with path.open("rb+") as f:
            os.fsync(f.fileno())


class MetricLogger:
    """Writes ``metrics.csv`` (append-only, constant memory) and its sinks (TensorBoard events, W&B) under a run directory.

    ``sinks``: the sinks to feed (default: TensorBoard when ``tensorboard``, else none).
    """

    def __init__(self, run_dir: str | Path, tensorboard: bool = True, columns: Iterable[str] = (),
                 sinks: list[Sink] | None = None) -> None:
        self.path = Path(run_dir) / "metrics.csv"
        self.extra = extra_path(self.path)
        self.declared = [c for c in dict.fromkeys(columns) if c != "global_step"]
        self.columns: list[str] = []  # the header of metrics.csv (empty until the first row)
        self.late: set[str] = set()  # keys that live in metrics_extra.csv
        self.n_rows = 0  # data rows in metrics.csv
        if self.path.exists() and self.path.stat().st_size > 0:  # resuming: continue the file written so far
            with self.path.open(newline="") as f:
                self.columns = next(csv.reader(f), [])
                self.n_rows = sum(1 for _ in f)
            if self.extra.exists():
                with self.extra.open(newline="") as f:
                    r = csv.reader(f)
                    next(r, None)
                    self.late = {row[2] for row in r if len(row) == 4}
        if sinks is None:
            sinks = make_sinks(run_dir) if tensorboard else []
        self.sinks: list[Sink] = list(sinks)

    @property
    def known(self) -> list[str]:
        """Every key this file holds: its header's columns, then the late keys."""
        return self.columns + sorted(self.late - set(self.columns))

    def log(self, step: int, metrics: dict[str, float]) -> None:
        row = {"global_step": step, **{k: v for k, v in metrics.items() if v is not None}}
        if not self.columns:  # the first row fixes the header
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.columns = [*row, *(k for k in self.declared if k not in row)]
            _append(self.path, _line(self.columns))
        header = set(self.columns)
        _append(self.path, _line([row.get(k, "") for k in self.columns]))
        late = [(k, v) for k, v in row.items() if k not in header]
        if late:
            new_file = not self.extra.exists() or self.extra.stat().st_size == 0
            data = b"".join(_line([self.n_rows, step, k, v]) for k, v in late)
            _append(self.extra, (_line(EXTRA_HEADER) if new_file else b"") + data)
            self.late.update(k for k, _ in late)
        self.n_rows += 1
        for sink in self.sinks:
            sink.scalars(step, metrics)

    def episodes(self, rows: Sequence[tuple[int, float, float]]) -> None:
        """Finished training episodes ``(env step, return, length)`` to the sinks (the CSV has a row per iteration)."""
        if rows:
            for sink in self.sinks:
                sink.episodes(rows)

    def hparams(self, flat: dict[str, Any], text: str) -> None:
        """The run's recipe to the sinks (TensorBoard's HParams and a text panel, W&B's config)."""
        for sink in self.sinks:
            sink.hparams(flat, text)

    def sync(self) -> None:
        """fsync ``metrics.csv`` (and its late-key file): called with every checkpoint, so its rows survive a crash."""
        _fsync(self.path)
        _fsync(self.extra)
        for sink in self.sinks:
            sink.flush()

    def truncate_after(self, step: int) -> None:
        """Drop rows logged after ``step`` (a resumed run repeats the iterations after its checkpoint).

        Cuts the file at the byte offset after the last row whose ``global_step`` is at most ``step``
        (the header stays), reading one line at a time; the late-key file is cut at the same row.
        """
        if not self.path.exists() or not self.columns:
            return
        keep_rows, cut = 0, None
        with self.path.open("rb") as f:
            header = f.readline()
            if not header.endswith(b"\n"):  # killed while writing the header: start the file again
                f.close()
                os.truncate(self.path, 0)
                self.columns, self.n_rows, self.late = [], 0, set()
                self.extra.unlink(missing_ok=True)
                return
            offset = len(header)  # the header stays
            for line in f:
                try:  # a torn last line (a crash mid-row) has no newline: it goes too
                    s = float(line.split(b",", 1)[0]) if line.endswith(b"\n") else math.inf
                except ValueError:
                    s = math.inf
                if s > step:
                    cut = offset
                    break
                keep_rows += 1
                offset += len(line)
        if cut is not None:
            os.truncate(self.path, cut)
        self.n_rows = keep_rows
        self._truncate_extra(keep_rows)

    def _truncate_extra(self, rows: int) -> None:
        if not self.extra.exists():
            return
        with self.extra.open("rb") as f:
            offset = len(f.readline())
            for line in f:
                try:
                    r = int(line.split(b",", 1)[0]) if line.endswith(b"\n") else rows
                except ValueError:
                    r = rows
                if r >= rows:
                    os.truncate(self.extra, offset)
                    break
                offset += len(line)
        with self.extra.open(newline="") as f:  # the late keys that are left (a handful of names)
            rd = csv.reader(f)
            next(rd, None)
            self.late = {row[2] for row in rd if len(row) == 4}

    def close(self) -> None:
        for sink in self.sinks:
            sink.flush()
            sink.close()
        self.sinks = []


def _extra_rows(path: Path) -> Iterator[tuple[int, str, str]]:
    ex = extra_path(path)
    if not ex.exists():
        return
    with ex.open(newline="") as f:
        rd = csv.reader(f)
        next(rd, None)
        for r in rd:
            if len(r) == 4:
                yield int(r[0]), r[2], r[3]


def read_metrics(path: str | Path) -> list[dict[str, float]]:
    """Every row of a metrics CSV as ``{key: value}`` (empty cells left out), late keys merged back in."""
    path = Path(path)
    extra: dict[int, dict[str, str]] = {}
    for i, k, v in _extra_rows(path):
        extra.setdefault(i, {})[k] = v
    with path.open() as f:
        out = []
        for i, r in enumerate(csv.DictReader(f)):
            r = {**r, **extra.get(i, {})}
            out.append({k: float(v) for k, v in r.items() if v not in ("", None)})
        return out
