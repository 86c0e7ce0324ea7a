import pytest
"""`reciperl sweep analyze` end to end on a tiny real sweep: Exp. A, B, C and curves."""

import yaml

from reciperl.cli import main
from reciperl.experiments import sweep

STUDY = {
    "name": "study",
    "base": "iwpg",
    "envs": ["CartPole-v1"],
    "seeds": 2,
    "steps": 512,
    "eval_episodes": 2,
    "grid": {"lr.lr": [1.0e-3, 3.0e-3]},
    "toggles": ["code_level.obs_norm", {"key": "code_level.adv_norm", "on": "batch", "off": "none"}],
    "toggle_seed": 3,
    "overrides": {"rollout": {"num_envs": 2, "steps_per_env": 64}, "update.epochs": 2, "value.epochs": 1},
}


@pytest.mark.slow
def test_analyze_exp_a_b_c_and_curves(tmp_path, capsys):
    f = tmp_path / "study.yaml"
    f.write_text(yaml.safe_dump(STUDY, sort_keys=False))
    root = tmp_path / "sweeps"
    assert sweep.run(f, workers=2, root=root)["done"] == 4
    out = tmp_path / "out"
    common = ["--sweeps-dir", str(root), "--out", str(out)]
    assert main(["sweep", "analyze", str(f), "--exp", "a", "--random-episodes", "5"] + common) == 0
    text = capsys.readouterr().out
    assert "| CartPole-v1 | code_level.obs_norm |" in text and "impact %" in text
    assert (out / "exp_a_impact.csv").exists() and (out / "exp_a_impact.png").stat().st_size > 0
    assert (root / "random_scores.json").exists()
    assert main(["sweep", "analyze", str(f), "--exp", "b", "--row", "objective.kind", "--col", "advantage.kind",
                 "--cell", "lr.lr"] + common) == 0
    assert "| iwpg |" in capsys.readouterr().out
    assert main(["sweep", "analyze", str(f), "--exp", "c", "--group", "lr.lr"] + common) == 0
    assert "mean rank" in capsys.readouterr().out and (out / "exp_c_cdf_lr.lr.png").exists()
    assert main(["sweep", "analyze", str(f), "--exp", "curves", "--group", "lr.lr"] + common) == 0
    assert (out / "curves_lr.lr.png").exists()
    # Exp. B without its keys is one clear error line
    assert main(["sweep", "analyze", str(f), "--exp", "b"] + common) == 2
    assert "needs --row KEY and --col KEY" in capsys.readouterr().err


def test_analyze_before_running_is_a_clear_error(tmp_path, capsys):
    f = tmp_path / "study.yaml"
    f.write_text(yaml.safe_dump(STUDY, sort_keys=False))
    assert main(["sweep", "analyze", str(f), "--exp", "a", "--sweeps-dir", str(tmp_path / "none")]) == 2
    assert "has no results yet" in capsys.readouterr().err


def test_random_score_command(tmp_path, capsys):
    assert main(["random-score", "CartPole-v1", "--episodes", "5", "--cache", str(tmp_path / "r.json")]) == 0
    assert '"mean_return"' in capsys.readouterr().out
