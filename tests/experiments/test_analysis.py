"""Study analyses on hand-made records: impact scores, best cells, CDFs, ranks, curve bands."""

import math

import numpy as np
import pytest

from reciperl.experiments.analysis import (
    best_cells,
    best_cells_markdown,
    cached_random_score,
    cdf_figure,
    curve_bands,
    curve_bands_figure,
    impact_figure,
    impact_markdown,
    ingredient_impact,
    mean_ranks,
    plot_cdfs,
    plot_curve_bands,
    plot_impact,
    random_policy_score,
    score_cdfs,
    seed_bootstrap,
)


def rec(env, seed, score, **ov):
    return {"env": env, "seed": seed, "score": score, "overrides": {k.replace("__", "."): v for k, v in ov.items()}}


def test_impact_hand_computed():
    rs = [rec("E", 0, 300, code_level__obs_norm=True), rec("E", 1, 200, code_level__obs_norm=True),
          rec("E", 2, 100, code_level__obs_norm=False), rec("E", 3, 140, code_level__obs_norm=False)]
    (row,) = ingredient_impact(rs, ["code_level.obs_norm"], {"E": 20.0})
    # J+ = 250, J- = 120, J_random = 20: (250 - 120) / (120 - 20) = 130 %
    assert row["J_plus"] == 250 and row["J_minus"] == 120 and row["impact_percent"] == pytest.approx(130.0)
    assert row["n_plus"] == 2 and row["n_minus"] == 2


def test_impact_undefined_when_no_better_than_random():
    rs = [rec("E", 0, 50, a=True), rec("E", 1, 10, a=False)]
    (row,) = ingredient_impact(rs, ["a"], {"E": 20.0})
    assert math.isnan(row["impact_percent"])
    assert "n/a" in impact_markdown([row])


def test_best_cells_maximise_mean_minus_std():
    rs = []
    # cell lr=1: scores 100, 100 -> 100 - 0 = 100 ; cell lr=2: 180, 20 -> 100 - 80 = 20
    for s, v in enumerate((100, 100)):
        rs.append(rec("E", s, v, tr="ppo", est="gae", lr=1))
    for s, v in enumerate((180, 20)):
        rs.append(rec("E", s, v, tr="ppo", est="gae", lr=2))
    rs.append(rec("E", 0, 50, tr="trpo", est="gae", lr=1))
    cells = best_cells(rs, "tr", "est", ["lr"])
    ppo = [c for c in cells if c["row"] == "ppo"][0]
    assert ppo["cell"] == {"lr": 1} and ppo["mean"] == 100 and ppo["std"] == 0 and ppo["seeds"] == 2
    combined = best_cells(rs, ["tr", "est"], "est", ["lr"])
    assert {c["row"] for c in combined} == {"ppo/gae", "trpo/gae"}
    md = best_cells_markdown(cells)
    assert "| ppo | 100.0 ± 0.0 |" in md and "| trpo | 50.0 ± 0.0 |" in md


def test_cdfs_and_mean_ranks_with_ties():
    rs = [rec("E", 0, 10, opt="adam", lr=1), rec("E", 0, 5, opt="sgd", lr=1),
          rec("E", 1, 7, opt="adam", lr=1), rec("E", 1, 7, opt="sgd", lr=1)]
    cdfs = score_cdfs(rs, "opt")
    assert cdfs["adam"].tolist() == [7, 10] and cdfs["sgd"].tolist() == [5, 7]
    ranks = mean_ranks(rs, "opt", ["lr"])
    # seed 0: adam 1, sgd 2 ; seed 1: tie -> 1.5 each
    assert ranks == {"adam": 1.25, "sgd": 1.75}


def test_curve_bands_interpolate_on_a_common_grid():
    bands = curve_bands({"a": [(np.array([0, 10]), np.array([0, 10])), (np.array([0, 10]), np.array([10, 30]))]}, grid_points=3)
    x, m, s = bands["a"]
    assert x.tolist() == [0, 5, 10] and m.tolist() == [5, 12.5, 20] and s.tolist() == [5, 7.5, 10]


