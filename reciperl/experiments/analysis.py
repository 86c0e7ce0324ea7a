"""Study analyses: ingredient impact (Exp. A), best cells (Exp. B), CDFs (Exp. C), seed bootstraps.

They follow section 5 of *The Successful Ingredients of Policy Gradient Algorithms* ("the paper" below).

Every function takes *records*: one dict per finished run with at least ``env`` (str), ``seed``
(int), ``overrides`` (dotted key -> value, including the random toggles drawn for that run) and
``score`` (final deterministic mean return). They are plain data, so a sweep's results store, a CSV
or a test can feed them alike.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

Record = dict[str, Any]


def _value(r: Record, key: str) -> Any:
    return r["overrides"].get(key)


# --------------------------------------------------------------------------- J_random
def random_policy_score(env_id: str, episodes: int = 100, seed: int = 0) -> dict[str, float]:
    """Mean return of a uniform random policy (the paper's J_random), ``episodes`` full episodes.

    Played by the one evaluator, :func:`~reciperl.evaluate.evaluation.evaluate_policy`, on one
    Gymnasium copy of ``env_id``: episode i starts from ``reset(seed=seed + i)`` and the actions come
    from one action-space stream seeded ``seed`` (:class:`~reciperl.evaluate.evaluation.RandomPolicy`),
    so a cached score is reproducible from its key alone.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"random_policy_score: episodes must be a whole number >= 1 (got {episodes!r}); "
                         "a score of no episode would be NaN")
    from reciperl.envs.gym_adapter import GymVecEnv
    from reciperl.evaluate.evaluation import RandomPolicy, evaluate_policy

    env = GymVecEnv(env_id, 1)
    try:
        ev = evaluate_policy(RandomPolicy(env.single_action_space, seed), env, episodes, [seed + i for i in range(episodes)])
    finally:
        env.close()
    return {"env": env_id, "mean_return": ev["mean_return"], "std_return": ev["std_return"],
            "episodes": episodes, "seed": seed}


def cached_random_score(env_id: str, cache: str | Path, episodes: int = 100, seed: int = 0) -> dict[str, float]:
    """:func:`random_policy_score`, cached in a JSON file keyed by env, episodes and seed."""
    cache = Path(cache)
    data = json.loads(cache.read_text()) if cache.exists() else {}
    key = f"{env_id}|{episodes}|{seed}"
    if key not in data:
        data[key] = random_policy_score(env_id, episodes, seed)
        from reciperl.io.checkpoint import write_atomic

        write_atomic(cache, json.dumps(data, indent=2).encode(), what="random-score cache", retry="run the command again")
    return data[key]


# --------------------------------------------------------------------------- Exp. A
def ingredient_impact(records: Iterable[Record], toggles: Sequence[str], j_random: dict[str, float]) -> list[dict[str, Any]]:
    """Impact of each toggled ingredient per environment, in percent.

    ``impact = (J+ - J-) / (J- - J_random) * 100`` where J+ / J- are the mean final scores of the
    runs with the ingredient on / off (every other ingredient and grid value averaged over, as the
    random toggling makes them balanced in expectation). The paper writes the ratio
    ``(J+ - J_random) / (J- - J_random)``, which is this number / 100 + 1; we report the change.
    The denominator is the improvement over random without the ingredient: when it is <= 0 (runs
    without the ingredient no better than random) the impact is undefined and reported as NaN.
    """
    by_env: dict[str, list[Record]] = defaultdict(list)
    for r in records:
        by_env[r["env"]].append(r)
    rows = []
    for env, rs in sorted(by_env.items()):
        jr = j_random[env]
        for key in toggles:
            on = [r["score"] for r in rs if bool(_value(r, key))]
            off = [r["score"] for r in rs if not bool(_value(r, key))]
            jp = float(np.mean(on)) if on else math.nan
            jm = float(np.mean(off)) if off else math.nan
            denom = jm - jr
            impact = (jp - jm) / denom * 100 if on and off and denom > 0 else math.nan
            rows.append({"env": env, "ingredient": key, "J_plus": jp, "J_minus": jm, "J_random": jr,
                         "n_plus": len(on), "n_minus": len(off), "impact_percent": impact})
    return rows


