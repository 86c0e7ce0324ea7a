"""V-trace (Espeholt et al. 2018, eq. 1): hand-computed off-policy values and reductions."""

from __future__ import annotations

import math

import pytest
import torch

from reciperl.estimators import gae, vtrace
from reciperl_test_data import estimator_trajectory as trajectory

F64 = torch.float64


def test_vtrace_hand_computed_off_policy() -> None:
    d = trajectory()
    # env 0 ratios [0.5, 2, 0.5, 1, 2] -> clipped (rho_bar = c_bar = 1) [0.5, 1, 0.5, 1, 1]; env 1 on-policy
    rhos = torch.tensor([[0.5, 1.], [2., 1.], [0.5, 1.], [1., 1.], [2., 1.]], dtype=F64)
    pg, vs = vtrace(**d, log_rhos=rhos.log(), gamma=0.5)
    # env 0: TD errors [1,-2,4,3,2] (see test_gae) -> rho-weighted dV = [0.5, -2, 2, 3, 2]
    #   acc = vs - v, acc_t = dV_t + 0.5*c_t*(1-done_t)*acc_{t+1}:
    #   acc4 = 2 ; acc3 = 3 (truncated) ; acc2 = 2+0.5*0.5*3 = 2.75 ; acc1 = -2 (terminal)
    #   acc0 = 0.5+0.5*0.5*(-2) = 0  -> vs = acc + v = [2, 2, 4.75, 9, 6]
    # env 1 (rho=1): vs = GAE(1) returns = [1, 2, 2, 3.5, 3]
    expected_vs = torch.tensor([[2., 1.], [2., 2.], [4.75, 2.], [9., 3.5], [6., 3.]], dtype=F64)
    assert torch.allclose(vs, expected_vs, rtol=0, atol=1e-12)
    # pg_t = rho_t*(r_t + 0.5*(1-term_t)*vs'_{t+1} - v_t):
    #   t0: 0.5*(1+0.5*vs1(=2)-2) = 0 ; t1: 1*(2-4) = -2 (terminal)
    #   t2: 0.5*(3+0.5*vs3(=9)-2) = 2.75 ; t3: 1*(4+0.5*10-6) = 3 (truncated: V(final obs))
    #   t4: 1*(5+0.5*2-4) = 2 (cut: V(obs_T))
    # env 1: GAE(1) advantages [-1, 0, -2, 1.5, 1]
    expected_pg = torch.tensor([[0., -1.], [-2., 0.], [2.75, -2.], [3., 1.5], [2., 1.]], dtype=F64)
    assert torch.allclose(pg, expected_pg, rtol=0, atol=1e-12)


def test_vtrace_rho_bar_and_c_bar_separately() -> None:
    # T=2, N=2, no boundaries, gamma=1, rho=2 everywhere, values 0, next_values 0, rewards 1.
    rewards = torch.ones(2, 2, dtype=F64)
    zeros = torch.zeros(2, 2, dtype=F64)
    flags = torch.zeros(2, 2, dtype=torch.bool)
    log_rhos = torch.full((2, 2), math.log(2.0), dtype=F64)
    pg, vs = vtrace(rewards, zeros, zeros, flags, flags, log_rhos, gamma=1.0, rho_bar=1.5, c_bar=0.5)
    # rho = min(2, 1.5) = 1.5, c = min(2, 0.5) = 0.5 ; dV = 1.5*(1+0-0) = 1.5
    # acc1 = 1.5 ; acc0 = 1.5 + 1*0.5*1.5 = 2.25 -> vs = [2.25, 1.5]
    assert torch.allclose(vs, torch.tensor([[2.25] * 2, [1.5] * 2], dtype=F64), atol=1e-12)
    # pg0 = 1.5*(1 + vs1 - 0) = 1.5*2.5 = 3.75 ; pg1 = 1.5*(1 + V(obs_T)=0) = 1.5
    assert torch.allclose(pg, torch.tensor([[3.75] * 2, [1.5] * 2], dtype=F64), atol=1e-12)
    # trace lambda multiplies c: lam=0.5 -> c = 0.25 ; acc0 = 1.5 + 0.25*1.5 = 1.875
    _, vs = vtrace(rewards, zeros, zeros, flags, flags, log_rhos, gamma=1.0, rho_bar=1.5, c_bar=0.5,
                   lam=0.5)
    assert torch.allclose(vs[0], torch.full((2,), 1.875, dtype=F64), atol=1e-12)


def test_vtrace_on_policy_equals_gae_lambda_one() -> None:
    d = trajectory()
    pg, vs = vtrace(**d, log_rhos=torch.zeros(5, 2, dtype=F64), gamma=0.9)
    adv, ret = gae(**d, gamma=0.9, lam=1.0)
    assert torch.allclose(pg, adv, atol=1e-12) and torch.allclose(vs, ret, atol=1e-12)


def test_vtrace_on_policy_trace_lambda() -> None:
    """With trace λ < 1 on-policy: vs = GAE(λ) returns, pg_t = δ_t + γ(1-done_t)·(vs_{t+1} - v_{t+1})."""
    d = trajectory()
    pg, vs = vtrace(**d, log_rhos=torch.zeros(5, 2, dtype=F64), gamma=0.5, lam=0.5)
    adv, ret = gae(**d, gamma=0.5, lam=0.5)
    assert torch.allclose(vs, ret, atol=1e-12)
    # env 0 GAE(0.5) advantages [0.5, -2, 4.75, 3, 2], deltas [1, -2, 4, 3, 2]:
    #   pg0 = 1 + 0.5*A1(-2) = 0 ; pg1 = -2 (term) ; pg2 = 4 + 0.5*A3(3) = 5.5 ; pg3 = 3 ; pg4 = 2
    assert torch.allclose(pg[:, 0], torch.tensor([0., -2., 5.5, 3., 2.], dtype=F64), atol=1e-12)


def test_vtrace_log_rhos_shape_checked() -> None:
    d = trajectory()
    with pytest.raises(ValueError, match="log_rhos"):
        vtrace(**d, log_rhos=torch.zeros(5, dtype=F64), gamma=0.9)
