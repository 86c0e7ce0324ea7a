"""Plots: the per-term episode-metric panels of a run (reward-term breakdowns of the drone tasks)."""

import pytest

from reciperl.evaluate.plots import plot_episode_metrics
from reciperl.io.logging import MetricLogger


def _run(tmp_path, name, k):
    d = tmp_path / name
    d.mkdir()
    log = MetricLogger(d)
    for step in (100, 200, 300):
        log.log(step, {"charts/episodic_return": step * k, "reward_terms/distance": 0.1 * step * k,
                       "reward_terms/crash": -k, "episode/success": min(1.0, step * k / 300)})
    log.close()
    return d / "metrics.csv"


def test_one_panel_per_episode_metric_and_a_line_per_run(tmp_path):
    from PIL import Image

    out = plot_episode_metrics([_run(tmp_path, "a", 1.0), _run(tmp_path, "b", 2.0)], tmp_path / "terms.png", cols=2)
    w, h = Image.open(out).size
    assert (w, h) == (720, 520)  # 3 metrics on a 2 x 2 grid of 3.6 x 2.6 in panels at 100 dpi


def test_no_episode_metric_is_a_clear_error(tmp_path):
    d = tmp_path / "c"
    d.mkdir()
    log = MetricLogger(d)
    log.log(1, {"charts/episodic_return": 1.0})
    log.close()
    with pytest.raises(ValueError, match="reward_terms/"):
        plot_episode_metrics([d / "metrics.csv"], tmp_path / "x.png")


def test_the_curve_plots_the_logged_values_against_the_named_x_axis(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from reciperl.evaluate.plots import plot_curve
    from reciperl.io.logging import MetricLogger

    lg = MetricLogger(tmp_path, tensorboard=False)
    for step, ret in ((100, 10.0), (200, 20.0), (300, 35.0)):
        lg.log(step, {"charts/episodic_return": ret})
    lg.log(300, {"charts/episodic_return": 35.0, "eval/mean_return": 40.0, "eval/std_return": 2.0})
    lg.close()
    figs = []
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    plot_curve(tmp_path / "metrics.csv", tmp_path / "c.png", title="dagger", xlabel="expert labels")
    ax = figs[0].axes[0]
    assert ax.get_xlabel() == "expert labels" and ax.get_title() == "dagger"
    line = ax.get_lines()[0]
    assert list(line.get_xdata()) == [100, 200, 300, 300] and list(line.get_ydata()) == [10.0, 20.0, 35.0, 35.0]
