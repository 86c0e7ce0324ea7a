"""Truncation variants, including the SB3-style infinite-horizon check (Pardo et al. 2018)."""

from __future__ import annotations

import pytest
import torch

from reciperl.estimators import TRUNCATION_KINDS, apply_truncation, estimate

F64 = torch.float64


def _small() -> tuple[torch.Tensor, ...]:
    values = torch.tensor([[1., 2.], [3., 4.], [5., 6.]], dtype=F64)
    next_values = torch.tensor([[3., 4.], [10., 20.], [7., 8.]], dtype=F64)
    terminated = torch.tensor([[0, 0], [0, 1], [0, 0]], dtype=torch.bool)
    truncated = torch.tensor([[0, 0], [1, 1], [0, 1]], dtype=torch.bool)  # [1,1]: both flags set
    return values, next_values, terminated, truncated


def test_kinds() -> None:
    assert TRUNCATION_KINDS == ("final_obs", "terminal", "current_value")


def test_final_obs_is_identity() -> None:
    values, next_values, terminated, truncated = _small()
    nv, term = apply_truncation("final_obs", values, next_values, terminated, truncated)
    assert torch.equal(nv, next_values) and torch.equal(term, terminated)


def test_terminal_ors_flags_without_mutating() -> None:
    values, next_values, terminated, truncated = _small()
    before = terminated.clone()
    nv, term = apply_truncation("terminal", values, next_values, terminated, truncated)
    assert torch.equal(term, terminated | truncated)
    assert torch.equal(nv, next_values)
    assert torch.equal(terminated, before)  # caller's tensor untouched


def test_current_value_bootstraps_from_v_s_t() -> None:
    values, next_values, terminated, truncated = _small()
    nv, term = apply_truncation("current_value", values, next_values, terminated, truncated)
    # truncated rows: (1,0) -> values[1,0] = 3 ; (1,1) -> 4 (it is terminal anyway) ; (2,1) -> 6
    expected = torch.tensor([[3., 4.], [3., 4.], [7., 6.]], dtype=F64)
    assert torch.equal(nv, expected)
    assert torch.equal(term, terminated)


def test_unknown_kind_names_valid_kinds() -> None:
    values, next_values, terminated, truncated = _small()
    with pytest.raises(ValueError, match="final_obs.*terminal.*current_value"):
        apply_truncation("reset_obs", values, next_values, terminated, truncated)


@pytest.mark.parametrize("estimator", ["gae", "td", "mc", "vtrace"])
def test_infinite_horizon_exact_value(estimator: str) -> None:
    """Reward 1 every step of a never-ending task, exact V = 1/(1-γ) = 100, time limit every k steps.

    The correct bootstrap (V(final obs) = 100) yields δ = 1 + 0.99*100 - 100 = 0 everywhere, so all
    advantages are 0 and the returns equal V. Treating the time limit as terminal gives
    δ = 1 - 100 = -99 on every truncated step: a biased target (returns 1 instead of 100 there).
    """
    gamma, T, N = 0.99, 20, 2
    v_true = 1.0 / (1.0 - gamma)
    rewards = torch.ones(T, N, dtype=F64)
    values = torch.full((T, N), v_true, dtype=F64)
    next_values = torch.full((T, N), v_true, dtype=F64)  # V(final obs) on truncations, V(obs_T) at the cut
    terminated = torch.zeros(T, N, dtype=torch.bool)
    truncated = torch.zeros(T, N, dtype=torch.bool)
    truncated[4::5, 0] = True  # k = 5
    truncated[6::7, 1] = True  # k = 7, and the rollout ends mid-episode
    dones = terminated | truncated
    kw = dict(gamma=gamma, lam=0.95, rho_bar=1.0, c_bar=1.0, baseline=True)

    for kind in ("final_obs", "current_value"):  # V(s_t) is also exact here, so rsl_rl's rule is unbiased
        nv, term = apply_truncation(kind, values, next_values, terminated, truncated)
        adv, ret = estimate(estimator, rewards, values, nv, term, dones, **kw)
        assert torch.allclose(adv, torch.zeros_like(adv), atol=1e-9), kind
        assert torch.allclose(ret, values, atol=1e-9), kind

    nv, term = apply_truncation("terminal", values, next_values, terminated, truncated)
    adv, ret = estimate(estimator, rewards, values, nv, term, dones, **kw)
    assert torch.allclose(ret[truncated], torch.ones(int(truncated.sum()), dtype=F64))  # r only
    assert (ret[truncated] < v_true - 90).all()
    assert (adv <= 1e-9).all() and adv.min() < -90  # systematically pessimistic, never optimistic
