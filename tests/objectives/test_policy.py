"""Policy losses: REINFORCE, IWPG, PPO-clip (both sides, with autograd), KL penalty, adaptive β."""

from __future__ import annotations

import math

import pytest
import torch

from reciperl.objectives import (
    POLICY_OBJECTIVES,
    AdaptiveKLBeta,
    clipped_surrogate_loss,
    iwpg_loss,
    kl_penalty_loss,
    vanilla_pg_loss,
)

F64 = torch.float64


def test_registry() -> None:
    assert POLICY_OBJECTIVES == ("vanilla", "iwpg", "clip", "kl_penalty")


def test_vanilla_pg_value_and_gradient() -> None:
    logp = torch.tensor([-1.0, -2.0], dtype=F64, requires_grad=True)
    adv = torch.tensor([1.0, 3.0], dtype=F64)
    loss = vanilla_pg_loss(logp, adv)
    # -mean([-1*1, -2*3]) = -(-7/2) = 3.5
    assert loss.item() == 3.5
    loss.backward()
    assert torch.equal(logp.grad, torch.tensor([-0.5, -1.5], dtype=F64))  # -A/n


def test_iwpg_value_and_gradient_matches_reinforce_at_old_policy() -> None:
    logp_old = torch.tensor([-1.0, -2.0], dtype=F64)
    adv = torch.tensor([1.0, 3.0], dtype=F64)
    # r = 2 on both: -mean([2*1, 2*3]) = -4
    logp = (logp_old + math.log(2.0)).requires_grad_(True)
    assert iwpg_loss(logp, logp_old, adv).item() == pytest.approx(-4.0, abs=1e-12)
    # at theta = theta_old the ratio is 1 and the gradient equals REINFORCE's (-A/n)
    logp = logp_old.clone().requires_grad_(True)
    loss = iwpg_loss(logp, logp_old, adv)
    assert loss.item() == -2.0  # -mean(A)
    loss.backward()
    assert torch.equal(logp.grad, torch.tensor([-0.5, -1.5], dtype=F64))


def test_clipped_surrogate_both_sides_with_autograd() -> None:
    eps = 0.2
    ratio = torch.tensor([1.5, 0.5, 0.5, 1.5, 1.0], dtype=F64)
    adv = torch.tensor([2.0, -2.0, 2.0, -2.0, 1.0], dtype=F64)
    logp_old = torch.zeros(5, dtype=F64)
    logp = ratio.log().requires_grad_(True)
    loss, clipfrac = clipped_surrogate_loss(logp, logp_old, adv, eps)
    # min(r*A, clip(r, 0.8, 1.2)*A):
    #   0: A>0, r=1.5 > 1.2 -> min(3.0, 2.4) = 2.4   (clipped)
    #   1: A<0, r=0.5 < 0.8 -> min(-1.0, -1.6) = -1.6 (clipped)
    #   2: A>0, r=0.5       -> min(1.0, 1.6) = 1.0   (unclipped: the pessimistic side)
    #   3: A<0, r=1.5       -> min(-3.0, -2.4) = -3.0 (unclipped)
    #   4: r=1              -> 1.0
    # sum = 2.4 - 1.6 + 1.0 - 3.0 + 1.0 = -0.2 ; loss = -(-0.2/5) = 0.04
    assert loss.item() == pytest.approx(0.04, abs=1e-12)
    # |r-1| > 0.2 for samples 0..3 -> 4/5
    assert clipfrac.item() == pytest.approx(0.8, abs=1e-12)
    assert not clipfrac.requires_grad
    loss.backward()
    # d loss / d logp_i = -(1/5) * r_i * A_i where unclipped, 0 where clipped
    expected_grad = torch.tensor([0.0, 0.0, -0.2 * 1.0, -0.2 * -3.0, -0.2 * 1.0], dtype=F64)
    assert torch.allclose(logp.grad, expected_grad, atol=1e-12)
    assert logp.grad[0] == 0 and logp.grad[1] == 0


def test_clipped_surrogate_inside_trust_region_equals_iwpg() -> None:
    logp_old = torch.tensor([-1.0, -0.5, -2.0], dtype=F64)
    logp = logp_old + torch.tensor([0.1, -0.1, 0.05], dtype=F64)  # ratios within [0.8, 1.2]
    adv = torch.tensor([1.0, -2.0, 0.5], dtype=F64)
    loss, clipfrac = clipped_surrogate_loss(logp, logp_old, adv, 0.2)
    assert torch.allclose(loss, iwpg_loss(logp, logp_old, adv), atol=1e-14)
    assert clipfrac.item() == 0.0


def test_kl_penalty_loss() -> None:
    logp_old = torch.tensor([-1.0, -2.0], dtype=F64)
    adv = torch.tensor([1.0, 3.0], dtype=F64)
    kl = torch.tensor(0.25, dtype=F64, requires_grad=True)
    loss = kl_penalty_loss(logp_old.clone(), logp_old, adv, kl, beta=2.0)
    # -mean(1*A) + 2*0.25 = -2 + 0.5 = -1.5
    assert loss.item() == -1.5
    loss.backward()
    assert kl.grad.item() == 2.0  # beta
    with pytest.raises(ValueError, match="scalar"):
        kl_penalty_loss(logp_old, logp_old, adv, torch.zeros(2), beta=1.0)


def test_adaptive_kl_beta_up_down_unchanged_and_state() -> None:
    ctl = AdaptiveKLBeta(beta=1.0, target=0.01, factor=2.0, tolerance=1.5)
    assert ctl.update(0.02) == 2.0      # 0.02 > 0.01*1.5 = 0.015 -> x2
    assert ctl.update(0.01) == 2.0      # within [0.00667, 0.015] -> unchanged
    assert ctl.update(0.015) == 2.0     # boundary is not "greater" -> unchanged
    assert ctl.update(0.005) == 1.0     # 0.005 < 0.01/1.5 = 0.00667 -> /2
    assert ctl.update(torch.tensor(0.001)) == 0.5  # tensors accepted, /2 again
    state = ctl.state_dict()
    assert state == {"beta": 0.5, "target": 0.01, "factor": 2.0, "tolerance": 1.5}
    assert all(type(v) is float for v in state.values())
    other = AdaptiveKLBeta()
    other.load_state_dict(state)
    assert other.state_dict() == state
    with pytest.raises(ValueError):
        AdaptiveKLBeta(factor=1.0)


def test_shape_mismatch_raises() -> None:
    with pytest.raises(ValueError, match="shape"):
        vanilla_pg_loss(torch.zeros(4), torch.zeros(4, 1))
