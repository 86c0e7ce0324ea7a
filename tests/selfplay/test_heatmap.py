"""Win-rate and variance heatmaps, rating curves and outcome breakdowns: files, plotted values, errors."""

import math

import numpy as np
import pytest

from reciperl.selfplay import MatchResults, outcome_breakdown, rating_curve, variance_heatmap, win_rate_heatmap
from reciperl.selfplay.ratings import elo


def _res(wins_row, wins_col, draws=None, rows=("a@1", "a@2"), cols=("d@1", "d@2", "d@3")):
    wr = np.asarray(wins_row)
    return MatchResults(rows, cols, wr, np.asarray(wins_col), np.zeros_like(wr) if draws is None else np.asarray(draws))


def _png(path):
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n"


def test_win_rate_heatmap_plots_the_hand_computed_rates(tmp_path):
    r = _res([[3, 0, 1], [2, 5, 0]], [[1, 2, 0], [2, 0, 0]], [[1, 0, 0], [0, 0, 0]])
    out = tmp_path / "wr.png"
    got = win_rate_heatmap(r, out, title="attackers vs defenders")
    assert _png(out)
    # A–B games won by A: 3 of 5, 0 of 2, 1 of 1 / 2 of 4, 5 of 5, no games
    expect = np.array([[3 / 5, 0.0, 1.0], [0.5, 1.0, np.nan]])
    assert got.shape == (2, 3) and np.allclose(got, expect, equal_nan=True)
    half = win_rate_heatmap(r, tmp_path / "half.png", draws_as_half=True, annotate_counts=False)
    assert half[0, 0] == pytest.approx(3.5 / 5)


def test_win_rate_heatmap_of_a_large_population_skips_the_annotations(tmp_path):
    rng = np.random.default_rng(0)
    w = rng.integers(0, 6, (40, 40))
    r = MatchResults(tuple(f"a{i}" for i in range(40)), tuple(f"d{j}" for j in range(40)), w, 5 - w, np.zeros_like(w))
    got = win_rate_heatmap(r, tmp_path / "big.png", vmin=0.25, vmax=0.45)
    assert np.allclose(got, w / 5) and _png(tmp_path / "big.png")


def test_variance_heatmap_across_seeds(tmp_path):
    runs = [_res([[1, 2, 0], [4, 0, 1]], [[3, 2, 4], [0, 4, 3]]),
            _res([[3, 2, 0], [2, 0, 0]], [[1, 2, 4], [2, 4, 0]]),
            _res([[2, 2, 0], [0, 4, 0]], [[2, 2, 4], [4, 0, 0]])]
    got = variance_heatmap(runs, tmp_path / "var.png")
    assert _png(tmp_path / "var.png")
    rates = np.array([[[0.25, 0.5, 0.0], [1.0, 0.0, 0.25]],
                      [[0.75, 0.5, 0.0], [0.5, 0.0, np.nan]],
                      [[0.5, 0.5, 0.0], [0.0, 1.0, np.nan]]])
    expect = np.array([[0.0625, 0.0, 0.0], [0.25, 1 / 3, np.nan]])  # sample variances (ddof 1) by hand
    assert np.allclose(np.var(rates[:, :, :2], axis=0, ddof=1), expect[:, :2])
    # [1, 2]: only one run played that pair -> blank
    assert np.allclose(got, expect, equal_nan=True)
    assert got[0, 0] == pytest.approx(0.0625)  # var(0.25, 0.75, 0.5)
    std = variance_heatmap(runs, tmp_path / "std.png", statistic="std", annotate=True)
    assert np.allclose(std, np.sqrt(expect), equal_nan=True)


def test_rating_curve_and_outcome_breakdown(tmp_path):
    r = _res([[3, 1, 2], [4, 4, 3]], [[2, 4, 3], [1, 1, 2]])
    e = elo(r, permutations=20)
    steps = [1e7, 2e7]
    series = {"attackers": e.side("row"), "defenders (first two)": (e.side("col")[0][:2], e.side("col")[1][:2])}
    got = rating_curve(steps, series, tmp_path / "elo.png", title="Elo")
    assert _png(tmp_path / "elo.png") and np.allclose(got, [e.rating[:2], e.rating[2:4]])
    counts = {"IPPO": {"interception": 30, "target_reached": 60, "crash": 10},
              "S-IPPO": {"interception": 45, "target_reached": 50}}
    h = outcome_breakdown(counts, tmp_path / "outcomes.png")
    assert _png(tmp_path / "outcomes.png")
    assert np.allclose(h, [[0.3, 0.6, 0.1], [45 / 95, 50 / 95, 0.0]])
    raw = outcome_breakdown(counts, tmp_path / "raw.png", normalize=False)
    assert np.array_equal(raw, [[30, 60, 10], [45, 50, 0]])


def test_bad_input_is_one_clear_line(tmp_path):
    r = _res([[1, 0, 0], [0, 1, 0]], [[0, 1, 0], [0, 0, 1]])
    other = _res([[1, 0, 0], [0, 1, 0]], [[0, 1, 0], [0, 0, 1]], rows=("x", "y"))
    cases = [
        (lambda: win_rate_heatmap({"wins": 1}, tmp_path / "x.png"), "needs a MatchResults"),
        (lambda: variance_heatmap([r], tmp_path / "x.png"), "at least 2 runs"),
        (lambda: variance_heatmap([r, other], tmp_path / "x.png"), "same row_names and col_names"),
        (lambda: variance_heatmap([r, r], tmp_path / "x.png", statistic="mad"), "'var' or 'std'"),
        (lambda: rating_curve([], {"a": ([], [])}, tmp_path / "x.png"), "non-empty"),
        (lambda: rating_curve([1, 2], {}, tmp_path / "x.png"), "is empty"),
        (lambda: rating_curve([1, 2], {"a": ([1500, 1510, 1520], [1, 1, 1])}, tmp_path / "x.png"), "must match steps"),
        (lambda: rating_curve([1, 2], {"a": [1500, 1510]}, tmp_path / "x.png"), "a \\(mean, std\\) pair"),
        (lambda: outcome_breakdown({}, tmp_path / "x.png"), "is empty"),
        (lambda: outcome_breakdown({"m": {"win": 0}}, tmp_path / "x.png"), "no games"),
        (lambda: outcome_breakdown({"m": {"win": -1}}, tmp_path / "x.png"), ">= 0"),
        (lambda: outcome_breakdown({"m": {"win": 1}}, tmp_path / "x.png", outcomes=["loss"]), "not in the given outcomes"),
        (lambda: MatchResults(("a",), ("b", "c"), [[1]], [[0]], [[0]]), "give one count per"),
    ]
    for fn, msg in cases:
        with pytest.raises(ValueError, match=msg) as info:
            fn()
        assert "\n" not in str(info.value), str(info.value)
    assert not (tmp_path / "x.png").exists()
    assert math.isnan(r.win_rate()[0, 2])
