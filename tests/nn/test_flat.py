"""FlatParameters: gradients stay views of the flat buffer, whatever zero_grad the caller uses."""

import torch
from torch import nn

from reciperl.nn.actor_critic import ActorCritic
from reciperl.nn.distributions import DiagGaussian
from reciperl.nn.flat import FlatParameters
from reciperl.recipe import load_recipe


def _model():
    r = load_recipe("ppo", [])
    torch.manual_seed(0)
    return ActorCritic(3, DiagGaussian(2), r.network, r.noise, r.code_level)


def test_model_zero_grad_keeps_the_grads_in_the_flat_buffer():
    m = _model()
    x = torch.randn(6, 3)
    pol = FlatParameters(m.policy_parameters())
    opt = torch.optim.SGD([pol.param], lr=0.1)
    m.dist_params(x).pow(2).sum().backward()
    m.zero_grad()  # torch's default set_to_none=True would disconnect the views from pol.grad
    assert pol.grad.abs().sum() == 0
    assert all(p.grad is not None and p.grad.abs().sum() == 0 for p in m.policy_parameters())
    m.dist_params(x).pow(2).sum().backward()
    manual = torch.cat([p.grad.reshape(-1) for p in m.policy_parameters()])
    assert torch.equal(pol.grad, manual) and pol.grad.abs().sum() > 0
    before = m.actor_head.weight.detach().clone()
    opt.step()
    assert not torch.equal(m.actor_head.weight, before)  # the step reached the model
    # parameters outside any flat buffer: torch's behaviour (set to None, or zeroed with set_to_none=False)
    m.value_parameters()[0].grad = torch.ones_like(m.value_parameters()[0])
    m.zero_grad(set_to_none=False)
    assert m.value_parameters()[0].grad.abs().sum() == 0
    m.zero_grad()
    assert m.value_parameters()[0].grad is None


def test_flat_zero_grad_reattaches_views_replaced_elsewhere():
    torch.manual_seed(0)
    m = nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 2))  # a module without the override
    flat = FlatParameters(list(m.parameters()))
    opt = torch.optim.SGD([flat.param], lr=0.1)
    x = torch.randn(8, 3)
    m.zero_grad()  # torch's: the views become None
    opt.zero_grad()  # torch's: flat.param.grad becomes None
    flat.zero_grad()  # re-attaches both
    assert flat.param.grad is flat.grad
    m(x).pow(2).sum().backward()
    assert all(p.grad._base is flat.grad for p in m.parameters())
    manual = torch.cat([p.grad.reshape(-1) for p in m.parameters()])
    assert torch.equal(flat.grad, manual) and flat.grad.abs().sum() > 0
    before = m[0].weight.detach().clone()
    opt.step()
    assert not torch.equal(m[0].weight, before)
