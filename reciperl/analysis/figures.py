"""Figures of an Information Plane run (matplotlib, Agg backend: no display needed).

The figures of "Analysis of the Information Plane for Deep Reinforcement Learning Using Proximal
Policy Optimization", from the per-epoch table of
:class:`~reciperl.analysis.recorder.InformationPlaneRecorder` (``infoplane.csv``):

* :func:`plot_losses`: the loss components (clipped surrogate, value, entropy) over epochs;
* :func:`plot_gradients_weights`: pre-clip gradient norms and mean absolute weights per layer;
* :func:`plot_information_plane`: the trajectories I(X;h1)–I(Ŷ;h1), I(X;h2)–I(Ŷ;h2), I(X;h1)–I(h1;h2),
  I(X;h1)–I(Y;h1), I(X;h2)–I(Y;h2), coloured by epoch, with N, k, the estimator's ceiling (dashed)
  and the shuffle-test null band (grey) drawn, since a KSG estimate on 64 samples cannot exceed
  ψ(N) − ψ(k+1) = 4.18 bits and can be that high for any deterministic layer;
* :func:`plot_test_stage`: the Fibonacci-seed test stage's returns and entropies over training;
* :func:`plot_control`: every layer's curves over epochs beside the control I(X;Y), per estimator;
* :func:`plot_compare`: one run measured several ways (estimators, z-scoring) or several seeds.

Every Information Plane figure names its estimator setting in the title (``ksg``: the paper's, NPEET's
KSG on raw values; ``-z``: z-scored; ``mixed``: Ross's estimator on the label; ``binning``).

:func:`make_figures` writes all of them for a run directory.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

#: the Information Plane panels: (x pair, y pair, x label, y label)
PANELS: tuple[tuple[str, str, str, str], ...] = (
    ("X_h1", "h1_Yhat", "I(X; h1)", "I(Ŷ; h1)"),
    ("X_h2", "h2_Yhat", "I(X; h2)", "I(Ŷ; h2)"),
    ("X_h1", "h1_h2", "I(X; h1)", "I(h1; h2)"),
    ("X_h1", "h1_Y", "I(X; h1)", "I(Y; h1)"),
    ("X_h2", "h2_Y", "I(X; h2)", "I(Y; h2)"),
)


def _plt():  # noqa: ANN202
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def read_table(path: str | Path) -> dict[str, np.ndarray]:
    """``infoplane.csv`` as columns: numbers as float arrays (NaN where empty), text as str arrays."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    out: dict[str, np.ndarray] = {}
    for key in rows[0]:
        vals = [r[key] for r in rows]
        try:
            out[key] = np.array([float(v) if v != "" else math.nan for v in vals])
        except ValueError:
            out[key] = np.array(vals)
    return out


def _as_table(table: dict[str, Any] | Sequence[dict[str, Any]] | str | Path) -> dict[str, np.ndarray]:
    if isinstance(table, (str, Path)):
        return read_table(table)
    if isinstance(table, dict):
        return {k: np.asarray(v) for k, v in table.items()}
    rows = list(table)
    if not rows:
        return {}
    keys = list(rows[0])
    out = {}
    for k in keys:
        vals = [r.get(k, math.nan) for r in rows]
        try:
            out[k] = np.array([math.nan if v in ("", None) else float(v) for v in vals])
        except (TypeError, ValueError):
            out[k] = np.array(vals)
    return out


def _epochs(t: dict[str, np.ndarray]) -> np.ndarray:
    return t["global_epoch"] if "global_epoch" in t else np.arange(len(next(iter(t.values()))))


def _first(t: dict[str, np.ndarray], key: str, default: Any = math.nan) -> Any:
    if key not in t or len(t[key]) == 0:
        return default
    v = t[key]
    if v.dtype.kind == "f":
        finite = v[np.isfinite(v)]
        return finite[0] if len(finite) else default
    return v[0]


def plot_losses(table: Any, path: str | Path, title: str = "") -> Path:
    """Clipped surrogate, value loss and entropy per epoch (three panels)."""
    t = _as_table(table)
    plt = _plt()
    ep = _epochs(t)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, (col, name) in zip(axes, (("loss_policy", "clipped surrogate loss"), ("loss_value", "value loss"),
                                     ("entropy", "entropy (nats)"))):
        if col in t:
            ax.plot(ep, t[col], lw=1)
        ax.set_xlabel("epoch")
        ax.set_title(name)
        ax.grid(alpha=0.3)
    if "loss_value" in t and np.nanmax(t["loss_value"]) > 0:
        axes[1].set_yscale("log")
    fig.suptitle(title or "loss components per epoch")
    fig.tight_layout()
    return _save(fig, path)


