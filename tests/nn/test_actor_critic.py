"""The actor-critic: parameter groups, flat buffers, the rollout sampler and deterministic heads."""

import torch

from reciperl.nn.actor_critic import ActorCritic
from reciperl.nn.distributions import Bernoulli, Categorical, DiagGaussian, MultiCategorical
from reciperl.nn.flat import FlatParameters
from reciperl.recipe import load_recipe


def _model(dist, name="ppo", extra=()):
    r = load_recipe(name, list(extra))
    return ActorCritic(3, dist, r.network, r.noise, r.code_level)


def test_rollout_sampler_matches_dist_sample_exactly():
    for dist in (Categorical(4), DiagGaussian(2), MultiCategorical((2, 3)), Bernoulli(3)):
        m = _model(dist, extra=["noise.std_init=0.7"])
        obs = torch.randn(5, 3)
        g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
        a1 = m.rollout_sampler(g1)(obs)
        a2 = dist.sample(m.dist_params(obs), g2)
        assert torch.equal(a1, a2)


def test_gaussian_params_and_deterministic_mean():
    m = _model(DiagGaussian(2), extra=["noise.std_init=0.5"])
    p = m.dist_params(torch.zeros(1, 3))
    assert p.shape == (1, 4) and torch.allclose(p[0, 2:].exp(), torch.tensor([0.5, 0.5]))
    assert torch.equal(m.act_deterministic(torch.zeros(1, 3)), p[:, :2])


def test_parameter_groups_partition_the_model():
    for shared in (False, True):
        m = _model(Categorical(2), extra=[f"network.shared={str(shared).lower()}"])
        pol, val = {id(p) for p in m.policy_parameters()}, {id(p) for p in m.value_parameters()}
        assert not pol & val and pol | val == {id(p) for p in m.parameters()}


def test_flat_buffers_are_shared_with_the_module_and_receive_grads():
    m = _model(Categorical(2))
    before = [p.detach().clone() for p in m.policy_parameters()]
    flat = FlatParameters(m.policy_parameters())
    for p, b in zip(m.policy_parameters(), before):
        assert torch.equal(p, b)
    m.dist_params(torch.randn(4, 3)).sum().backward()
    manual = torch.cat([p.grad.reshape(-1) for p in m.policy_parameters()])
    assert torch.equal(flat.grad, manual) and flat.grad.abs().sum() > 0
    with torch.no_grad():
        flat.param.add_(1.0)  # what an optimiser step does
    assert torch.equal(m.policy_parameters()[0], before[0] + 1.0)
    flat.zero_grad()
    assert all(p.grad.abs().sum() == 0 for p in m.policy_parameters())


def test_multi_discrete_and_multi_binary_heads():
    """One logit per choice of each component (MultiDiscrete) or per component (MultiBinary); actions [B, k]."""
    for dist, out in ((MultiCategorical((2, 3)), 5), (Bernoulli(4), 4)):
        m = _model(dist)
        assert m.actor_head.out_features == out and not hasattr(m, "log_std")
        a = m.act_deterministic(torch.randn(6, 3))
        assert a.shape == (6, dist.action_shape[0]) and a.dtype == torch.int64
