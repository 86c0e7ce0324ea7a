"""Metric logging to CSV (one row per iteration, env steps as x-axis) and TensorBoard."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any


class MetricLogger:
    """Writes ``metrics.csv`` and TensorBoard events under a run directory."""

    def __init__(self, run_dir: str | Path, tensorboard: bool = True) -> None:
        self.path = Path(run_dir) / "metrics.csv"
        self.columns: list[str] = []
        self.rows: list[dict[str, Any]] = []
        if self.path.exists():  # resuming: keep the rows written so far
            with self.path.open() as f:
                reader = csv.DictReader(f)
                self.columns = list(reader.fieldnames or [])
                self.rows = list(reader)
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(Path(run_dir)))
            except ImportError:  # tensorboard is a core dependency, but stay usable without it
                self.tb = None

    def log(self, step: int, metrics: dict[str, float]) -> None:
        row = {"global_step": step, **{k: v for k, v in metrics.items() if v is not None}}
        new = [k for k in row if k not in self.columns]
        self.rows.append(row)
        if new or not self.path.exists():
            self.columns += new
            self._rewrite()
        else:
            with self.path.open("a", newline="") as f:
                csv.DictWriter(f, self.columns).writerow(row)
        if self.tb is not None:
            for k, v in metrics.items():
                if isinstance(v, (int, float)) and math.isfinite(v):
                    self.tb.add_scalar(k, v, step)

    def _rewrite(self) -> None:
        tmp = self.path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, self.columns)
            w.writeheader()
            w.writerows(self.rows)
        tmp.replace(self.path)

    def truncate_after(self, step: int) -> None:
        """Drop rows logged after ``step`` (a resumed run repeats the iterations after its checkpoint)."""
        keep = [r for r in self.rows if int(float(r["global_step"])) <= step]
        if len(keep) != len(self.rows):
            self.rows = keep
            self._rewrite()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.flush()
            self.tb.close()


def read_metrics(path: str | Path) -> list[dict[str, float]]:
    with Path(path).open() as f:
        out = []
        for r in csv.DictReader(f):
            out.append({k: float(v) for k, v in r.items() if v not in ("", None)})
        return out
