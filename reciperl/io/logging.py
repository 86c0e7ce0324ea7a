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
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any, Iterable, Iterator

EXTRA_SUFFIX = "_extra"
EXTRA_HEADER = ["row", "global_step", "key", "value"]


def extra_path(path: str | Path) -> Path:
    """The late-key file that belongs to a metrics CSV: ``metrics.csv`` -> ``metrics_extra.csv``."""
    path = Path(path)
    return path.with_name(f"{path.stem}{EXTRA_SUFFIX}{path.suffix}")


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
    """Writes ``metrics.csv`` (append-only, constant memory) and TensorBoard events under a run directory."""

    def __init__(self, run_dir: str | Path, tensorboard: bool = True, columns: Iterable[str] = ()) -> None:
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
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(Path(run_dir)))
            except ImportError:  # tensorboard is a core dependency, but stay usable without it
                self.tb = None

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
        if self.tb is not None:
            for k, v in metrics.items():
                if isinstance(v, (int, float)) and math.isfinite(v):
                    self.tb.add_scalar(k, v, step)

    def sync(self) -> None:
        """fsync ``metrics.csv`` (and its late-key file): called with every checkpoint, so its rows survive a crash."""
        _fsync(self.path)
        _fsync(self.extra)
        if self.tb is not None:
            self.tb.flush()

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
        if self.tb is not None:
            self.tb.flush()
            self.tb.close()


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
