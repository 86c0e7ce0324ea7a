"""Learning-curve plots (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

from reciperl.io.logging import read_metrics


def plot_curve(metrics_csv: str | Path, out: str | Path, title: str = "", xlabel: str = "environment steps") -> Path:
    """Episodic training return (and deterministic evaluations) against the run's step counter
    (``xlabel`` names it: environment steps, or expert labels for an imitation run)."""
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
    ax.set_xlabel(xlabel)
    ax.set_ylabel("episodic return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if tr or ev:
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return Path(out)


def plot_episode_metrics(metrics_csvs: list[str | Path], out: str | Path, labels: list[str] | None = None,
                         prefixes: tuple[str, ...] = ("reward_terms/", "episode/"), cols: int = 3) -> Path:
    """One panel per logged episode metric (per-term reward sums ``reward_terms/*``, success and crash
    rates ``episode/*``) against environment steps, one line per run: the reward-term breakdown of a
    drone task (section 4.3 of *Autonomous Drone Control: A Reinforcement Learning Approach* plots each
    term's contribution)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [read_metrics(p) for p in metrics_csvs]
    labels = labels or [Path(p).parent.name for p in metrics_csvs]
    names: list[str] = []
    for rows in runs:
        for r in rows:
            names += [k for k in r if k.startswith(prefixes) and k not in names]
    if not names:
        raise ValueError(f"no column starting with {', '.join(prefixes)} in {', '.join(map(str, metrics_csvs))}")
    rows_n = (len(names) + cols - 1) // cols
    fig, axes = plt.subplots(rows_n, cols, figsize=(3.6 * cols, 2.6 * rows_n), dpi=100, squeeze=False)
    for ax, name in zip(axes.flat, names):
        for rows, label in zip(runs, labels):
            pts = [(r["global_step"], r[name]) for r in rows if name in r]
            if pts:
                ax.plot(*zip(*pts), label=label, lw=1)
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc="best")
    fig.supxlabel("environment steps", fontsize=9)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return Path(out)