def plot_gradients_weights(table: Any, path: str | Path, title: str = "") -> Path:
    """Pre-clip gradient norm per layer (log scale) and mean |W| per layer, actor and critic."""
    t = _as_table(table)
    plt = _plt()
    ep = _epochs(t)
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    for j, side in enumerate(("actor", "critic")):
        for col in sorted(c for c in t if c.startswith(f"grad_{side}.")):
            if np.isfinite(t[col]).any():
                axes[0, j].plot(ep, t[col], lw=1, label=col[5:])
        for col in sorted(c for c in t if c.startswith(f"weight_{side}.")):
            axes[1, j].plot(ep, t[col], lw=1, label=col[7:])
        axes[0, j].set_title(f"{side}: gradient norm before clipping")
        axes[1, j].set_title(f"{side}: mean |W|")
        for i in range(2):
            axes[i, j].grid(alpha=0.3)
            if axes[i, j].lines:
                axes[i, j].legend(fontsize=8)
        if axes[0, j].lines:
            axes[0, j].set_yscale("log")
        axes[1, j].set_xlabel("epoch")
    if "grad_norm" in t:
        axes[0, 0].plot(ep, t["grad_norm"], lw=0.8, color="k", alpha=0.5, label="global (clip scope)")
        axes[0, 0].legend(fontsize=8)
    fig.suptitle(title or "gradient and weight evolution")
    fig.tight_layout()
    return _save(fig, path)


def _band(t: dict[str, np.ndarray], pair: str, prefix: str, cp: str = "") -> tuple[float, float] | None:
    if prefix:  # the probe has no shuffle test
        return None
    lo, hi = t.get(f"{cp}null_lo_{pair}"), t.get(f"{cp}null_hi_{pair}")
    if lo is None or hi is None or not np.isfinite(hi).any():
        return None
    return float(np.nanmin(lo)), float(np.nanmax(hi))


def _ceiling(t: dict[str, np.ndarray], pair: str, prefix: str, meta: dict[str, Any], cp: str = "") -> float:
    # a label pair measured by Ross's estimator has its own ceiling (finite only for that estimator)
    lc = t.get(f"{cp}{prefix}label_ceiling")
    label = pair.endswith("_Y") and lc is not None and bool(np.isfinite(lc).any())
    key = f"{cp}{prefix}label_ceiling" if label else f"{cp}{prefix}ceiling"
    if key not in t:
        return math.nan
    v = t[key]
    return float(np.nanmax(v)) if np.isfinite(v).any() else math.nan


def estimator_name(t: dict[str, np.ndarray] | Any, cp: str = "") -> str:
    """The estimator setting of a table's columns (``cp``: a compared estimator's column prefix)."""
    t = _as_table(t)
    name = _first(t, f"{cp}estimator_name", "")
    if isinstance(name, str) and name:
        return name
    if cp:
        return cp.rstrip("_").replace("_", "-")
    est = _first(t, "estimator", "")  # tables written before the name column
    return f"{est}{'-z' if est != 'binning' and _first(t, 'zscore', 0) else ''}"


def compared_prefixes(t: dict[str, np.ndarray] | Any) -> list[str]:
    """Column prefixes of the estimators measured beside the primary (``"mixed_z_"`` …)."""
    t = _as_table(t)
    return [c[: -len("estimator_name")] for c in t if c.endswith("_estimator_name")]


