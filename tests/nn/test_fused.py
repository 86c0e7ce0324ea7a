"""Several actor-critics as one stacked computation: the outputs and gradients equal each model's own."""

import pytest
import torch

from reciperl.learn.learner import build_model
from reciperl.nn.fused import fused_actor_sampler, fused_forward, unfusable
from reciperl.recipe import load_recipe
import gymnasium as gym


def _models(n=2, extra=(), act_space=None, seed=0):
    r = load_recipe("ppo", ["network.hidden=16,8", "network.activation=elu", *extra])
    obs = gym.spaces.Box(-1, 1, (5,))
    act = act_space or gym.spaces.Box(-1, 1, (3,))
    out = []
    for i in range(n):
        torch.manual_seed(seed + i)
        m = build_model(r, obs, act)
        if m.obs_norm is not None:  # each model its own statistics
            m.update_normalizer(torch.randn(64, 5) * (i + 1) + i)
        out.append(m)
    return out


@pytest.mark.parametrize("act_space", [None, gym.spaces.Discrete(4)])
def test_fused_forward_and_gradients_equal_each_models_own(act_space):
    models = _models(3, act_space=act_space)
    obs = [torch.randn(32, 5) for _ in models]
    fused = fused_forward(models, obs)
    for m, o, (p, v) in zip(models, obs, fused):
        p0, v0 = m(o)
        assert torch.allclose(p, p0, atol=1e-6) and torch.allclose(v, v0, atol=1e-6)
    # the gradient of the sum of the losses is each model's own loss's gradient
    loss = sum((p ** 2).sum() + v.sum() * (i + 1) for i, (p, v) in enumerate(fused))
    loss.backward()
    fused_grads = [[q.grad.clone() for q in m.parameters() if q.requires_grad] for m in models]
    for i, (m, o) in enumerate(zip(models, obs)):
        m.zero_grad()
        p0, v0 = m(o)
        ((p0 ** 2).sum() + v0.sum() * (i + 1)).backward()
        for g, q in zip(fused_grads[i], [q for q in m.parameters() if q.requires_grad]):
            assert torch.allclose(g, q.grad, atol=1e-5), "a learner's gradient leaked into another's or was lost"
    heads = fused_actor_sampler(models)(obs)
    for m, o, h in zip(models, obs, heads):
        assert torch.allclose(h, m.dist_params(o)[:, : h.shape[1]], atol=1e-6)


def test_unfusable_names_the_reason():
    assert unfusable(_models(1)) == "fewer than two models"
    a, = _models(1)
    b, = _models(1, extra=("network.hidden=16,16",))
    assert "differ in architecture" in unfusable([a, b])
    s1, s2 = _models(2, extra=("network.shared=true",))
    assert "shared trunk" in unfusable([s1, s2])
    assert unfusable(_models(2)) is None
