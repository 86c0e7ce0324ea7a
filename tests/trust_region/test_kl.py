import torch
from torch.distributions import Categorical, Normal, kl_divergence

from reciperl.trust_region import categorical_kl, gaussian_kl, k1_kl, k3_kl


def test_categorical_kl_matches_torch():
    g = torch.Generator().manual_seed(0)
    lo = torch.randn(32, 5, generator=g, dtype=torch.float64)
    ln = torch.randn(32, 5, generator=g, dtype=torch.float64)
    ours = categorical_kl(lo, ln)
    ref = kl_divergence(Categorical(logits=lo), Categorical(logits=ln))
    assert ours.shape == (32,)
    torch.testing.assert_close(ours, ref)


def test_categorical_kl_unnormalised_and_zero_prob():
    lo = torch.tensor([[0.0, float("-inf"), 1.0]], dtype=torch.float64)
    ln = torch.tensor([[2.0, 0.5, -1.0]], dtype=torch.float64)
    ours = categorical_kl(lo, ln)
    assert torch.isfinite(ours).all()
    torch.testing.assert_close(ours, kl_divergence(Categorical(logits=lo), Categorical(logits=ln)))
    # Shift invariance of logits.
    torch.testing.assert_close(categorical_kl(lo + 3.0, ln - 7.0), ours)
    assert categorical_kl(ln, ln).abs().max() < 1e-12


def test_gaussian_kl_matches_torch_summed_over_dims():
    g = torch.Generator().manual_seed(1)
    mo, mn = torch.randn(16, 3, generator=g, dtype=torch.float64), torch.randn(16, 3, generator=g, dtype=torch.float64)
    so = torch.rand(16, 3, generator=g, dtype=torch.float64) + 0.1
    sn = torch.rand(16, 3, generator=g, dtype=torch.float64) + 0.1
    ref = kl_divergence(Normal(mo, so), Normal(mn, sn)).sum(-1)
    torch.testing.assert_close(gaussian_kl(mo, so, mn, sn), ref)


def test_gaussian_kl_broadcasts_state_independent_std():
    mo, mn = torch.zeros(4, 2, dtype=torch.float64), torch.ones(4, 2, dtype=torch.float64)
    so = torch.tensor([0.5, 1.0], dtype=torch.float64)
    sn = torch.tensor([0.7, 2.0], dtype=torch.float64)
    ref = kl_divergence(Normal(mo, so.expand(4, 2)), Normal(mn, sn.expand(4, 2))).sum(-1)
    out = gaussian_kl(mo, so, mn, sn)
    assert out.shape == (4,)
    torch.testing.assert_close(out, ref)


def test_k3_nonnegative_and_close_to_analytic():
    g = torch.Generator().manual_seed(2)
    logits_old = torch.randn(4, generator=g, dtype=torch.float64)
    logits_new = logits_old + 0.05 * torch.randn(4, generator=g, dtype=torch.float64)
    old, new = Categorical(logits=logits_old), Categorical(logits=logits_new)
    a = torch.multinomial(old.probs, 200_000, replacement=True, generator=g)
    k3 = k3_kl(old.log_prob(a), new.log_prob(a))
    assert (k3 >= 0).all()
    analytic = kl_divergence(old, new).item()
    assert abs(k3.mean().item() - analytic) < 0.1 * analytic
    k1 = k1_kl(old.log_prob(a), new.log_prob(a))
    assert abs(k1.mean().item() - analytic) < 0.5 * analytic + 1e-4
    # k3 has lower variance than k1 for close policies (the point of the estimator).
    assert k3.var() < k1.var()


def test_k1_k3_zero_for_identical():
    lp = torch.log(torch.tensor([0.1, 0.5, 0.9]))
    assert torch.equal(k1_kl(lp, lp), torch.zeros(3))
    assert torch.equal(k3_kl(lp, lp), torch.zeros(3))
    # exact values for a known ratio r = 2: (2-1) - log 2
    out = k3_kl(torch.tensor([0.0]), torch.tensor([float(torch.log(torch.tensor(2.0)))]))
    torch.testing.assert_close(out, torch.tensor([1.0 - 0.6931471805599453]))
