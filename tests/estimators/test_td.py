"""One-step TD advantage: hand-computed values and the GAE(λ=0) equivalence."""

from __future__ import annotations

import torch

from reciperl.estimators import gae, plain_td

F64 = torch.float64


def test_plain_td_hand_computed() -> None:
    # T=4, N=2. env 0: terminated at t=1, rollout cut at t=3. env 1: truncated at t=2.
    rewards = torch.tensor([[1., 2.], [3., 0.], [0., 1.], [2., -1.]], dtype=F64)
    values = torch.tensor([[1., 4.], [2., 2.], [4., 6.], [2., 0.]], dtype=F64)
    next_values = torch.tensor([[2., 2.], [50., 6.], [2., 8.], [6., 4.]], dtype=F64)
    terminated = torch.tensor([[0, 0], [1, 0], [0, 0], [0, 0]], dtype=torch.bool)
    truncated = torch.tensor([[0, 0], [0, 0], [0, 1], [0, 0]], dtype=torch.bool)
    dones = terminated | truncated
    adv, ret = plain_td(rewards, values, next_values, terminated, dones, gamma=0.5)
    # delta = r + 0.5*(1-term)*nv - v
    # env 0: 1+1-1 = 1 ; 3+0-2 = 1 (terminal: the 50 is ignored) ; 0+1-4 = -3 ; 2+3-2 = 3 (cut)
    # env 1: 2+1-4 = -1 ; 0+3-2 = 1 ; 1+4-6 = -1 (truncated: bootstrap V(final obs)=8) ; -1+2-0 = 1
    expected = torch.tensor([[1., -1.], [1., 1.], [-3., -1.], [3., 1.]], dtype=F64)
    assert torch.equal(adv, expected)
    # returns = r + gamma*(1-term)*nv
    assert torch.equal(ret, expected + values)
    for lam_zero in (gae(rewards, values, next_values, terminated, dones, gamma=0.5, lam=0.0),):
        assert torch.equal(lam_zero[0], adv) and torch.equal(lam_zero[1], ret)
