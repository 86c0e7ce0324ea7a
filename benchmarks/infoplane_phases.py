"""Which phase order the Information Plane of a run shows, against the control I(X;Y).

    python benchmarks/infoplane_phases.py runs/paired_s0 runs/paired_s1 runs/paired_s2

For every run directory (``reciperl infoplane``), every estimator setting in its ``infoplane.csv``
(the primary and each ``--compare``), every layer and every panel of "Analysis of the Information
Plane for Deep Reinforcement Learning Using Proximal Policy Optimization" (I(X;h)–I(h;Ŷ),
I(X;h)–I(h;Y), I(X;h1)–I(h1;h2)), the change of each axis over two spans of epochs:

* span 1: updates 1–3 (epochs 0–29) → epoch ≈ 200 (epochs 190–209);
* span 2: epoch ≈ 200 → the last 20 epochs.

A change counts only when it exceeds both |ΔI(X;Y)| over the same span (the control: I(X;Y) depends
on no weight, only on which states the minibatches hold) and the width of the pair's shuffle-test
null interval (mean over the run of its 5–95 % width). *Compression*: I(X;h) falls; *expansion*: it
rises; *fitting*: I(h;Ŷ) or I(h;Y) rises (for the h1–h2 panel: I(h1;h2) up or down). Prints one
markdown table per estimator setting, a row per (panel, seed), and the paper's reading beside it.

``--probe`` reads the fixed probe set's columns (``probe_mi_*``, measured once per update) instead of
the minibatches'. The probe has no shuffle null of its own: its thresholds take the same pair's
minibatch null width (N = 64, wider than the probe's N = 512 would give: conservative), and its
control is the probe's own I(X;Y).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

#: the paper's reading of each panel (section V), span 1 → span 2
PAPER = {
    ("h1", "Yhat"): "no compression → expansion",
    ("h2", "Yhat"): "fitting + compression → fitting",
    ("h1", "h2"): "compression (both fall) → expansion (both rise)",
    ("h1", "Y"): "no compression → expansion + fitting",
    ("h2", "Y"): "compression → fitting (compression kept)",
}
START, MID, END = (0, 30), (190, 210), 20


def _window(col: np.ndarray, epochs: np.ndarray, lo: int, hi: int) -> float:
    sel = (epochs >= lo) & (epochs < hi) & np.isfinite(col)
    return float(col[sel].mean()) if sel.any() else float("nan")


def _null_width(t: dict[str, np.ndarray], cp: str, pair: str) -> float:
    lo, hi = t.get(f"{cp}null_lo_{pair}"), t.get(f"{cp}null_hi_{pair}")
    if lo is None or hi is None:
        return 0.0
    w = hi - lo
    return float(np.nanmean(w)) if np.isfinite(w).any() else 0.0


def spans(t: dict[str, np.ndarray], cp: str, pair: str, src: str = "") -> tuple[float, float]:
    """ΔI over span 1 and span 2 of one pair's column (bits); ``src="probe_"``: the probe set's."""
    col = t[f"{cp}{src}mi_{pair}"]
    ep = t["global_epoch"]
    last = int(np.nanmax(ep)) + 1
    a, b, c = _window(col, ep, *START), _window(col, ep, *MID), _window(col, ep, last - END, last)
    return b - a, c - b


def classify(t: dict[str, np.ndarray], cp: str, layer: str, other: str, src: str = "") -> dict[str, object]:
    """The moves of one panel: x = I(X; layer) (I(X; h1) for the h1–h2 panel), y = I(layer; other)."""
    x_pair, y_pair = f"X_{layer}", f"{layer}_{other}"
    control = spans(t, cp, "X_Y", src) if f"{cp}{src}mi_X_Y" in t else (0.0, 0.0)
    dx, dy = spans(t, cp, x_pair, src), spans(t, cp, y_pair, src)
    wx, wy = _null_width(t, cp, x_pair), _null_width(t, cp, y_pair)
    words = []
    for s in range(2):
        thr_x, thr_y = max(abs(control[s]), wx), max(abs(control[s]), wy)
        w = []
        if dx[s] < -thr_x:
            w.append("compression")
        elif dx[s] > thr_x:
            w.append("expansion")
        if other == "h2":
            if abs(dy[s]) > thr_y:
                w.append(f"I(h1;h2) {'up' if dy[s] > 0 else 'down'}")
        elif dy[s] > thr_y:
            w.append("fitting")
        elif dy[s] < -thr_y:
            w.append("un-fitting")
        words.append(" + ".join(w) if w else "none")
    return {"dx": dx, "dy": dy, "control": control, "null": (wx, wy), "order": " → ".join(words)}


def main(argv: list[str] | None = None) -> int:
    from reciperl.analysis.figures import compared_prefixes, estimator_name, read_table

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run directories of reciperl infoplane")
    p.add_argument("--probe", action="store_true", help="the fixed probe set's columns instead of the minibatches'")
    a = p.parse_args(argv)
    src = "probe_" if a.probe else ""
    tables = {Path(r).name: read_table(Path(r) / "infoplane.csv") for r in a.runs}
    first = next(iter(tables.values()))
    for cp in [""] + compared_prefixes(first):
        print(f"\n### estimator `{estimator_name(first, cp)}`{', probe set' if a.probe else ', minibatches'}\n")
        print("| panel | run | ΔI(X;h) span 1 / 2 | Δy span 1 / 2 | ΔI(X;Y) span 1 / 2 | null width x / y | "
              "order (span 1 → span 2) | the paper |")
        print("|---|---|---|---|---|---|---|---|")
        for (layer, other), paper in PAPER.items():
            for name, t in tables.items():
                if f"{cp}{src}mi_{layer}_{other}" not in t:
                    continue
                c = classify(t, cp, layer, other, src)
                ylab = {"Yhat": f"I({layer};Ŷ)", "Y": f"I({layer};Y)", "h2": "I(h1;h2)"}[other]
                print(f"| I(X;{layer})–{ylab} | {name} | {c['dx'][0]:+.3f} / {c['dx'][1]:+.3f} | "
                      f"{c['dy'][0]:+.3f} / {c['dy'][1]:+.3f} | {c['control'][0]:+.3f} / {c['control'][1]:+.3f} | "
                      f"{c['null'][0]:.3f} / {c['null'][1]:.3f} | {c['order']} | {paper} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
