"""Every numeric recipe key has a range, checked at load with the key, the value and a valid example named."""

from __future__ import annotations

import pytest
import torch

from reciperl.cli import main
from reciperl.recipe import Recipe, RecipeError, apply_overrides, preset
from reciperl.recipe.config import leaves
from reciperl.recipe.overrides import RANGE_BY_COMBINATION, RANGES, from_dict

# (key, bad value, words the message must hold): one entry per range check that did not exist before
BAD = [
    ("value.coef", -0.5, ">= 0"),
    ("value.clip_eps", 0.0, "> 0"),
    ("value.clip_eps", -0.2, "> 0"),
    ("value.huber_delta", 0.0, "> 0"),
    ("value.huber_delta", -1.0, "> 0"),
    ("lr.final", -1e-4, ">= 0"),
    ("lr.kl_target", 0.0, "> 0"),
    ("trust_region.damping", -0.1, ">= 0"),
    ("trust_region.threshold", 0.0, "> 0"),
    ("trust_region.cg_tol", -1e-10, ">= 0"),
    ("trust_region.max_backtracks", 0, ">= 1"),
    ("trust_region.accept_kl_ratio", 0.0, "> 0"),
    ("objective.kl_beta", 0.0, "> 0"),
    ("objective.kl_beta", -1.0, "> 0"),
    ("objective.kl_target", 0.0, "> 0"),
    ("objective.kl_beta_factor", 1.0, "> 1"),
    ("objective.kl_beta_factor", 0.5, "> 1"),
    ("code_level.obs_norm_clip", -1.0, ">= 0"),
    ("code_level.obs_norm_eps", 0.0, "> 0"),
    ("code_level.reward_clip", -10.0, ">= 0"),
    ("optimizer.eps", 0.0, "> 0"),
    ("optimizer.eps", -1e-8, "> 0"),
    ("optimizer.momentum", -0.9, "in [0, 1)"),
    ("optimizer.momentum", 1.0, "in [0, 1)"),
    ("optimizer.alpha", -0.1, "in [0, 1)"),
    ("optimizer.alpha", 1.0, "in [0, 1)"),
    ("network.hidden_gain", -1.0, ">= 0"),
    ("network.policy_head_gain", -0.01, ">= 0"),
    ("network.value_head_gain", -1.0, ">= 0"),
    ("train.eval_every", -1, ">= 0"),
    ("train.checkpoint_every", -5, ">= 0"),
]


@pytest.mark.parametrize("key, bad, words", BAD, ids=[f"{k}={v}" for k, v, _ in BAD])
def test_out_of_range_values_name_the_key_the_range_and_a_valid_value(key, bad, words):
    with pytest.raises(RecipeError) as e:
        apply_overrides(preset("ppo"), {key: bad})
    msg = str(e.value)
    assert f"{key} must be {words}" in msg
    assert "(got " in msg and f"e.g. {key}=" in msg


# values on the boundary of each new range are fine (0 = off where the doc says so)
GOOD = [("value.coef", 0.0), ("lr.final", 0.0), ("trust_region.damping", 0.0), ("trust_region.cg_tol", 0.0),
        ("trust_region.max_backtracks", 1), ("code_level.obs_norm_clip", 0.0), ("code_level.reward_clip", 0.0),
        ("optimizer.momentum", 0.0), ("optimizer.alpha", 0.0), ("network.policy_head_gain", 0.0),
        ("train.eval_every", 0), ("train.checkpoint_every", 0), ("objective.kl_beta_factor", 1.01)]


@pytest.mark.parametrize("key, value", GOOD, ids=[f"{k}={v}" for k, v in GOOD])
def test_boundary_values_are_accepted(key, value):
    r = apply_overrides(preset("ppo"), {key: value})
    assert dict((k, v) for k, (v, _) in leaves(r).items())[key] == value


