"""GAE (Schulman et al. 2016, eq. 16) against hand-computed values and its defining properties."""

from __future__ import annotations

import pytest
import torch

from reciperl.estimators import ESTIMATORS, estimate, gae, monte_carlo, plain_td, vtrace
from reciperl_test_data import estimator_trajectory as trajectory

F64 = torch.float64


def test_gae_hand_computed() -> None:
    d = trajectory()
    adv, ret = gae(**d, gamma=0.5, lam=0.5)
    # delta_t = r + 0.5*(1-term)*nv - v ; gamma*lam = 0.25
    # env 0: d0 = 1+0.5*4-2 = 1 ; d1 = 2-4 = -2 (term) ; d2 = 3+0.5*6-2 = 4 ; d3 = 4+0.5*10-6 = 3 ;
    #        d4 = 5+0.5*2-4 = 2
    #   A4 = 2 (cut, bootstrap already in d4) ; A3 = 3 (truncated: no carry) ; A2 = 4+0.25*3 = 4.75
    #   A1 = -2 (terminal) ; A0 = 1+0.25*(-2) = 0.5
    # env 1: d0 = 0+0.5*2-2 = -1 ; d1 = 1+0.5*4-2 = 1 ; d2 = -1+0.5*6-4 = -2 ; d3 = 2+0.5*2-2 = 1 ;
    #        d4 = 3-2 = 1 (term, 100 ignored)
    #   A4 = 1 ; A3 = 1+0.25*1 = 1.25 ; A2 = -2 (truncated) ; A1 = 1+0.25*(-2) = 0.5 ;
    #   A0 = -1+0.25*0.5 = -0.875
    expected = torch.tensor([[0.5, -0.875], [-2., 0.5], [4.75, -2.], [3., 1.25], [2., 1.]], dtype=F64)
    assert torch.equal(adv, expected)
    # returns = A + v
    expected_ret = torch.tensor([[2.5, 1.125], [2., 2.5], [6.75, 2.], [9., 3.25], [6., 3.]], dtype=F64)
    assert torch.equal(ret, expected_ret)


def test_gae_lambda_one_hand_computed() -> None:
    d = trajectory()
    adv, ret = gae(**d, gamma=0.5, lam=1.0)
    # gamma*lam = 0.5; env 0 deltas [1,-2,4,3,2]: A4=2, A3=3, A2=4+0.5*3=5.5, A1=-2, A0=1+0.5*(-2)=0
    # env 1 deltas [-1,1,-2,1,1]: A4=1, A3=1+0.5=1.5, A2=-2, A1=1+0.5*(-2)=0, A0=-1+0=-1
    expected = torch.tensor([[0., -1.], [-2., 0.], [5.5, -2.], [3., 1.5], [2., 1.]], dtype=F64)
    assert torch.equal(adv, expected)
    assert torch.equal(ret, expected + d["values"])


def test_plain_td_equals_gae_lambda_zero() -> None:
    d = trajectory()
    g_adv, g_ret = gae(**d, gamma=0.9, lam=0.0)
    t_adv, t_ret = plain_td(**d, gamma=0.9)
    assert torch.equal(g_adv, t_adv)
    assert torch.equal(g_ret, t_ret)


def test_mc_baseline_equals_gae_lambda_one() -> None:
    d = trajectory()
    g_adv, g_ret = gae(**d, gamma=0.5, lam=1.0)
    m_adv, m_ret = monte_carlo(**d, gamma=0.5, baseline=True, bootstrap=True)
    assert torch.allclose(g_adv, m_adv, rtol=0, atol=1e-12)
    assert torch.allclose(g_ret, m_ret, rtol=0, atol=1e-12)


def test_vtrace_on_policy_equals_gae_lambda_one() -> None:
    d = trajectory()
    g_adv, g_ret = gae(**d, gamma=0.5, lam=1.0)
    pg_adv, vs = vtrace(**d, log_rhos=torch.zeros(5, 2, dtype=F64), gamma=0.5)
    assert torch.allclose(pg_adv, g_adv, rtol=0, atol=1e-12)
    assert torch.allclose(vs, g_ret, rtol=0, atol=1e-12)


def _random_rollout(T: int, N: int, seed: int) -> dict[str, torch.Tensor]:
    """Random rollout whose next_values match values[t+1] inside episodes (the runner's contract)."""
    g = torch.Generator().manual_seed(seed)
    rewards = torch.randn(T, N, generator=g, dtype=F64)
    values = torch.randn(T, N, generator=g, dtype=F64)
    terminated = torch.rand(T, N, generator=g) < 0.15
    truncated = (torch.rand(T, N, generator=g) < 0.15) & ~terminated
    dones = terminated | truncated
    next_values = torch.cat([values[1:], torch.randn(1, N, generator=g, dtype=F64)])
    # at a boundary next_values is V(final obs), unrelated to the reset obs of the next row
    next_values = torch.where(dones, torch.randn(T, N, generator=g, dtype=F64), next_values)
    return dict(rewards=rewards, values=values, next_values=next_values, terminated=terminated,
                dones=dones)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_equivalences_on_random_rollouts(seed: int) -> None:
    d = _random_rollout(T=8, N=4, seed=seed)
    g0 = gae(**d, gamma=0.97, lam=0.0)
    g1 = gae(**d, gamma=0.97, lam=1.0)
    gl = gae(**d, gamma=0.97, lam=0.9)
    zeros = torch.zeros_like(d["rewards"])
    for got, want in ((plain_td(**d, gamma=0.97), g0),
                      (monte_carlo(**d, gamma=0.97), g1),
                      (vtrace(**d, log_rhos=zeros, gamma=0.97), g1)):
        assert torch.allclose(got[0], want[0], atol=1e-12)
        assert torch.allclose(got[1], want[1], atol=1e-12)
    # on-policy V-trace with trace lambda < 1: its value targets are the GAE(lambda) returns
    assert torch.allclose(vtrace(**d, log_rhos=zeros, gamma=0.97, lam=0.9)[1], gl[1], atol=1e-12)


