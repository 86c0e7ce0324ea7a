import pytest
import torch
from torch import nn
from torch.autograd.functional import hessian, jacobian
from torch.func import functional_call

from reciperl.trust_region import (
    categorical_kl,
    fisher_vector_product,
    flat_grad,
    flat_params,
    gaussian_kl,
    make_fvp,
    set_flat_params,
)


def _unflatten(module, flat):
    out, off = {}, 0
    for name, p in module.named_parameters():
        out[name] = flat[off : off + p.numel()].view_as(p)
        off += p.numel()
    return out


def _nets():
    torch.manual_seed(0)
    return [nn.Linear(3, 2), nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 3))]


@pytest.mark.parametrize("net_idx", [0, 1])
@pytest.mark.parametrize("perturb", [False, True])
@pytest.mark.parametrize("damping", [0.0, 0.1])
def test_fvp_matches_explicit_kl_hessian(net_idx, perturb, damping):
    net = _nets()[net_idx]
    obs = torch.randn(20, 3)
    logits_old = net(obs).detach()
    params = list(net.parameters())
    if perturb:  # Hessian of KL(π_old‖π_θ) at θ ≠ θ_old, not only the Fisher
        set_flat_params(params, flat_params(params) + 0.3 * torch.randn(sum(p.numel() for p in params)))
    theta = flat_params(params)

    def kl_of_flat(flat):
        return categorical_kl(logits_old, functional_call(net, _unflatten(net, flat), (obs,))).mean()

    H = hessian(kl_of_flat, theta)
    kl_fn = lambda: categorical_kl(logits_old, net(obs)).mean()  # noqa: E731
    for _ in range(3):
        v = torch.randn_like(theta)
        torch.testing.assert_close(fisher_vector_product(kl_fn, params, v, damping), H @ v + damping * v)
    # The cached version gives the whole matrix column by column.
    fvp = make_fvp(kl_fn, params, damping)
    cols = torch.stack([fvp(e) for e in torch.eye(theta.numel())], dim=1)
    torch.testing.assert_close(cols, H + damping * torch.eye(theta.numel()))
    # FVP does not move the parameters or leave gradients behind.
    assert torch.equal(flat_params(params), theta)
    assert all(p.grad is None for p in params)


def test_hessian_at_old_policy_is_fisher():
    net = _nets()[0]
    obs = torch.randn(15, 3)
    logits_old = net(obs).detach()
    params = list(net.parameters())
    theta = flat_params(params)

    def logp_of_flat(flat):
        return torch.log_softmax(functional_call(net, _unflatten(net, flat), (obs,)), -1)

    J = jacobian(logp_of_flat, theta)  # (N, A, P)
    pi = logits_old.softmax(-1)
    fisher = torch.einsum("na,nap,naq->pq", pi, J, J) / obs.shape[0]
    kl_fn = lambda: categorical_kl(logits_old, net(obs)).mean()  # noqa: E731
    v = torch.randn_like(theta)
    torch.testing.assert_close(fisher_vector_product(kl_fn, params, v, 0.0), fisher @ v)


class _Gauss(nn.Module):
    def __init__(self):
        super().__init__()
        self.mu = nn.Linear(3, 2)
        self.log_std = nn.Parameter(torch.tensor([-0.5, 0.2]))

    def forward(self, x):
        return self.mu(x), self.log_std.exp()


def test_fvp_gaussian_policy_with_learned_std():
    torch.manual_seed(1)
    net = _Gauss()
    obs = torch.randn(10, 3)
    m_old, s_old = (t.detach() for t in net(obs))
    params = list(net.parameters())
    set_flat_params(params, flat_params(params) + 0.1 * torch.randn(sum(p.numel() for p in params)))
    theta = flat_params(params)

    def kl_of_flat(flat):
        m, s = functional_call(net, _unflatten(net, flat), (obs,))
        return gaussian_kl(m_old, s_old, m, s).mean()

    H = hessian(kl_of_flat, theta)
    v = torch.randn_like(theta)
    kl_fn = lambda: gaussian_kl(m_old, s_old, *net(obs)).mean()  # noqa: E731
    torch.testing.assert_close(fisher_vector_product(kl_fn, params, v, 0.1), H @ v + 0.1 * v)


def test_flat_helpers_roundtrip_and_unused_params():
    net = _nets()[1]
    params = list(net.parameters())
    theta = flat_params(params)
    assert theta.shape == (sum(p.numel() for p in params),)
    set_flat_params(params, theta + 1.0)
    torch.testing.assert_close(flat_params(params), theta + 1.0)
    assert all(p.is_leaf and p.requires_grad for p in params)
    with pytest.raises(ValueError):
        set_flat_params(params, theta[:-1])
    # A parameter the output does not depend on gets a zero block, keeping alignment.
    extra = nn.Parameter(torch.ones(2))
    y = net(torch.randn(4, 3)).sum()
    g = flat_grad(y, params + [extra])
    assert g.shape == (theta.numel() + 2,)
    assert torch.equal(g[-2:], torch.zeros(2))