def test_the_impact_figure_plots_each_impact_and_annotates_the_undefined_ones():
    rs = [rec("E", 0, 300, x__a=True, x__b=True), rec("E", 1, 100, x__a=False, x__b=True), rec("E", 2, 200, x__a=True, x__b=True)]
    rows = ingredient_impact(rs, ["x.a", "x.b"], {"E": 0.0})
    # a: J+ = 250, J- = 100, random 0: +150 %; b is never off: undefined
    fig = impact_figure(rows, "t")
    (ax,) = fig.axes
    bars = [p for p in ax.patches]
    assert [round(b.get_width(), 6) for b in bars] == [150.0] and bars[0].get_y() + bars[0].get_height() / 2 == 0
    assert [t.get_text() for t in ax.get_yticklabels()] == ["a", "b"]
    notes = [t for t in ax.texts if t.get_text().startswith("n/a")]
    assert [n.get_text() for n in notes] == ["n/a (never off)"] and notes[0].xy == (0, 1)
    assert ax.get_title() == "E" and ax.get_xlabel() == "impact (%)" and fig._suptitle.get_text() == "t"
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_an_impact_no_better_than_random_is_annotated_not_a_zero_bar():
    rows = ingredient_impact([rec("E", 0, 50, a=True), rec("E", 1, 10, a=False)], ["a"], {"E": 20.0})
    fig = impact_figure(rows)
    (ax,) = fig.axes
    assert not ax.patches and [t.get_text() for t in ax.texts] == ["n/a (J− ≤ random)"]
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_cdf_and_band_figures_plot_the_values():
    import matplotlib.pyplot as plt

    fig = cdf_figure({"x": np.array([1.0, 2.0, 4.0])}, "t", {"x": 1.5})
    (line,) = fig.axes[0].get_lines()
    assert list(line.get_xdata()) == [1.0, 2.0, 4.0] and list(line.get_ydata()) == pytest.approx([1 / 3, 2 / 3, 1.0])
    assert fig.axes[0].get_legend().get_texts()[0].get_text() == "x (mean rank 1.50)"
    plt.close(fig)
    bands = curve_bands({"a": [(np.array([0, 2]), np.array([0, 2])), (np.array([0, 2]), np.array([2, 4]))]}, grid_points=3)
    fig = curve_bands_figure(bands, "t")
    (line,) = fig.axes[0].get_lines()
    assert list(line.get_xdata()) == [0, 1, 2] and list(line.get_ydata()) == [1, 2, 3]  # the mean of the two seeds
    assert fig.axes[0].get_ylabel() == "episodic return"
    plt.close(fig)


def test_plots_are_written(tmp_path):
    rows = ingredient_impact([rec("E", 0, 300, a=True), rec("E", 1, 100, a=False)], ["a"], {"E": 0.0})
    assert plot_impact(rows, tmp_path / "i.png").stat().st_size > 0
    assert plot_cdfs({"x": np.array([1.0, 2.0])}, tmp_path / "c.png", "t", {"x": 1.0}).stat().st_size > 0
    assert plot_curve_bands(curve_bands({"a": [(np.array([0, 1]), np.array([0, 1]))]}), tmp_path / "b.png", "t").stat().st_size > 0


def test_random_policy_score_cartpole_and_cache(tmp_path):
    s = random_policy_score("CartPole-v1", episodes=20, seed=0)
    assert 10 < s["mean_return"] < 40  # a uniform random policy survives ~22 steps on CartPole
    c = tmp_path / "random.json"
    a = cached_random_score("CartPole-v1", c, episodes=20)
    b = cached_random_score("CartPole-v1", c, episodes=20)
    assert a == b == s and c.exists()


def test_seed_bootstrap_by_hand():
    # two seeds 0 and 1: a resample's mean is 0, 0.5 or 1 (p = 1/4, 1/2, 1/4), so the 95 % interval is [0, 1]
    point, lo, hi = seed_bootstrap([0.0, 1.0], resamples=4000)
    assert (point, lo, hi) == (0.5, 0.0, 1.0)
    # a 60 % interval of the same: the 20th and 80th percentiles fall on the middle value
    assert seed_bootstrap([0.0, 1.0], resamples=4000, ci=0.4)[1:] == (0.5, 0.5)
    # a difference of two groups, each constant: no spread; NaNs dropped
    assert seed_bootstrap([3.0, 3.0, float("nan")], [1.0, 1.0]) == (2.0, 2.0, 2.0)
    # the same seed, the same interval; an empty group is NaN
    assert seed_bootstrap([1.0, 4.0, 2.0], [0.0, 1.0], seed=3) == seed_bootstrap([1.0, 4.0, 2.0], [0.0, 1.0], seed=3)
    assert all(math.isnan(v) for v in seed_bootstrap([1.0], []))


def test_seed_bootstrap_bad_input():
    with pytest.raises(ValueError, match="resamples"):
        seed_bootstrap([1.0], resamples=0)
    with pytest.raises(ValueError, match="ci"):
        seed_bootstrap([1.0], ci=95)
