"""Outcome fractions against env steps for single-side combat runs (``reciperl train ... --env
reciperl/CombatAttacker-v0`` / ``CombatDefender-v0``), from their ``metrics.csv``.

    python benchmarks/engage_curves.py LABEL=RUN:OUTCOME ... --out docs/img/engage_curves.png

``OUTCOME`` is one of the ``outcome/*`` episode metrics (``interception``, ``target_reached``,
``defender_crash``, ...). Each curve is the fraction of the training episodes that ended with that
outcome, averaged over ``--bins`` equal spans of the run's env steps (episodes end in bursts, so
single iterations are noisy).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def curve(run: Path, outcome: str, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """The fraction of training episodes with ``outcome``, averaged over ``bins`` equal spans of env steps."""
    rows = [r for r in csv.DictReader(open(run / "metrics.csv")) if r.get(f"outcome/{outcome}") not in (None, "")]
    if not rows:
        raise SystemExit(f"{run}/metrics.csv has no outcome/{outcome} values")
    x = np.array([float(r["global_step"]) for r in rows])
    y = np.array([float(r[f"outcome/{outcome}"]) for r in rows])
    edges = np.linspace(0.0, x[-1], bins + 1)
    idx = np.clip(np.searchsorted(edges, x, side="left") - 1, 0, bins - 1)
    keep = [b for b in range(bins) if (idx == b).any()]
    return np.array([edges[b + 1] for b in keep]), np.array([y[idx == b].mean() for b in keep])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="LABEL=RUN:OUTCOME")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--bins", type=int, default=30)
    p.add_argument("--title", default="training episodes by outcome")
    a = p.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for spec in a.runs:
        label, _, rest = spec.partition("=")
        path, _, outcome = rest.rpartition(":")
        if not path or not outcome:
            raise SystemExit(f"{spec!r}: give LABEL=RUN:OUTCOME, e.g. defender=runs/d:interception")
        x, y = curve(Path(path), outcome, a.bins)
        ax.plot(x, 100 * y, label=f"{label} ({outcome.replace('_', ' ')})")
    ax.set_xlabel("env steps")
    ax.set_ylabel("% of training episodes")
    ax.set_ylim(0, 100)
    ax.set_title(a.title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
