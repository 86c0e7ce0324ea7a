"""Monte-Carlo returns: hand-computed values, bootstrap flag, baseline flag."""

from __future__ import annotations

import torch

from reciperl.estimators import gae, monte_carlo
from reciperl_test_data import estimator_trajectory as trajectory

F64 = torch.float64


def test_mc_hand_computed_bootstrap() -> None:
    d = trajectory()
    adv, G = monte_carlo(**d, gamma=0.5, baseline=True, bootstrap=True)
    # env 0: G4 = 5+0.5*2 = 6 (cut: bootstrap V(obs_T)) ; G3 = 4+0.5*10 = 9 (truncation: V(final))
    #        G2 = 3+0.5*9 = 7.5 ; G1 = 2 (terminal) ; G0 = 1+0.5*2 = 2
    # env 1: G4 = 3 (terminal) ; G3 = 2+0.5*3 = 3.5 ; G2 = -1+0.5*6 = 2 (truncation)
    #        G1 = 1+0.5*2 = 2 ; G0 = 0+0.5*2 = 1
    expected = torch.tensor([[2., 1.], [2., 2.], [7.5, 2.], [9., 3.5], [6., 3.]], dtype=F64)
    assert torch.equal(G, expected)
    assert torch.equal(adv, expected - d["values"])


def test_mc_no_bootstrap_no_baseline() -> None:
    d = trajectory()
    adv, G = monte_carlo(**d, gamma=0.5, baseline=False, bootstrap=False)
    # only the rollout cut of env 0 changes: G4 = 5 (G_T = 0), and the truncation at t=3 shields
    # t<=3 from it; env 1 ends in a terminal, so nothing changes there.
    expected = torch.tensor([[2., 1.], [2., 2.], [7.5, 2.], [9., 3.5], [5., 3.]], dtype=F64)
    assert torch.equal(G, expected)
    assert torch.equal(adv, G)  # no baseline: the advantage is the return


def test_mc_no_bootstrap_propagates_through_episode() -> None:
    # T=3, N=2, no boundaries at all: the cut bootstrap V(obs_T)=8 propagates with gamma^k.
    rewards = torch.ones(3, 2, dtype=F64)
    values = torch.zeros(3, 2, dtype=F64)
    next_values = torch.full((3, 2), 8.0, dtype=F64)
    flags = torch.zeros(3, 2, dtype=torch.bool)
    _, G = monte_carlo(rewards, values, next_values, flags, flags, gamma=0.5, bootstrap=True)
    # G2 = 1+0.5*8 = 5 ; G1 = 1+0.5*5 = 3.5 ; G0 = 1+0.5*3.5 = 2.75
    assert torch.equal(G[:, 0], torch.tensor([2.75, 3.5, 5.], dtype=F64))
    _, G = monte_carlo(rewards, values, next_values, flags, flags, gamma=0.5, bootstrap=False)
    # G2 = 1 ; G1 = 1.5 ; G0 = 1.75
    assert torch.equal(G[:, 1], torch.tensor([1.75, 1.5, 1.], dtype=F64))


def test_mc_baseline_equals_gae_lambda_one() -> None:
    d = trajectory()
    m = monte_carlo(**d, gamma=0.5)
    g = gae(**d, gamma=0.5, lam=1.0)
    assert torch.allclose(m[0], g[0], atol=1e-12) and torch.allclose(m[1], g[1], atol=1e-12)