def test_nothing_after_a_boundary_leaks_back() -> None:
    """Changing anything after the episode boundary at t=3 of env 0 leaves advantages t<=3 intact,
    and never touches the other environments (no cross-env mixing)."""
    d = _random_rollout(T=8, N=3, seed=5)
    d["terminated"][:, 0] = False
    d["dones"][:, 0] = False
    d["dones"][3, 0] = True  # truncation at t=3 (next_values[3, 0] = V(final obs) stays)
    log_rhos = 0.3 * torch.randn(8, 3, dtype=F64, generator=torch.Generator().manual_seed(9))
    e = {k: v.clone() for k, v in d.items()}
    e_log_rhos = log_rhos.clone()
    g = torch.Generator().manual_seed(11)
    for k in ("rewards", "values", "next_values"):
        e[k][4:, 0] = 100 * torch.randn(4, generator=g, dtype=F64)
    e["terminated"][4:, 0] = torch.tensor([True, False, True, False])
    e["dones"][4:, 0] = torch.tensor([True, True, True, False])
    e_log_rhos[4:, 0] = 5.0
    for kind in ESTIMATORS:
        kw = dict(gamma=0.99, lam=0.95, rho_bar=1.0, c_bar=1.0, baseline=True)
        a, r = estimate(kind, **d, log_rhos=log_rhos, **kw)
        b, s = estimate(kind, **e, log_rhos=e_log_rhos, **kw)
        assert torch.equal(a[:4, 0], b[:4, 0]), kind
        assert torch.equal(r[:4, 0], s[:4, 0]), kind
        assert torch.equal(a[:, 1:], b[:, 1:]), kind
        assert not torch.equal(a[4:, 0], b[4:, 0]), kind  # the perturbation did change something


def test_terminal_stops_recursion_even_if_missing_from_dones() -> None:
    """terminated implies an episode boundary even when a caller forgets to OR it into dones."""
    d = trajectory()
    ref = gae(**d, gamma=0.5, lam=0.5)
    d["dones"] = d["dones"] & ~d["terminated"]
    got = gae(**d, gamma=0.5, lam=0.5)
    assert torch.equal(ref[0], got[0])


def test_dtype_device_and_no_grad_preserved() -> None:
    d = {k: (v.float() if v.is_floating_point() else v) for k, v in trajectory().items()}
    d["values"].requires_grad_(True)
    adv, ret = gae(**d, gamma=0.5, lam=0.5)
    assert adv.dtype == torch.float32 and ret.dtype == torch.float32
    assert not adv.requires_grad and not ret.requires_grad  # targets never carry a graph
    # 0/1 float flags mean the same as bool flags
    d2 = dict(d, terminated=d["terminated"].float(), dones=d["dones"].float())
    assert torch.equal(gae(**d2, gamma=0.5, lam=0.5)[0], adv)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_gae_on_cuda() -> None:
    d = trajectory()
    cpu = gae(**d, gamma=0.5, lam=0.5)
    gpu = gae(**{k: v.cuda() for k, v in d.items()}, gamma=0.5, lam=0.5)
    assert gpu[0].is_cuda and torch.equal(gpu[0].cpu(), cpu[0])


def test_shape_mismatch_raises() -> None:
    d = trajectory()
    d["values"] = d["values"].unsqueeze(-1)
    with pytest.raises(ValueError, match="values"):
        gae(**d, gamma=0.5, lam=0.5)


def test_estimate_dispatch_and_unknown_kind() -> None:
    d = trajectory()
    kw = dict(gamma=0.5, lam=0.5, rho_bar=1.0, c_bar=1.0, baseline=True)
    assert torch.equal(estimate("gae", **d, **kw)[0], gae(**d, gamma=0.5, lam=0.5)[0])
    assert torch.equal(estimate("td", **d, **kw)[0], plain_td(**d, gamma=0.5)[0])
    # MC without baseline: advantages are the returns themselves
    a, r = estimate("mc", **dict(kw, baseline=False), **d)
    assert torch.equal(a, r)
    # V-trace ignores GAE's lam (its own trace lambda defaults to 1): equals GAE(1) on-policy
    assert torch.allclose(estimate("vtrace", **d, **kw)[0], gae(**d, gamma=0.5, lam=1.0)[0])
    assert set(ESTIMATORS) == {"mc", "td", "gae", "vtrace"}
    with pytest.raises(ValueError, match="gae"):
        estimate("nstep", **d, **kw)
