"""Action distributions: hand-computed log-probabilities, entropies, modes and KLs on small fixed inputs."""

import math

import pytest
import torch

from reciperl.nn.distributions import Bernoulli, Categorical, MultiCategorical


def _h(*p: float) -> float:
    """Entropy −Σ p ln p of a discrete distribution."""
    return -sum(x * math.log(x) for x in p if x > 0)


# ---------------------------------------------------------------- MultiCategorical
# nvec (2, 3); logits [0, ln 3 | 0, 0, ln 2]: component 0 has probabilities (1/4, 3/4), component 1 (1/4, 1/4, 1/2)
MC_LOGITS = torch.tensor([[0.0, math.log(3), 0.0, 0.0, math.log(2)]])


def test_multi_categorical_log_prob_entropy_mode():
    d = MultiCategorical((2, 3))
    assert d.param_dim == 5 and d.action_shape == (2,) and d.discrete
    a = torch.tensor([[1, 2]])
    assert d.log_prob(MC_LOGITS, a).item() == pytest.approx(math.log(3 / 4) + math.log(1 / 2))
    a0 = torch.tensor([[0, 1]])
    assert d.log_prob(MC_LOGITS, a0).item() == pytest.approx(math.log(1 / 4) + math.log(1 / 4))
    want_h = _h(1 / 4, 3 / 4) + _h(1 / 4, 1 / 4, 1 / 2)  # independent components: entropies add
    assert d.entropy(MC_LOGITS).item() == pytest.approx(want_h)
    lp, h = d.log_prob_entropy(MC_LOGITS, a)
    assert lp.item() == pytest.approx(math.log(3 / 8)) and h.item() == pytest.approx(want_h)
    assert d.mode(MC_LOGITS).tolist() == [[1, 2]]
    assert torch.allclose(d.probs(MC_LOGITS), torch.tensor([[0.25, 0.75, 0.25, 0.25, 0.5]]))


def test_multi_categorical_kl_is_the_sum_over_components():
    d = MultiCategorical((2, 3))
    uniform = torch.zeros(1, 5)
    # KL(p ‖ uniform over n) = ln n − H(p), per component
    want = (math.log(2) - _h(1 / 4, 3 / 4)) + (math.log(3) - _h(1 / 4, 1 / 4, 1 / 2))
    assert d.kl(MC_LOGITS, uniform).item() == pytest.approx(want)
    assert d.kl(MC_LOGITS, MC_LOGITS).item() == pytest.approx(0.0, abs=1e-7)


def test_multi_categorical_one_component_is_the_categorical():
    logits = torch.randn(7, 4)
    a = torch.randint(0, 4, (7,))
    m, c = MultiCategorical((4,)), Categorical(4)
    assert torch.allclose(m.log_prob(logits, a[:, None]), c.log_prob(logits, a))
    assert torch.allclose(m.entropy(logits), c.entropy(logits))
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(m.sample(logits, g1)[:, 0], c.sample(logits, g2))


def test_multi_categorical_samples_have_the_component_frequencies():
    d = MultiCategorical((2, 3))
    s = d.sample(MC_LOGITS.expand(40_000, 5), torch.Generator().manual_seed(0))
    assert s.shape == (40_000, 2) and s.dtype == torch.int64
    assert abs((s[:, 0] == 1).float().mean().item() - 0.75) < 0.01
    assert abs((s[:, 1] == 2).float().mean().item() - 0.5) < 0.01 and int(s[:, 1].max()) == 2


# ---------------------------------------------------------------- Bernoulli
# logits [ln 3, 0]: p(1) = (3/4, 1/2)
B_LOGITS = torch.tensor([[math.log(3), 0.0]])


def test_bernoulli_log_prob_entropy_mode():
    d = Bernoulli(2)
    assert d.param_dim == 2 and d.action_shape == (2,) and d.discrete
    assert d.log_prob(B_LOGITS, torch.tensor([[0, 1]])).item() == pytest.approx(math.log(1 / 4) + math.log(1 / 2))
    assert d.log_prob(B_LOGITS, torch.tensor([[1, 0]])).item() == pytest.approx(math.log(3 / 4) + math.log(1 / 2))
    want_h = _h(3 / 4, 1 / 4) + math.log(2)
    assert d.entropy(B_LOGITS).item() == pytest.approx(want_h)
    lp, h = d.log_prob_entropy(B_LOGITS, torch.tensor([[1, 1]]))
    assert lp.item() == pytest.approx(math.log(3 / 8)) and h.item() == pytest.approx(want_h)
    assert d.mode(B_LOGITS).tolist() == [[1, 0]]  # p = 1/2 is a tie: 0
    assert torch.allclose(d.probs(B_LOGITS), torch.tensor([[0.75, 0.5]]))
    # stable at large logits: log p(1) -> 0, log p(0) -> -50
    assert d.log_prob(torch.tensor([[50.0]]), torch.tensor([[0]])).item() == pytest.approx(-50.0)


def test_bernoulli_kl_and_samples():
    d = Bernoulli(2)
    # KL(Bern(3/4) ‖ Bern(1/2)) = 3/4 ln(3/2) + 1/4 ln(1/2); the second component is equal: 0
    want = 0.75 * math.log(1.5) + 0.25 * math.log(0.5)
    assert d.kl(B_LOGITS, torch.zeros(1, 2)).item() == pytest.approx(want)
    assert d.kl(B_LOGITS, B_LOGITS).item() == pytest.approx(0.0, abs=1e-7)
    s = d.sample(B_LOGITS.expand(40_000, 2), torch.Generator().manual_seed(0))
    assert s.dtype == torch.int64 and set(s.unique().tolist()) <= {0, 1}
    assert abs(s[:, 0].float().mean().item() - 0.75) < 0.01 and abs(s[:, 1].float().mean().item() - 0.5) < 0.01


def test_gradients_flow_through_log_prob_and_entropy():
    for d, logits, a in ((MultiCategorical((2, 3)), MC_LOGITS.clone(), torch.tensor([[1, 2]])),
                         (Bernoulli(2), B_LOGITS.clone(), torch.tensor([[0, 1]]))):
        logits.requires_grad_(True)
        lp, h = d.log_prob_entropy(logits, a)
        (lp + h).sum().backward()
        assert logits.grad is not None and torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0


def test_invalid_sizes_are_refused():
    with pytest.raises(ValueError):
        MultiCategorical(())
    with pytest.raises(ValueError):
        MultiCategorical((3, 0))
    with pytest.raises(ValueError):
        Bernoulli(0)
