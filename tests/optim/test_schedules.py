import math

import pytest
import torch

from reciperl.optim import KLAdaptiveLR, annealed_std, get_lr, linear_schedule, set_lr


def test_linear_schedule_values():
    assert linear_schedule(3e-4, 0.0, 0.0) == pytest.approx(3e-4)
    assert linear_schedule(3e-4, 0.0, 0.5) == pytest.approx(1.5e-4)
    assert linear_schedule(3e-4, 0.0, 1.0) == 0.0
    assert linear_schedule(1.0, 3.0, 0.25) == pytest.approx(1.5)
    # Clamped outside [0, 1].
    assert linear_schedule(1.0, 0.0, 1.2) == 0.0
    assert linear_schedule(1.0, 0.0, -0.1) == 1.0
    with pytest.raises(ValueError):
        linear_schedule(1.0, 0.0, math.nan)


def test_annealed_std_matches_sipga():
    assert annealed_std(0.0) == pytest.approx(0.5)
    assert annealed_std(1.0) == pytest.approx(0.2)
    for epoch, epochs in [(0, 10), (3, 10), (7, 10), (10, 10)]:
        assert annealed_std(epoch / epochs) == pytest.approx(0.3 * (1 - epoch / epochs) + 0.2)
    assert annealed_std(0.5, start=1.0, end=0.0) == pytest.approx(0.5)


def test_rsl_rl_variant():
    s = KLAdaptiveLR.rsl_rl(0.01)
    assert (s.lr_min, s.lr_max, s.scope, s.estimator) == (1e-5, 1e-2, "minibatch", "analytic")
    assert s.step(0.03, 1e-3) == pytest.approx(1e-3 / 1.5)  # down
    assert s.step(0.004, 1e-3) == pytest.approx(1.5e-3)  # up
    assert s.step(0.01, 1e-3) == 1e-3  # in band: unchanged
    assert s.step(0.02, 1e-3) == 1e-3  # exactly 2·target: unchanged (strict)
    assert s.step(0.005, 1e-3) == 1e-3  # exactly target/2: unchanged (strict)
    assert s.step(0.0, 1e-3) == 1e-3  # rsl_rl needs kl > 0 to increase
    assert s.step(0.03, 1.2e-5) == 1e-5  # floor
    assert s.step(0.001, 8e-3) == 1e-2  # cap
    assert s.step(math.nan, 1e-3) == 1e-3


def test_skrl_variant():
    s = KLAdaptiveLR.skrl(0.008)
    assert (s.lr_min, s.lr_max, s.scope, s.estimator) == (1e-6, 1e-2, "epoch", "k3")
    assert s.step(0.017, 1e-3) == pytest.approx(1e-3 / 1.5)
    assert s.step(0.003, 1e-3) == pytest.approx(1.5e-3)
    assert s.step(0.0, 1e-3) == pytest.approx(1.5e-3)  # skrl raises on zero KL too
    assert s.step(0.008, 1e-3) == 1e-3
    assert s.step(1.0, 1.2e-6) == 1e-6
    assert s.step(0.0, 9e-3) == 1e-2


def test_repeated_steps_stay_in_bounds_and_custom_bounds():
    s = KLAdaptiveLR("rsl_rl", 0.01, 1e-4, 1e-3, factor=2.0)
    lr = 5e-4
    for _ in range(20):
        lr = s.step(1.0, lr)
    assert lr == 1e-4
    for _ in range(20):
        lr = s.step(1e-4, lr)
    assert lr == 1e-3


def test_kl_adaptive_validation():
    with pytest.raises(ValueError, match="variant"):
        KLAdaptiveLR("sb3", 0.01)
    with pytest.raises(ValueError, match="target_kl"):
        KLAdaptiveLR.rsl_rl(0.0)
    with pytest.raises(ValueError, match="lr_min"):
        KLAdaptiveLR("skrl", 0.01, 1e-2, 1e-3)
    with pytest.raises(ValueError, match="factor"):
        KLAdaptiveLR("skrl", 0.01, factor=1.0)


def test_set_get_lr():
    p = torch.nn.Parameter(torch.zeros(2))
    q = torch.nn.Parameter(torch.zeros(2))
    opt = torch.optim.Adam([{"params": [p]}, {"params": [q], "lr": 1.0}], lr=1e-3)
    set_lr(opt, 2e-4)
    assert [g["lr"] for g in opt.param_groups] == [2e-4, 2e-4]
    assert get_lr(opt) == 2e-4
