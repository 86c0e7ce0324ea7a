"""The imitation loss, by hand: NLL (categorical, Gaussian), MSE / Huber on the mean, entropy and L2 terms."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from reciperl.imitation.loss import imitation_loss, policy_weights
from reciperl.learn.learner import build_model
from reciperl.recipe import load_recipe


def _model(space, std=0.5):
    r = load_recipe("bc", ["code_level.obs_norm=false", f"noise.std_init={std}"])
    return build_model(r, gym.spaces.Box(-1, 1, (3,), np.float32), space)


def test_categorical_nll_accuracy_entropy_by_hand():
    m = _model(gym.spaces.Discrete(3))
    obs = torch.randn(5, 3, generator=torch.Generator().manual_seed(0))
    target = torch.tensor([0, 1, 2, 1, 0])
    loss, parts = imitation_loss(m, obs, target, "nll")
    logits = m.dist_params(obs).detach()
    logp = logits - torch.logsumexp(logits, -1, keepdim=True)
    assert float(loss.detach()) == pytest.approx(float(-logp[torch.arange(5), target].mean()), rel=1e-6)
    p = logp.exp()
    assert float(parts["entropy"]) == pytest.approx(float(-(p * logp).sum(-1).mean()), rel=1e-6)
    assert float(parts["accuracy"]) == pytest.approx(float((logits.argmax(-1) == target).float().mean()))
    with pytest.raises(ValueError, match="imitation.loss=nll"):
        imitation_loss(m, obs, target, "mse")


def test_gaussian_nll_mse_huber_by_hand():
    m = _model(gym.spaces.Box(-1, 1, (2,), np.float32), std=0.5)
    obs = torch.randn(4, 3, generator=torch.Generator().manual_seed(1))
    target = torch.randn(4, 2, generator=torch.Generator().manual_seed(2))
    mean = m.dist_params(obs)[:, :2].detach()
    nll = 0.5 * ((target - mean) / 0.5) ** 2 + math.log(0.5) + 0.5 * math.log(2 * math.pi)
    assert float(imitation_loss(m, obs, target, "nll")[0].detach()) == pytest.approx(float(nll.sum(-1).mean()), rel=1e-5)
    assert float(imitation_loss(m, obs, target, "mse")[0].detach()) == pytest.approx(float(((target - mean) ** 2).mean()), rel=1e-5)
    d = (target - mean).abs()
    hub = torch.where(d < 1, 0.5 * d**2, d - 0.5).mean()
    assert float(imitation_loss(m, obs, target, "huber")[0].detach()) == pytest.approx(float(hub), rel=1e-5)


def test_entropy_and_l2_terms_enter_with_their_coefficients():
    m = _model(gym.spaces.Box(-1, 1, (2,), np.float32), std=0.5)
    obs, target = torch.zeros(4, 3), torch.zeros(4, 2)
    base, parts = imitation_loss(m, obs, target, "nll")
    ent = 2 * (math.log(0.5) + 0.5 + 0.5 * math.log(2 * math.pi))
    assert float(parts["entropy"]) == pytest.approx(ent, rel=1e-6)
    with_ent, _ = imitation_loss(m, obs, target, "nll", entropy_coef=0.1)
    assert float(with_ent.detach()) == pytest.approx(float(base.detach()) - 0.1 * ent, rel=1e-6)
    sq = sum(float(p.detach().pow(2).sum()) for p in policy_weights(m))
    with_l2, parts = imitation_loss(m, obs, target, "nll", l2=1e-3)
    assert float(parts["l2"]) == pytest.approx(sq, rel=1e-5)
    assert float(with_l2.detach()) == pytest.approx(float(base.detach()) + 1e-3 * sq, rel=1e-5)
    assert all(p is not m.log_std for p in policy_weights(m))  # the log std is not a weight
