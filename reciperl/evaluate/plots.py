"""Learning-curve plots (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

from reciperl.io.logging import read_metrics


def plot_curve(metrics_csv: str | Path, out: str | Path, title: str = "") -> Path:
    """Episodic training return (and deterministic evaluations) against environment steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(metrics_csv) if Path(metrics_csv).exists() else []
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=100)
    tr = [(r["global_step"], r["charts/episodic_return"]) for r in rows if "charts/episodic_return" in r]
    ev = [(r["global_step"], r["eval/mean_return"], r.get("eval/std_return", 0.0)) for r in rows if "eval/mean_return" in r]
    if tr:
        ax.plot(*zip(*tr), label="training episodes (mean of last 100)")
    if ev:
        xs, ms, ss = zip(*ev)
        ax.errorbar(xs, ms, yerr=ss, fmt="o", capsize=3, label="deterministic evaluation")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episodic return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if tr or ev:
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return Path(out)
