"""Figures of an Information Plane run: every panel drawn, missing pairs left out, PNGs written."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from reciperl.analysis.figures import (
    PANELS,
    make_figures,
    plot_information_plane,
    read_table,
)


def _rows(n: int = 30, label: bool = True) -> list[dict]:
    rng = np.random.default_rng(0)
    rows = []
    for e in range(n):
        r = {"iteration": e // 10, "epoch": e % 10, "global_epoch": e, "N": 64, "k": 3, "estimator": "mixed",
             "zscore": 1, "ceiling": 4.1765, "label_ceiling": 0.99, "probe_N": 512, "probe_ceiling": 7.19,
             "loss_policy": -0.01 * rng.random(), "loss_value": 10.0 / (e + 1), "entropy": 0.69 - 0.01 * e,
             "grad_norm": 1.0 + rng.random()}
        for a, b in {(p[0].split("_")[0], p[0].split("_")[1]) for p in PANELS} | {tuple(p[1].split("_")) for p in PANELS}:
            if b == "Y" and not label:
                continue
            r[f"mi_{a}_{b}"] = 2.0 + 0.02 * e + 0.1 * rng.random()
            r[f"null_lo_{a}_{b}"], r[f"null_hi_{a}_{b}"] = (-0.1, 0.15) if e % 10 == 0 else (math.nan, math.nan)
            r[f"probe_mi_{a}_{b}"] = 4.0 + 0.01 * e if e % 10 == 9 else math.nan
        for side in ("actor", "critic"):
            for layer in ("0", "1", "head"):
                r[f"grad_{side}.{layer}"] = 0.5 + rng.random()
                r[f"weight_{side}.{layer}"] = 0.3 + 0.001 * e
        rows.append(r)
    return rows


def _write(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()})


@pytest.mark.parametrize("probe", [False, True])
def test_information_plane_figure(tmp_path, probe):
    meta = {"pairs": [{"column": "mi_h1_Y", "estimator": "mixed (Ross)"}]}
    p = plot_information_plane(_rows(), tmp_path / "ip.png", meta, probe=probe)
    assert p.stat().st_size > 10_000 and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_all_figures_of_a_run_directory(tmp_path, monkeypatch):
    import reciperl.analysis.figures as F

    _write(tmp_path / "infoplane.csv", _rows())
    drawn = []
    monkeypatch.setattr(F, "plot_information_plane", lambda t, path, *a, **k: drawn.append(k.get("probe", False)) or path)
    steps = np.arange(4) * 2048
    np.savez(tmp_path / "test_stage.npz", seeds=np.array(["1", "2"]), stage_global_step=steps,
             returns=np.array([[10.0, 12.0], [50, 60], [200, 300], [500, 500]]), mean_entropy=np.full((4, 2), 0.6))
    paths = make_figures(tmp_path, title="test")
    names = sorted(p.name for p in paths)
    assert names == ["control.png", "gradients_weights.png", "information_plane.png", "information_plane_probe.png",
                     "losses.png", "test_stage.png"]
    assert drawn == [False, True]  # drawn by the test above; here only the choice of panels
    for p in paths:
        if p.name.startswith("information_plane"):
            continue
        assert p.stat().st_size > 10_000 and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    t = read_table(tmp_path / "infoplane.csv")
    assert t["mi_X_h1"].shape == (30,) and np.isnan(t["null_hi_X_h1"][1]) and t["estimator"][0] == "mixed"


def test_panels_without_labels_are_left_out(tmp_path):
    rows = _rows(n=5, label=False)
    import matplotlib.pyplot as plt

    saved = []
    real = plt.Figure.savefig
    plt.Figure.savefig = lambda self, *a, **k: saved.append(len(self.axes))  # count the panels, skip the PNG
    try:
        plot_information_plane(rows, tmp_path / "ip.png")
    finally:
        plt.Figure.savefig = real
    assert saved == [2 * 3 + 1]  # three panels without Y (and their zoom), and the colour bar
    with pytest.raises(ValueError, match="none of the Information Plane columns"):
        plot_information_plane([{"global_epoch": 0, "loss_policy": 0.0}], tmp_path / "none.png")


def test_compare_draws_one_line_per_table(tmp_path):
    from reciperl.analysis.figures import plot_compare

    rows = _rows(n=12)
    binned = [dict(r, estimator="binning", ceiling=6.0) for r in rows]
    out = plot_compare({"mixed": rows, "binning": binned}, tmp_path / "c.png", pairs=("X_h1", "h1_Y"), smooth=3)
    assert out.stat().st_size > 5_000


def test_control_beside_every_layer_and_the_estimator_named(tmp_path, monkeypatch):
    import reciperl.analysis.figures as F

    rows = _rows(n=12)
    for e, r in enumerate(rows):
        r["estimator_name"], r["mixed_z_estimator_name"] = "ksg", "mixed-z"
        r["mi_X_Y"] = 0.5 + 0.01 * e
        for col in [c for c in r if c.startswith("mi_")]:
            r[f"mixed_z_{col}"] = r[col] + 1.0
    saved = []
    monkeypatch.setattr(F, "_save", lambda fig, path: saved.append(fig) or path)
    F.plot_control(rows, tmp_path / "control.png", smooth=1)
    F.plot_information_plane(rows, tmp_path / "ip.png", compared="mixed_z_", zoom=False)
    import matplotlib.pyplot as plt

    control, ip = saved
    axes = control.axes
    assert [a.get_title() for a in axes] == ["h1, estimator ksg", "h2, estimator ksg", "h1, estimator mixed-z",
                                             "h2, estimator mixed-z"]
    for i, ax in enumerate(axes):  # I(X;Y) drawn in every layer's panel, from that estimator's columns
        lines = {ln.get_label(): ln.get_ydata() for ln in ax.get_lines()}
        assert set(lines) == {f"I(X; h{i % 2 + 1})", f"I(h{i % 2 + 1}; Ŷ)", f"I(h{i % 2 + 1}; Y)", "I(X; Y) (control)"}
        np.testing.assert_allclose(lines["I(X; Y) (control)"], [r["mi_X_Y"] + (1.0 if i >= 2 else 0.0) for r in rows])
    assert "estimator mixed-z" in ip._suptitle.get_text()
    assert F.compared_prefixes(rows) == ["mixed_z_"] and F.estimator_name(rows) == "ksg"
    plt.close(control)
    plt.close(ip)
