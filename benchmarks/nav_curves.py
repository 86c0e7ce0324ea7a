"""Training curves of spike-navigation runs side by side: success, crash, final distance, reward terms, action std.

    python benchmarks/nav_curves.py RUN[=LABEL] [RUN[=LABEL] ...] --out docs/img/nav_curves.png [--x steps|hours]

Each run's ``metrics.csv`` (one row per iteration: the means over the training episodes that ended in
it) is smoothed over ``--smooth`` iterations. ``--x hours`` puts the run's own training wall time on
the x axis (the cumulative ``time/rollout_s + time/update_s`` of its iterations, evaluations and
checkpoints left out), for comparing runs at equal wall-clock time; wall time depends on what else the
machine ran, so say so beside the figure. Also prints, per run, the last row's values and its
cumulative training hours.
"""

from __future__ import annotations

import argparse
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

PANELS = (("episode/success", "success rate"), ("episode/crash", "crash rate"),
          ("episode/final_distance_to_goal", "final distance to goal (m)"),
          ("reward_terms/distance_to_goal", "reward: distance (c1 = 5 m)"),
          ("reward_terms/distance_near", "reward: distance (0.8 m)"), ("charts/action_std", "action std"))


def read(run: str) -> dict[str, list[float]]:
    from reciperl.io.logging import read_metrics

    path = os.path.join(run, "metrics.csv")
    try:
        rows = read_metrics(path)
    except OSError as e:
        raise SystemExit(f"error: cannot read {path} ({e.strerror}); pass a run directory") from None
    cols: dict[str, list[float]] = {}
    hours = 0.0
    for r in rows:
        if "charts/sps" not in r:
            continue  # an evaluation-only row
        hours += (r.get("time/rollout_s", 0.0) + r.get("time/update_s", 0.0)) / 3600
        cols.setdefault("hours", []).append(hours)
        for k in ("global_step",) + tuple(k for k, _ in PANELS):
            cols.setdefault(k, []).append(r.get(k, float("nan")))
    return cols


def smooth(v: list[float], n: int) -> list[float]:
    out, window = [], []
    for x in v:
        if x == x:  # not NaN
            window.append(x)
        window = window[-n:]
        out.append(sum(window) / len(window) if window else float("nan"))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run directories, each optionally =LABEL")
    p.add_argument("--out", required=True)
    p.add_argument("--x", choices=("steps", "hours"), default="steps")
    p.add_argument("--smooth", type=int, default=20)
    p.add_argument("--title", default="")
    a = p.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 7.5))
    for spec in a.runs:
        run, _, label = spec.partition("=")
        cols = read(run)
        x = cols["hours"] if a.x == "hours" else cols["global_step"]
        for ax, (key, _) in zip(axes.flat, PANELS):
            ax.plot(x, smooth(cols[key], a.smooth), label=label or os.path.basename(run.rstrip("/")), lw=1.2)
        last = {k: cols[k][-1] for k, _ in PANELS}
        print(f"{label or run}: {int(cols['global_step'][-1]):,} steps, {cols['hours'][-1]:.2f} h of training, "
              + ", ".join(f"{k.split('/')[-1]} {v:.3f}" for k, v in last.items()))
    for ax, (_, title) in zip(axes.flat, PANELS):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("training wall time (h)" if a.x == "hours" else "env steps")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    if a.title:
        fig.suptitle(a.title)
    fig.tight_layout()
    fig.savefig(a.out, dpi=90)
    print("wrote", a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