def impact_na_reason(row: dict[str, Any]) -> str:
    """Why an impact is undefined (NaN): the ingredient was never on, never off, or the runs without
    it were no better than random (the denominator J- - J_random <= 0)."""
    if not row["n_plus"]:
        return "never on"
    if not row["n_minus"]:
        return "never off"
    return "J− ≤ random"


def impact_figure(rows: list[dict[str, Any]], title: str = "Ingredient impact") -> Any:
    """Per-environment horizontal bar chart of the impacts (the paper's Figure 1 layout), a Figure.

    One row per ingredient in the order of ``rows``; an undefined impact has no bar but the
    annotation ``n/a (why)`` at zero (:func:`impact_na_reason`), so it does not read as a zero impact.
    """
    plt = _plt()
    envs = sorted({r["env"] for r in rows})
    fig, axes = plt.subplots(1, len(envs), figsize=(4.2 * len(envs), 0.45 * max(4, len({r['ingredient'] for r in rows})) + 1.2),
                             squeeze=False, dpi=100)
    for ax, env in zip(axes[0], envs):
        rs = [r for r in rows if r["env"] == env]
        names = [r["ingredient"].split(".")[-1] for r in rs]
        shown = [(y, r["impact_percent"]) for y, r in enumerate(rs) if not math.isnan(r["impact_percent"])]
        ax.barh([y for y, _ in shown], [v for _, v in shown], color=["#2a9d8f" if v >= 0 else "#e76f51" for _, v in shown])
        for y, r in enumerate(rs):
            if math.isnan(r["impact_percent"]):
                ax.annotate(f"n/a ({impact_na_reason(r)})", (0, y), xytext=(4, 0), textcoords="offset points",
                            va="center", ha="left", color="0.35", fontstyle="italic", fontsize=9)
        ax.set_yticks(range(len(rs)), names)
        ax.set_ylim(len(rs) - 0.5, -0.5)  # the first ingredient on top
        ax.axvline(0, color="black", lw=0.8)
        ax.set_title(env)
        ax.set_xlabel("impact (%)")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_impact(rows: list[dict[str, Any]], out: str | Path, title: str = "Ingredient impact") -> Path:
    """:func:`impact_figure` written to ``out``."""
    return _save(impact_figure(rows, title), out)


# --------------------------------------------------------------------------- Exp. B
def _label(r: Record, key: str | Sequence[str]) -> Any:
    """One key's value, or several keys' values joined by '/' (e.g. objective.kind + trust_region.kind)."""
    if isinstance(key, str):
        return _value(r, key)
    return "/".join(str(_value(r, k)) for k in key)


def best_cells(records: Iterable[Record], row_key: str | Sequence[str], col_key: str | Sequence[str],
               cell_keys: Sequence[str]) -> list[dict[str, Any]]:
    """For each (row, column) pair, the cell of ``cell_keys`` values maximising mean(J) - std(J) over seeds.

    The paper's Table 4: rows = trust region, columns = estimator, cells = (lr, M) or (delta) grids,
    4 seeds each; the table shows the selected cell's mean ± std. A row (or column) may combine
    several keys, e.g. ``("objective.kind", "trust_region.kind")`` tells IWPG, ESC and PPO apart.
    """
    groups: dict[tuple, list[float]] = defaultdict(list)
    for r in records:
        k = (r["env"], _label(r, row_key), _label(r, col_key), tuple(_value(r, c) for c in cell_keys))
        groups[k].append(float(r["score"]))
    best: dict[tuple, dict[str, Any]] = {}
    for (env, row, col, cell), scores in groups.items():
        m, s = float(np.mean(scores)), float(np.std(scores))
        cand = {"env": env, "row": row, "col": col, "cell": dict(zip(cell_keys, cell)), "mean": m, "std": s,
                "criterion": m - s, "seeds": len(scores)}
        key = (env, row, col)
        if key not in best or cand["criterion"] > best[key]["criterion"]:
            best[key] = cand
    return sorted(best.values(), key=lambda d: (d["env"], str(d["row"]), str(d["col"])))