def plot_information_plane(table: Any, path: str | Path, meta: dict[str, Any] | None = None, probe: bool = False,
                           panels: Sequence[tuple[str, str, str, str]] = PANELS, title: str = "", zoom: bool = True,
                           smooth: int = 10, compared: str = "") -> Path:
    """The Information Plane trajectories, one panel per pair of pairs, coloured by epoch.

    ``probe=True`` plots the probe-set estimates (``probe_mi_*`` columns, rows where it was measured).
    Panels whose columns are missing (no reference labels: no Y) are left out. Dashed lines: the
    estimator's ceiling on each axis (KSG ψ(N) − ψ(k+1); Ross ψ(N) − ⟨ψ(N_l)⟩ for a label pair;
    log2 N for binning); grey bands: the shuffle-test null interval (min of the 5 % to max of the
    95 % quantiles over the run). ``zoom`` adds a second row on the trajectory's own scale, with its
    running mean over ``smooth`` epochs (one update of ``infoplane-ppo``) marked start to end.
    ``compared``: the column prefix of an estimator measured beside the primary one (``"mixed_z_"``);
    the estimator's name is in the title either way.
    """
    t = _as_table(table)
    meta = meta or {}
    plt = _plt()
    cp = compared
    prefix = cp + ("probe_" if probe else "")
    have = [p for p in panels if f"{prefix}mi_{p[0]}" in t and f"{prefix}mi_{p[1]}" in t]
    if not have:
        raise ValueError("the table has none of the Information Plane columns" + (" of the probe" if probe else ""))
    ep = _epochs(t)
    keep = np.isfinite(t[f"{prefix}mi_{have[0][0]}"])
    rows = 2 if zoom else 1
    fig, axes = plt.subplots(rows, len(have), figsize=(4.2 * len(have), 3.9 * rows + 0.4), squeeze=False)
    sc = None
    window = 1 if probe else smooth
    for j, (px, py, lx, ly) in enumerate(have):
        x, y = t[f"{prefix}mi_{px}"][keep], t[f"{prefix}mi_{py}"][keep]
        e = ep[keep]
        ax = axes[0, j]
        for pair, draw in ((px, ax.axvspan), (py, ax.axhspan)):
            b = _band(t, pair, "probe_" if probe else "", cp)
            if b is not None:
                draw(b[0], b[1], color="0.6", alpha=0.25, lw=0)
        cx, cy = (_ceiling(t, px, "probe_" if probe else "", meta, cp), _ceiling(t, py, "probe_" if probe else "", meta, cp))
        if math.isfinite(cx):
            ax.axvline(cx, ls="--", color="0.3", lw=0.8)
        if math.isfinite(cy):
            ax.axhline(cy, ls="--", color="0.3", lw=0.8)
        ax.plot(x, y, color="0.7", lw=0.5, zorder=1)
        sc = ax.scatter(x, y, c=e, cmap="viridis", s=9, zorder=2)
        lc = t.get(f"{prefix}label_ceiling" if not probe else f"{cp}probe_label_ceiling")
        ross = py.endswith("_Y") and lc is not None and bool(np.isfinite(lc).any())
        ax.set_title(f"{lx} vs {ly}" + (" (Ross)" if ross else ""), fontsize=9)
        if zoom:  # the same trajectory, zoomed, with its running mean over one update
            z = axes[1, j]
            xs, ys, es = x, y, e
            if window > 1 and len(x) > window:
                z.scatter(x, y, c=e, cmap="viridis", s=6, alpha=0.35, zorder=1)
                k_ = np.ones(window) / window
                xs, ys, es = np.convolve(x, k_, "valid"), np.convolve(y, k_, "valid"), e[window - 1:]
            if len(xs):
                z.plot(xs, ys, color="0.2", lw=0.6, zorder=2)
                z.scatter(xs, ys, c=es, cmap="viridis", s=10, zorder=3)
                z.annotate("start", (xs[0], ys[0]), fontsize=8, xytext=(4, 4), textcoords="offset points")
                z.annotate("end", (xs[-1], ys[-1]), fontsize=8, xytext=(4, -10), textcoords="offset points")
            z.set_title(f"zoom{f', running mean over {window} epochs' if window > 1 else ''}", fontsize=8)
        for a in axes[:, j]:
            a.set_xlabel(f"{lx} [bits]")
            a.set_ylabel(f"{ly} [bits]")
            a.grid(alpha=0.3)
    n = _first(t, "probe_N" if probe else "N")
    k = _first(t, "k")
    est = estimator_name(t, cp)
    ceil = _first(t, f"{prefix}ceiling")
    scale = "" if est == "binning" else (", z-scored" if est.endswith("-z") else ", raw values")
    sub = (f"estimator {est}{scale}, N = {int(n) if math.isfinite(n) else '?'}, k = {int(k) if math.isfinite(k) else '?'}, "
           f"ceiling {ceil:.2f} bits (dashed){'' if probe else ', shuffle-test null (grey)'}")
    fig.suptitle((title or ("Information Plane on the probe set" if probe else "Information Plane (minibatch of 64, mean per epoch)"))
                 + "\n" + sub, fontsize=10)
    fig.tight_layout()
    if sc is not None:
        cb = fig.colorbar(sc, ax=list(axes.ravel()), shrink=0.85, pad=0.01)
        cb.set_label("epoch")
    return _save(fig, path)


