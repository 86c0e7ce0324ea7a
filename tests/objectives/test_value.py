"""Value losses: MSE (with/without ½), PPO value clipping on both sides, Huber, dispatcher."""

from __future__ import annotations

import pytest
import torch

from reciperl.objectives import (
    VALUE_LOSSES,
    clipped_value_loss,
    huber_value_loss,
    mse_value_loss,
    value_loss,
)

F64 = torch.float64


def test_mse() -> None:
    v = torch.tensor([1.0, 2.0, 3.0], dtype=F64)
    R = torch.tensor([2.0, 2.0, 5.0], dtype=F64)
    # squared errors [1, 0, 4] -> mean 5/3 ; half -> 5/6
    assert mse_value_loss(v, R, half=False).item() == pytest.approx(5 / 3, abs=1e-14)
    assert mse_value_loss(v, R, half=True).item() == pytest.approx(5 / 6, abs=1e-14)


def test_clipped_value_both_sides_with_autograd() -> None:
    eps = 0.5
    v_old = torch.zeros(4, dtype=F64)
    v = torch.tensor([1.0, -1.0, 1.0, 0.25], dtype=F64, requires_grad=True)
    R = torch.tensor([2.0, -2.0, 0.0, 1.0], dtype=F64)
    loss = clipped_value_loss(v, v_old, R, eps, half=False)
    # v_clip = v_old + clip(v - v_old, +-0.5) = [0.5, -0.5, 0.5, 0.25]
    #   0: moved up towards R=2:   max((1-2)^2, (0.5-2)^2) = max(1, 2.25) = 2.25 (clipped term)
    #   1: moved down towards R=-2: max((-1+2)^2, (-0.5+2)^2) = 2.25 (clipped term)
    #   2: moved away from R=0:    max(1, 0.25) = 1 (unclipped term)
    #   3: inside:                 (0.25-1)^2 = 0.5625
    # mean = (2.25 + 2.25 + 1 + 0.5625)/4 = 1.515625
    assert loss.item() == 1.515625
    assert clipped_value_loss(v, v_old, R, eps, half=True).item() == 0.7578125
    loss.backward()
    # gradient 0 where the clipped term wins; 2(v-R)/n elsewhere: [0, 0, 2*1/4, 2*(-0.75)/4]
    assert torch.allclose(v.grad, torch.tensor([0.0, 0.0, 0.5, -0.375], dtype=F64), atol=1e-14)


def test_huber() -> None:
    v = torch.tensor([0.5, 2.0, -3.0], dtype=F64)
    R = torch.zeros(3, dtype=F64)
    # delta=1: 0.5*0.5^2 = 0.125 ; 1*(2-0.5) = 1.5 ; 1*(3-0.5) = 2.5 -> mean 4.125/3 = 1.375
    assert huber_value_loss(v, R, delta=1.0).item() == pytest.approx(1.375, abs=1e-14)


def test_dispatcher() -> None:
    v = torch.tensor([1.0, -1.0, 3.0], dtype=F64)
    v_old = torch.tensor([0.0, 0.0, 3.5], dtype=F64)
    R = torch.tensor([2.0, -2.0, 1.0], dtype=F64)
    assert VALUE_LOSSES == ("mse", "clipped", "huber")
    kw = dict(clip_eps=0.2, huber_delta=1.0, half=True)
    assert torch.equal(value_loss("mse", v, v_old, R, **kw), mse_value_loss(v, R, True))
    assert torch.equal(value_loss("clipped", v, v_old, R, **kw),
                       clipped_value_loss(v, v_old, R, 0.2, True))
    assert torch.equal(value_loss("huber", v, v_old, R, **kw), huber_value_loss(v, R, 1.0))
    with pytest.raises(ValueError, match="mse, clipped, huber"):
        value_loss("l1", v, v_old, R, **kw)
    with pytest.raises(ValueError, match="v_old"):
        value_loss("clipped", v, None, R, **kw)


def test_returns_are_detached_and_shapes_checked() -> None:
    v = torch.tensor([1.0, 2.0], requires_grad=True)
    R = torch.tensor([0.0, 0.0], requires_grad=True)
    mse_value_loss(v, R, half=False).backward()
    assert R.grad is None  # the target is a constant
    with pytest.raises(ValueError, match="shape"):
        mse_value_loss(torch.zeros(4, 1), torch.zeros(4), half=False)