def test_every_numeric_leaf_has_a_range():
    numeric = [k for k, (v, _) in leaves(Recipe()).items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    assert sorted(k for k in numeric if k not in RANGES and k not in RANGE_BY_COMBINATION) == []
    assert sorted(k for k in RANGES if k not in numeric) == []  # no stale entries


@pytest.mark.parametrize("key, value", [("lr.lr", "inf"), ("lr.lr", "nan"), ("value.coef", "inf"),
                                        ("noise.log_std_max", "inf"), ("trust_region.damping", "nan")])
def test_non_finite_values_are_refused(key, value):
    with pytest.raises(RecipeError, match=rf"{key} must be a finite number \(got {value}\)"):
        apply_overrides(preset("ppo"), [f"{key}={value}"])


def test_std_init_must_lie_inside_the_log_std_clamp():
    with pytest.raises(RecipeError, match=r"noise.std_init=10 lies outside the std clamp .*noise.log_std_max"):
        apply_overrides(preset("ppo"), {"noise.std_init": 10.0})  # exp(2) = 7.39
    with pytest.raises(RecipeError, match=r"noise.std_final=1e-05 lies outside"):
        apply_overrides(preset("ppo"), {"noise.std_mode": "annealed", "noise.log_std_min": -5.0, "noise.std_final": 1e-5})
    # std_final is unused (and unchecked against the clamp) unless the std is annealed
    apply_overrides(preset("ppo"), {"noise.log_std_min": -5.0, "noise.std_final": 1e-5})
    assert apply_overrides(preset("ppo"), {"noise.std_init": 10.0, "noise.log_std_max": 3.0}).noise.std_init == 10.0


def test_existing_combination_checks_still_hold():
    with pytest.raises(RecipeError, match="noise.log_std_min must be < noise.log_std_max"):
        apply_overrides(preset("ppo"), {"noise.log_std_min": 2.0})
    with pytest.raises(RecipeError, match="value.optimizer=separate"):
        apply_overrides(preset("ppo"), ["trust_region.kind=trpo", "objective.kind=iwpg"])


# ----------------------------------------------------------------------------------------- train.device
def test_cuda_without_cuda_names_train_device_and_cpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    for dev in ("cuda", "cuda:0"):
        with pytest.raises(RecipeError, match=r"train.device='cuda(:0)?' is not available.*train.device=cpu"):
            apply_overrides(preset("ppo"), [f"train.device={dev}"])


def test_cuda_index_beyond_the_visible_devices(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    with pytest.raises(RecipeError, match=r"train.device='cuda:3' is not available: 1 CUDA device.*cuda:0"):
        apply_overrides(preset("ppo"), ["train.device=cuda:3"])
    assert apply_overrides(preset("ppo"), ["train.device=cuda:0"]).train.device == "cuda:0"


def test_mps_without_mps(monkeypatch):
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)
    with pytest.raises(RecipeError, match=r"train.device='mps' is not available.*train.device=cpu"):
        apply_overrides(preset("ppo"), ["train.device=mps"])


@pytest.mark.parametrize("dev, words", [("gpu", "is not a torch device"), ("cuda:x", "is not a torch device"),
                                        ("", "is not a torch device"), ("meta", "cannot train a policy")])
def test_device_that_is_not_a_training_device(dev, words):
    with pytest.raises(RecipeError, match=rf"train.device='{dev}' {words}.*train.device=cpu"):
        apply_overrides(preset("ppo"), [f"train.device={dev}"])


def test_cpu_is_always_fine_and_the_availability_check_can_be_skipped(monkeypatch):
    assert apply_overrides(preset("ppo"), ["train.device=cpu:0"]).train.device == "cpu:0"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    # a reader that only rebuilds a policy elsewhere may accept a device this machine lacks
    assert from_dict({"train.device": "cuda"}, check_device_available=False).train.device == "cuda"
    with pytest.raises(RecipeError, match="is not a torch device"):
        from_dict({"train.device": "gpu"}, check_device_available=False)


# ----------------------------------------------------------------------------------------- the CLI
def test_cli_prints_one_error_line_naming_the_key(capsys):
    assert main(["recipe", "show", "ppo", "--set", "value.coef=-0.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: value.coef must be >= 0") and "\n" not in err and "Traceback" not in err
