import pytest
import torch
from torch import nn

from reciperl.trust_region import (
    backtracking_line_search,
    categorical_kl,
    flat_grad,
    flat_params,
    natural_gradient_step,
    trpo_step,
)


def _problem(seed=0, n=256, zero_adv=False):
    """Tiny categorical policy, a batch from it, random advantages; IWPG surrogate."""
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 3))
    obs = torch.randn(n, 3)
    with torch.no_grad():
        logits_old = net(obs)
        actions = torch.distributions.Categorical(logits=logits_old).sample()
        logp_old = torch.log_softmax(logits_old, -1).gather(1, actions[:, None]).squeeze(1)
    adv = torch.zeros(n) if zero_adv else torch.randn(n)

    def surrogate_fn():
        logp = torch.log_softmax(net(obs), -1).gather(1, actions[:, None]).squeeze(1)
        return (torch.exp(logp - logp_old) * adv).mean()

    def kl_fn():
        return categorical_kl(logits_old, net(obs)).mean()

    def kl_sub_fn():  # sipga: Fisher from every 4th observation
        return categorical_kl(logits_old[::4], net(obs[::4])).mean()

    return net, surrogate_fn, kl_fn, kl_sub_fn


def _check_stats(stats):
    assert set(stats) == {
        "cg_residual", "step_size", "accepted", "backtracks", "kl", "surrogate_improvement", "grad_norm"
    }
    assert all(type(v) is float for v in stats.values())


@pytest.mark.parametrize("delta", [0.001, 0.01, 0.1])
def test_trpo_step_respects_trust_region_and_improves(delta):
    net, surr, kl_fn, _ = _problem()
    params = list(net.parameters())
    with torch.no_grad():
        s0 = surr().item()
    stats = natural_gradient_step(params, surr, kl_fn, delta, line_search=True)
    _check_stats(stats)
    with torch.no_grad():
        kl_after, s1 = kl_fn().item(), surr().item()
    assert stats["accepted"] == 1.0
    assert kl_after <= 1.5 * delta
    assert s1 > s0
    assert stats["kl"] == pytest.approx(kl_after)
    assert stats["surrogate_improvement"] == pytest.approx(s1 - s0)
    assert stats["step_size"] > 0 and stats["grad_norm"] > 0
    assert 0 <= stats["backtracks"] < 15


def test_trpo_step_with_subsampled_fisher():
    net, surr, kl_fn, kl_sub = _problem(seed=3)
    stats = trpo_step(list(net.parameters()), surr, kl_fn, 0.01, fvp_kl_fn=kl_sub)
    assert stats["accepted"] == 1.0 and stats["kl"] <= 0.015 and stats["surrogate_improvement"] > 0


@pytest.mark.parametrize("line_search", [False, True])
def test_zero_advantages_take_no_step(line_search):
    net, surr, kl_fn, _ = _problem(zero_adv=True)
    params = list(net.parameters())
    theta = flat_params(params)
    stats = natural_gradient_step(params, surr, kl_fn, 0.01, line_search=line_search)
    _check_stats(stats)
    assert torch.equal(flat_params(params), theta)
    assert stats["accepted"] == 0.0 and stats["step_size"] == 0.0 and stats["grad_norm"] == 0.0


def test_rejected_line_search_restores_parameters():
    net, surr, kl_fn, _ = _problem(seed=1)
    params = list(net.parameters())
    theta = flat_params(params)
    # A KL acceptance bound no real step can meet: every trial is rejected.
    stats = natural_gradient_step(
        params, surr, kl_fn, 0.01, line_search=True, max_backtracks=4, accept_kl_ratio=1e-12
    )
    assert stats["accepted"] == 0.0 and stats["step_size"] == 0.0 and stats["backtracks"] == 4.0
    assert stats["kl"] == 0.0 and stats["surrogate_improvement"] == 0.0
    assert torch.equal(flat_params(params), theta)


def test_line_search_rejects_ascent_in_wrong_direction():
    net, surr, kl_fn, _ = _problem(seed=2)
    params = list(net.parameters())
    theta = flat_params(params)
    g = flat_grad(surr(), params)
    calls = []

    def counting_surr():
        calls.append(1)
        return surr()

    # Going against the gradient cannot improve the surrogate for small enough steps.
    ls = backtracking_line_search(params, counting_surr, kl_fn, -1e-3 * g / g.norm(), 0.01, max_backtracks=5)
    assert ls["accepted"] is False and ls["fraction"] == 0.0 and ls["backtracks"] == 5
    assert torch.equal(flat_params(params), theta)
    assert len(calls) == 1 + 5  # baseline + one per trial
    # Along the gradient the first (full) trial is accepted.
    ls = backtracking_line_search(params, surr, kl_fn, 1e-3 * g / g.norm(), 0.01)
    assert ls["accepted"] is True and ls["backtracks"] == 0 and ls["fraction"] == 1.0
    assert ls["surrogate_improvement"] > 0


def test_line_search_backtracks_when_full_step_too_large():
    net, surr, kl_fn, _ = _problem(seed=4)
    params = list(net.parameters())
    g = flat_grad(surr(), params)
    theta = flat_params(params)
    ls = backtracking_line_search(params, surr, kl_fn, 0.5 * g / g.norm(), 1e-3)
    assert ls["accepted"] is True and ls["backtracks"] > 0
    assert ls["fraction"] == pytest.approx(0.8 ** ls["backtracks"])
    assert ls["kl"] <= 1.5e-3
    torch.testing.assert_close(flat_params(params), theta + ls["fraction"] * 0.5 * g / g.norm())


@pytest.mark.parametrize("seed", [0, 5])
def test_npg_step_lands_near_delta(seed):
    # For small δ the quadratic KL model is accurate, so the measured KL ≈ δ.
    delta = 1e-5
    net, surr, kl_fn, _ = _problem(seed=seed)
    stats = natural_gradient_step(list(net.parameters()), surr, kl_fn, delta, damping=1e-4, cg_iters=40)
    _check_stats(stats)
    assert stats["accepted"] == 1.0 and stats["backtracks"] == 0.0
    assert 0.85 * delta < stats["kl"] < 1.1 * delta
    assert stats["surrogate_improvement"] > 0


def test_npg_sipga_defaults_bounded_by_delta():
    # With damping 0.1 the model overestimates curvature, so the step is conservative.
    net, surr, kl_fn, _ = _problem(seed=6)
    stats = natural_gradient_step(list(net.parameters()), surr, kl_fn, 1e-3)
    assert stats["accepted"] == 1.0 and 0 < stats["kl"] < 1.2e-3


def test_invalid_max_kl():
    net, surr, kl_fn, _ = _problem()
    with pytest.raises(ValueError, match="max_kl"):
        natural_gradient_step(list(net.parameters()), surr, kl_fn, 0.0)