def plot_control(table: Any, path: str | Path, smooth: int = 10, probe: bool = False, title: str = "") -> Path:
    """Every layer's curves over epochs beside the control I(X;Y), for every estimator of the table.

    One row per estimator (the primary, then each compared one), one column per hidden layer h_i:
    I(X;h_i), I(h_i;Ŷ) and I(h_i;Y) (running mean over ``smooth`` epochs) and, dashed black, I(X;Y).
    I(X;Y) depends on no weight, only on which states the minibatches hold (and on the estimator):
    a layer curve that moves with it shows the on-policy state distribution moving, not the layer.
    """
    t = _as_table(table)
    plt = _plt()
    layers = sorted({c.split("_")[2] for c in t if c.startswith("mi_X_h")}, key=lambda h: int(h[1:]))
    if not layers:
        raise ValueError("the table has no I(X; h_i) columns")
    cps = [""] + compared_prefixes(t)
    fig, axes = plt.subplots(len(cps), len(layers), figsize=(4.6 * len(layers), 3.3 * len(cps) + 0.5), squeeze=False)
    w = 1 if probe else smooth
    ep = _epochs(t)

    def curve(col: str) -> tuple[np.ndarray, np.ndarray] | None:
        if col not in t:
            return None
        y, e = t[col], ep
        ok = np.isfinite(y)
        y, e = y[ok], e[ok]
        if w > 1 and len(y) > w:
            y, e = np.convolve(y, np.ones(w) / w, "valid"), e[w - 1:]
        return e, y

    for r, cp in enumerate(cps):
        p = cp + ("probe_" if probe else "")
        name = estimator_name(t, cp)
        for j, h in enumerate(layers):
            ax = axes[r, j]
            for i, (pair, label) in enumerate(((f"X_{h}", f"I(X; {h})"), (f"{h}_Yhat", f"I({h}; Ŷ)"), (f"{h}_Y", f"I({h}; Y)"))):
                c = curve(f"{p}mi_{pair}")
                if c is not None:
                    ax.plot(*c, color=f"C{i}", lw=1.3, label=label)
            c = curve(f"{p}mi_X_Y")
            if c is not None:
                ax.plot(*c, color="k", ls="--", lw=1.1, label="I(X; Y) (control)")
            ax.set_title(f"{h}, estimator {name}" + (" (probe)" if probe else ""), fontsize=9)
            ax.set_xlabel("epoch")
            ax.set_ylabel("bits")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle(title or f"layer curves beside the control I(X; Y){'' if w == 1 else f', running mean over {w} epochs'}",
                 fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_test_stage(data: dict[str, Any] | str | Path, path: str | Path, title: str = "") -> Path:
    """Mean (and 10–90 % band) return and mean entropy of the test episodes at every stage."""
    if isinstance(data, (str, Path)):
        from reciperl.analysis.test_stage import load_test_stage

        data = load_test_stage(data)
    plt = _plt()
    steps = np.asarray(data["stage_global_step"])
    ret = np.asarray(data["returns"])
    ent = np.asarray(data["mean_entropy"])
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    axes[0].plot(steps, ret.mean(1), lw=1.2)
    axes[0].fill_between(steps, np.percentile(ret, 10, axis=1), np.percentile(ret, 90, axis=1), alpha=0.25)
    axes[0].set_title(f"test stage: return over {ret.shape[1]} Fibonacci-seed episodes")
    with np.errstate(invalid="ignore"):
        axes[1].plot(steps, np.nanmean(ent, 1), lw=1.2)
    axes[1].set_title("test stage: mean policy entropy (nats)")
    for ax in axes:
        ax.set_xlabel("environment steps before the stage")
        ax.grid(alpha=0.3)
    fig.suptitle(title or "test stage")
    fig.tight_layout()
    return _save(fig, path)


def plot_compare(tables: dict[str, Any], path: str | Path, pairs: Sequence[str] = ("X_h1", "X_h2", "h1_Yhat", "h1_Y", "h2_Y"),
                 smooth: int = 10, probe: bool = False, title: str = "", relative: bool = False) -> Path:
    """The same run measured several ways (``{label: table}``: estimators, z-scoring, seeds): one
    panel per pair, MI over epochs (running mean over ``smooth`` epochs), one line per table, each
    table's ceiling dotted. ``relative``: the change since the first (smoothed) value instead, so
    that estimators of different scales (binning's log2 N against KSG's ψ(N) − ψ(k+1)) share an
    axis and compression (down) or fitting (up) read the same way for all."""
    plt = _plt()
    ts = {name: _as_table(t) for name, t in tables.items()}
    prefix = "probe_" if probe else ""
    fig, axes = plt.subplots(1, len(pairs), figsize=(3.9 * len(pairs), 3.7), squeeze=False)
    for ax, pair in zip(axes[0], pairs):
        for i, (name, t) in enumerate(ts.items()):
            col = f"{prefix}mi_{pair}"
            if col not in t:
                continue
            y, e = t[col], _epochs(t)
            ok = np.isfinite(y)
            y, e = y[ok], e[ok]
            w = 1 if probe else smooth
            if w > 1 and len(y) > w:
                y, e = np.convolve(y, np.ones(w) / w, "valid"), e[w - 1:]
            if relative and len(y):
                y = y - y[0]
            (line,) = ax.plot(e, y, lw=1.6 - 0.25 * (i % 4), ls=("-", "--", "-.", ":")[i % 4], label=name, color=f"C{i}")
            if relative:
                continue
            ceil_col = f"{prefix}label_ceiling" if pair.endswith("_Y") and _first(t, "label_estimator", "") == "mixed" else f"{prefix}ceiling"
            c = _first(t, ceil_col)
            if math.isfinite(c) and (not pair.endswith("_Y") or _first(t, "label_estimator", "") != "mixed"):
                ax.axhline(c, ls=":", lw=0.8, color=line.get_color())
        a, b = pair.split("_")
        ax.set_title(f"I({a}; {'Ŷ' if b == 'Yhat' else b})" + (" on the probe" if probe else ""), fontsize=10)
        ax.set_xlabel("epoch")
        ax.set_ylabel("change since the first epoch [bits]" if relative else "bits")
        if relative:
            ax.axhline(0.0, color="0.5", lw=0.6)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title or "one run, several estimators", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: Any, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def make_figures(run_dir: str | Path, out_dir: str | Path | None = None, title: str = "") -> list[Path]:
    """All figures of a run directory (``infoplane.csv``, ``infoplane.json``, ``test_stage.npz``)."""
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / "figures"
    table = read_table(run_dir / "infoplane.csv")
    meta_path = run_dir / "infoplane.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    paths = [plot_losses(table, out / "losses.png", title=f"{title} loss components".strip()),
             plot_gradients_weights(table, out / "gradients_weights.png", title=f"{title} gradients and weights".strip()),
             plot_information_plane(table, out / "information_plane.png", meta, title=title)]
    for cp in compared_prefixes(table):
        paths.append(plot_information_plane(table, out / f"information_plane_{cp.rstrip('_')}.png", meta, title=title, compared=cp))
    if "probe_mi_X_h1" in table and np.isfinite(table["probe_mi_X_h1"]).any():
        paths.append(plot_information_plane(table, out / "information_plane_probe.png", meta, probe=True,
                                            title=f"{title} Information Plane on the probe set".strip()))
    if "mi_X_h1" in table:
        paths.append(plot_control(table, out / "control.png", title=f"{title}: layer curves beside the control I(X; Y)".strip(": ")))
    if (run_dir / "test_stage.npz").exists():
        paths.append(plot_test_stage(run_dir / "test_stage.npz", out / "test_stage.png", title=f"{title} test stage".strip()))
    return paths


__all__ = ["PANELS", "compared_prefixes", "estimator_name", "make_figures", "plot_compare", "plot_control", "plot_gradients_weights", "plot_information_plane", "plot_losses",
           "plot_test_stage", "read_table"]
