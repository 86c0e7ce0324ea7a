"""Plots of checkpoint-population evaluations (matplotlib, headless ``Agg``).

- :func:`win_rate_heatmap`: cell (row A, column B) = fraction of the A–B games won by A, rows and
  columns in the results' order (by training step), the game counts written in the cells; the
  win-rate heatmaps of chapter 5 of "Autonomous Drone Control: A Reinforcement Learning Approach"
  (Hansen) (defenders against attacker checkpoints).
- :func:`variance_heatmap`: per cell, the variance (or standard deviation) of that win rate across
  repeated runs (seeds) — the thesis's variance heatmaps.
- :func:`rating_curve`: ratings (mean ± std band) against training step, one line per series (e.g.
  attackers / defenders of IPPO and S-IPPO, as the thesis's Elo-score figures).
- :func:`outcome_breakdown`: stacked bars of outcome shares per method.

Each function writes the figure to ``path`` and returns the numbers it drew (the image's array, or
the bars' heights), so a caller or a test can check them. Bad input is one ``ValueError`` line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from reciperl.selfplay.ratings import MatchResults

#: above this many cells the per-cell annotations are skipped (they no longer fit)
MAX_ANNOTATED_CELLS = 900


def _plt():  # noqa: ANN202
    import matplotlib

    matplotlib.use("Agg")  # headless: no display needed
    import matplotlib.pyplot as plt

    return plt


def _check_results(results: object, where: str) -> MatchResults:
    if not isinstance(results, MatchResults):
        raise ValueError(f"{where} needs a MatchResults (see reciperl.selfplay.ratings), got {type(results).__name__}")
    return results


def _ticks(ax, names: Sequence[str], axis: str, max_labels: int = 25) -> None:  # noqa: ANN001
    step = max(1, int(np.ceil(len(names) / max_labels)))
    pos = np.arange(0, len(names), step)
    labels = [names[k] for k in pos]
    if axis == "x":
        ax.set_xticks(pos)
        ax.set_xticklabels(labels, rotation=90, fontsize=7)
    else:
        ax.set_yticks(pos)
        ax.set_yticklabels(labels, fontsize=7)


def _heatmap(values: np.ndarray, rows: Sequence[str], cols: Sequence[str], path: str | Path, title: str, cbar: str,
             text: np.ndarray | None, vmin: float | None, vmax: float | None, cmap: str,
             row_label: str, col_label: str) -> np.ndarray:
    plt = _plt()
    r, c = values.shape
    fig, ax = plt.subplots(figsize=(min(2 + 0.45 * c, 16), min(1.5 + 0.4 * r, 14)), dpi=100)
    im = ax.imshow(np.ma.masked_invalid(values), cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto", interpolation="nearest")
    fig.colorbar(im, ax=ax, label=cbar)
    _ticks(ax, cols, "x")
    _ticks(ax, rows, "y")
    ax.set_xlabel(col_label)
    ax.set_ylabel(row_label)
    ax.set_title(title)
    if text is not None and r * c <= MAX_ANNOTATED_CELLS:
        lo, hi = im.get_clim()
        mid = 0.5 * (lo + hi)
        for i in range(r):
            for j in range(c):
                v = values[i, j]
                color = "white" if np.isfinite(v) and v < mid else "black"
                ax.text(j, i, text[i, j], ha="center", va="center", fontsize=6, color=color)
    fig.tight_layout()
    fig.savefig(path)
    drawn = np.ma.filled(np.ma.asarray(im.get_array(), dtype=float), np.nan)  # what the image holds
    plt.close(fig)
    return drawn


def win_rate_heatmap(results: MatchResults, path: str | Path, title: str = "win rate of the row player",
                     annotate_counts: bool = True, draws_as_half: bool = False, vmin: float | None = 0.0,
                     vmax: float | None = 1.0, cmap: str = "viridis", row_label: str = "row player",
                     col_label: str = "column player") -> np.ndarray:
    """Heatmap of ``results.win_rate()``: cell (row A, column B) = fraction of the A–B games won by A.

    Rows and columns keep the results' order (sort the players by training step when building
    them). ``annotate_counts`` writes ``wins/games`` in each cell (skipped above
    ``MAX_ANNOTATED_CELLS`` cells); a pair without games is blank (NaN). ``draws_as_half`` plots
    the mean score instead (a draw half a win). ``vmin`` / ``vmax`` clip the colour scale (the
    thesis clips its heatmaps to [0.25, 0.45] to show the trend). Returns the plotted ``[rows, cols]``
    array.
    """
    results = _check_results(results, "win_rate_heatmap")
    rate = results.win_rate(draws_as_half=draws_as_half)
    text = None
    if annotate_counts:
        n = results.game_counts
        w = results.wins_row + (0.5 * results.draws if draws_as_half else 0)
        text = np.array([[f"{w[i, j]:g}/{n[i, j]}" if n[i, j] else "" for j in range(rate.shape[1])]
                         for i in range(rate.shape[0])], dtype=object)
    return _heatmap(rate, results.row_names, results.col_names, path, title, "win rate", text, vmin, vmax, cmap,
                    row_label, col_label)


def variance_heatmap(results: Sequence[MatchResults], path: str | Path, title: str = "win-rate variance across runs",
                     statistic: str = "var", draws_as_half: bool = False, annotate: bool = False, cmap: str = "magma",
                     row_label: str = "row player", col_label: str = "column player") -> np.ndarray:
    """Per cell, the spread across runs (seeds) of the row player's win rate: ``statistic`` ``"var"``
    (sample variance, ddof 1) or ``"std"``.

    Every run must have the same row and column names in the same order. A cell counts the runs in
    which that pair played; fewer than two such runs leave it blank (NaN). Returns the plotted array.
    """
    runs = list(results) if not isinstance(results, MatchResults) else [results]
    if len(runs) < 2:
        raise ValueError(f"variance_heatmap needs the results of at least 2 runs, got {len(runs)}")
    for k, r in enumerate(runs):
        _check_results(r, f"variance_heatmap (run {k})")
        if (r.row_names, r.col_names) != (runs[0].row_names, runs[0].col_names):
            raise ValueError(f"variance_heatmap: run {k} names other players (or another order) than run 0; "
                             "give every run the same row_names and col_names")
    if statistic not in ("var", "std"):
        raise ValueError(f"variance_heatmap: statistic must be 'var' or 'std', not {statistic!r}")
    rates = np.stack([r.win_rate(draws_as_half=draws_as_half) for r in runs])  # [runs, rows, cols]
    have = np.isfinite(rates).sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.nansum(rates, 0) / np.maximum(have, 1)
        var = np.nansum((rates - mean) ** 2, 0) / np.maximum(have - 1, 1)
    out = np.where(have >= 2, var if statistic == "var" else np.sqrt(var), np.nan)
    text = np.vectorize(lambda v: "" if not np.isfinite(v) else f"{v:.3f}", otypes=[object])(out) if annotate else None
    return _heatmap(out, runs[0].row_names, runs[0].col_names, path, title,
                    "variance" if statistic == "var" else "standard deviation", text, 0.0, None, cmap, row_label, col_label)


def rating_curve(steps: Sequence[float], ratings_by_series: Mapping[str, tuple[Sequence[float], Sequence[float]]],
                 path: str | Path, title: str = "ratings", xlabel: str = "training step", ylabel: str = "rating") -> np.ndarray:
    """Mean rating ± std (a shaded band) against ``steps``, one line per series ``{name: (mean, std)}``.

    Returns the plotted means ``[series, steps]`` in the mapping's order.
    """
    x = np.asarray(steps, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"rating_curve: steps must be a non-empty 1-D sequence, got shape {x.shape}")
    if not ratings_by_series:
        raise ValueError("rating_curve: ratings_by_series is empty; give {name: (mean, std)} for at least one series")
    means = []
    for name, pair in ratings_by_series.items():
        try:
            m, s = pair
        except (TypeError, ValueError):
            raise ValueError(f"rating_curve: series {name!r} must be a (mean, std) pair of sequences") from None
        m, s = np.asarray(m, dtype=float), np.asarray(s, dtype=float)
        if m.ndim == 0 or s.ndim == 0:
            raise ValueError(f"rating_curve: series {name!r} must be a (mean, std) pair of sequences, not one sequence")
        if m.shape != x.shape or s.shape != x.shape:
            raise ValueError(f"rating_curve: series {name!r} has mean shape {m.shape} and std shape {s.shape}; "
                             f"both must match steps {x.shape}")
        means.append((name, m, s))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.8), dpi=100)
    for name, m, s in means:
        (line,) = ax.plot(x, m, label=name)
        ax.fill_between(x, m - s, m + s, color=line.get_color(), alpha=0.2, linewidth=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    drawn = np.stack([np.asarray(line.get_ydata(), dtype=float) for line in ax.get_lines()])
    plt.close(fig)
    return drawn


def outcome_breakdown(counts_by_method: Mapping[str, Mapping[str, int]], path: str | Path, title: str = "outcomes",
                      normalize: bool = True, outcomes: Sequence[str] | None = None) -> np.ndarray:
    """Stacked bars, one per method: the share (or, ``normalize=False``, the count) of each outcome.

    ``counts_by_method`` is ``{method: {outcome: count}}``; the stack order is ``outcomes`` or the
    outcomes in first-seen order (a method without an outcome counts 0 of it). Returns the bar
    heights ``[methods, outcomes]``.
    """
    if not counts_by_method:
        raise ValueError("outcome_breakdown: counts_by_method is empty; give {method: {outcome: count}} for at least one method")
    names: list[str] = list(outcomes) if outcomes is not None else []
    if outcomes is None:
        for counts in counts_by_method.values():
            names += [k for k in counts if k not in names]
    else:
        extra = sorted({k for c in counts_by_method.values() for k in c} - set(names))
        if extra:
            raise ValueError(f"outcome_breakdown: outcomes {', '.join(map(repr, extra))} are not in the given outcomes list")
    if not names:
        raise ValueError("outcome_breakdown: no outcomes; each method needs {outcome: count}")
    h = np.zeros((len(counts_by_method), len(names)))
    for m, (method, counts) in enumerate(counts_by_method.items()):
        for k, name in enumerate(names):
            v = counts.get(name, 0)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"outcome_breakdown: {method!r} has count {v!r} for {name!r}; counts are >= 0")
            h[m, k] = v
        if normalize and h[m].sum() == 0:
            raise ValueError(f"outcome_breakdown: {method!r} has no games; shares need at least one")
    if normalize:
        h = h / h.sum(1, keepdims=True)
    plt = _plt()
    methods = list(counts_by_method)
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(methods) + 2.5), 3.8), dpi=100)
    bottom = np.zeros(len(methods))
    for k, name in enumerate(names):
        ax.bar(methods, h[:, k], bottom=bottom, label=name)
        bottom += h[:, k]
    ax.set_ylabel("share of games" if normalize else "games")
    ax.set_title(title)
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    drawn = np.array([[p.get_height() for p in cont] for cont in ax.containers]).T  # [methods, outcomes]
    plt.close(fig)
    return drawn


__all__ = ["MAX_ANNOTATED_CELLS", "outcome_breakdown", "rating_curve", "variance_heatmap", "win_rate_heatmap"]