def best_cells_markdown(cells: list[dict[str, Any]]) -> str:
    """One table per environment: rows x columns of ``mean ± std`` of the selected cells."""
    out = []
    for env in sorted({c["env"] for c in cells}):
        cs = [c for c in cells if c["env"] == env]
        rows = sorted({str(c["row"]) for c in cs})
        cols = sorted({str(c["col"]) for c in cs})
        table = {(str(c["row"]), str(c["col"])): c for c in cs}
        out.append(f"#### {env}\n")
        out.append("| | " + " | ".join(cols) + " |")
        out.append("|---|" + "---|" * len(cols))
        for row in rows:
            cells_txt = []
            for col in cols:
                c = table.get((row, col))
                cells_txt.append(f"{c['mean']:.1f} ± {c['std']:.1f}" if c else "–")
            out.append(f"| {row} | " + " | ".join(cells_txt) + " |")
        out.append("")
    return "\n".join(out)


# --------------------------------------------------------------------------- Exp. C
def score_cdfs(records: Iterable[Record], group_key: str) -> dict[str, np.ndarray]:
    """Sorted final scores per value of ``group_key`` (the empirical CDF's support)."""
    groups: dict[str, list[float]] = defaultdict(list)
    for r in records:
        groups[str(_value(r, group_key))].append(float(r["score"]))
    return {k: np.sort(np.asarray(v)) for k, v in sorted(groups.items())}


def mean_ranks(records: Iterable[Record], group_key: str, match_keys: Sequence[str]) -> dict[str, float]:
    """Mean rank of each group (1 = best) over the runs matched on ``match_keys`` (env, seed, grid cell).

    Runs are matched so each comparison is between configurations that differ only in ``group_key``;
    ties share the average rank.
    """
    matched: dict[tuple, dict[str, float]] = defaultdict(dict)
    for r in records:
        k = tuple([r["env"], r["seed"]] + [_value(r, m) for m in match_keys])
        matched[k][str(_value(r, group_key))] = float(r["score"])
    ranks: dict[str, list[float]] = defaultdict(list)
    for scores in matched.values():
        if len(scores) < 2:
            continue
        names = list(scores)
        vals = np.array([scores[n] for n in names])
        order = (-vals).argsort(kind="stable")
        rank = np.empty(len(vals))
        rank[order] = np.arange(1, len(vals) + 1)
        for v in np.unique(vals):  # average ties
            rank[vals == v] = rank[vals == v].mean()
        for n, rk in zip(names, rank):
            ranks[n].append(float(rk))
    return {n: float(np.mean(v)) for n, v in sorted(ranks.items())}


def plot_cdfs(cdfs: dict[str, np.ndarray], out: str | Path, title: str, ranks: dict[str, float] | None = None) -> Path:
    """:func:`cdf_figure` written to ``out``."""
    return _save(cdf_figure(cdfs, title, ranks), out)


def cdf_figure(cdfs: dict[str, np.ndarray], title: str, ranks: dict[str, float] | None = None) -> Any:
    """Empirical CDFs of final scores per group (the paper's Exp. C figures); legend shows mean ranks."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=100)
    for name, xs in cdfs.items():
        ys = np.arange(1, len(xs) + 1) / len(xs)
        label = f"{name} (mean rank {ranks[name]:.2f})" if ranks and name in ranks else name
        ax.step(xs, ys, where="post", label=label)
    ax.set_xlabel("final score J")
    ax.set_ylabel("fraction of runs with score ≤ J")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- curves
def curve_bands(curves: dict[str, list[tuple[np.ndarray, np.ndarray]]], grid_points: int = 100) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Mean ± std across seeds per group, each seed's (steps, returns) interpolated on a common grid."""
    out = {}
    for name, runs in curves.items():
        runs = [(np.asarray(x, float), np.asarray(y, float)) for x, y in runs if len(x)]
        if not runs:
            continue
        hi = min(x[-1] for x, _ in runs)
        lo = max(x[0] for x, _ in runs)
        grid = np.linspace(lo, hi, grid_points)
        ys = np.stack([np.interp(grid, x, y) for x, y in runs])
        out[name] = (grid, ys.mean(0), ys.std(0))
    return out


