import math

import pytest
import torch
from torch import nn

from reciperl.optim import GRAD_CLIP_SCOPES, clip_gradients


def _setup():
    pol = nn.Linear(2, 1, bias=False)
    val = nn.Linear(2, 1, bias=False)
    pol.weight.grad = torch.tensor([[3.0, 4.0]])  # norm 5
    val.weight.grad = torch.tensor([[0.0, 12.0]])  # norm 12
    return pol, val


def test_global_scope():
    pol, val = _setup()
    n = clip_gradients("global", 1.3, pol.parameters(), val.parameters())
    assert n == pytest.approx(13.0)
    # Both scaled by the same factor ≈ 1.3/13 = 0.1.
    torch.testing.assert_close(pol.weight.grad, torch.tensor([[0.3, 0.4]]), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(val.weight.grad, torch.tensor([[0.0, 1.2]]), rtol=1e-5, atol=1e-6)


def test_policy_scope_leaves_value_alone():
    pol, val = _setup()
    n = clip_gradients("policy", 0.5, pol.parameters(), val.parameters())
    assert n == pytest.approx(5.0)
    torch.testing.assert_close(pol.weight.grad, torch.tensor([[0.3, 0.4]]), rtol=1e-5, atol=1e-6)
    assert torch.equal(val.weight.grad, torch.tensor([[0.0, 12.0]]))


def test_per_module_scope():
    pol, val = _setup()
    n = clip_gradients("per_module", 1.0, None, None, modules=[pol, val])
    assert n == pytest.approx(13.0)  # sqrt(5² + 12²)
    torch.testing.assert_close(pol.weight.grad, torch.tensor([[0.6, 0.8]]), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(val.weight.grad, torch.tensor([[0.0, 1.0]]), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="modules"):
        clip_gradients("per_module", 1.0, pol.parameters(), val.parameters())


@pytest.mark.parametrize("scope", GRAD_CLIP_SCOPES)
def test_no_clipping_when_disabled_or_below(scope):
    for max_norm in (0.0, -1.0, 100.0):
        pol, val = _setup()
        n = clip_gradients(scope, max_norm, pol.parameters(), val.parameters(), modules=[pol, val])
        assert n == pytest.approx(5.0 if scope == "policy" else 13.0)
        assert torch.equal(pol.weight.grad, torch.tensor([[3.0, 4.0]]))
        assert torch.equal(val.weight.grad, torch.tensor([[0.0, 12.0]]))


def test_shared_params_counted_once_and_missing_grads():
    pol, val = _setup()
    extra = nn.Parameter(torch.zeros(3))  # no grad
    n = clip_gradients("global", 0.0, list(pol.parameters()) + [extra], list(pol.parameters()) + list(val.parameters()))
    assert n == pytest.approx(13.0)
    assert clip_gradients("global", 1.0, [extra], []) == 0.0


def test_unknown_scope():
    with pytest.raises(ValueError, match="per_module"):
        clip_gradients("layer", 1.0, [], [])


def test_norm_is_float():
    pol, val = _setup()
    n = clip_gradients("global", 0.5, pol.parameters(), val.parameters())
    assert isinstance(n, float) and math.isfinite(n)


@pytest.mark.parametrize("scope", ["global", "policy", "per_module"])
def test_as_tensor_returns_the_same_norm_without_a_read(scope):
    """``as_tensor=True`` (the update loop's: no host read per minibatch) gives the float path's norm as a 0-d tensor."""
    pol, val = _setup()
    ref_pol, ref_val = _setup()
    n = clip_gradients(scope, 0.5, pol.parameters(), val.parameters(), [pol, val], as_tensor=True)
    ref = clip_gradients(scope, 0.5, ref_pol.parameters(), ref_val.parameters(), [ref_pol, ref_val])
    assert isinstance(n, torch.Tensor) and n.dim() == 0
    assert float(n) == pytest.approx(ref, rel=1e-6)
    for a, b in zip(list(pol.parameters()) + list(val.parameters()), list(ref_pol.parameters()) + list(ref_val.parameters())):
        assert torch.equal(a.grad, b.grad)  # clipped alike