def plot_curve_bands(bands: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]], out: str | Path, title: str) -> Path:
    """:func:`curve_bands_figure` written to ``out``."""
    return _save(curve_bands_figure(bands, title), out)


def curve_bands_figure(bands: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]], title: str) -> Any:
    """Mean return per group with a ±1 std band, against environment steps."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=100)
    for name, (x, m, s) in bands.items():
        ax.plot(x, m, label=name)
        ax.fill_between(x, m - s, m + s, alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episodic return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def write_rows_csv(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """``rows`` as a CSV table (the union of their keys), written atomically (a failed write keeps the previous table)."""
    import io

    from reciperl.io.checkpoint import write_atomic

    path = Path(path)
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    f = io.StringIO(newline="")
    w = csv.DictWriter(f, cols)
    w.writeheader()
    for r in rows:
        w.writerow({k: (json.dumps(v) if isinstance(v, dict) else v) for k, v in r.items()})
    write_atomic(path, f.getvalue().encode(), what="report table", retry="run the command again")
    return path


def impact_markdown(rows: list[dict[str, Any]]) -> str:
    out = ["| env | ingredient | J+ | J− | J_random | n+ / n− | impact % |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        imp = "n/a" if math.isnan(r["impact_percent"]) else f"{r['impact_percent']:+.1f}"
        out.append(f"| {r['env']} | {r['ingredient']} | {r['J_plus']:.1f} | {r['J_minus']:.1f} | {r['J_random']:.1f} | "
                   f"{r['n_plus']} / {r['n_minus']} | {imp} |")
    return "\n".join(out)


# --------------------------------------------------------------------------- seeds
def seed_bootstrap(a: Sequence[float], b: Sequence[float] | None = None, resamples: int = 10_000, ci: float = 0.95,
                   seed: int = 0) -> tuple[float, float, float]:
    """``(point, low, high)``: the mean of ``a`` (or ``mean(a) - mean(b)``) and its percentile bootstrap interval.

    Each resample draws every group's seeds with replacement, on its own (two methods' seeds are
    independent runs), and takes the mean (difference); ``low`` / ``high`` are the ``(1 ± ci) / 2``
    percentiles of the resampled statistics. Non-finite values are dropped; an empty group gives NaN.
    With few seeds the interval is coarse (4 seeds have only 35 distinct resamples), and it says how
    much the seeds differ, not how much the games within a seed vary.
    """
    if isinstance(resamples, bool) or not isinstance(resamples, int) or resamples < 1:
        raise ValueError(f"seed_bootstrap: resamples must be a whole number >= 1, got {resamples!r}")
    if not 0.0 < ci < 1.0:
        raise ValueError(f"seed_bootstrap: ci must be in (0, 1), got {ci!r} (0.95 for a 95 % interval)")
    rng = np.random.default_rng(seed)
    groups = [np.asarray(g, dtype=float) for g in ((a,) if b is None else (a, b))]
    groups = [g[np.isfinite(g)] for g in groups]
    if any(g.size == 0 for g in groups):
        return math.nan, math.nan, math.nan
    means = [g[rng.integers(0, g.size, (resamples, g.size))].mean(1) for g in groups]
    stat = means[0] if b is None else means[0] - means[1]
    point = groups[0].mean() if b is None else groups[0].mean() - groups[1].mean()
    lo, hi = np.percentile(stat, [50 * (1 - ci), 50 * (1 + ci)])
    return float(point), float(lo), float(hi)


def _save(fig: Any, out: str | Path) -> Path:
    """Write ``fig`` to ``out`` and close it."""
    fig.savefig(out)
    _plt().close(fig)
    return Path(out)


def _plt():  # noqa: ANN202
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
