"""The action-bounds penalty (rl_games' bounds loss), by hand, and its place in the update."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import reciperl
from reciperl.objectives.bounds import ActionBounds
from reciperl.recipe import load_recipe


def test_penalty_by_hand_on_the_unit_box():
    b = ActionBounds(gym.spaces.Box(-1.0, 1.0, (3,), np.float32), margin=0.1)
    mean = torch.tensor([[0.5, 1.3, -1.6], [1.1, -1.1, 0.0]])
    # row 0: 0, (1.3 − 1.1)² = 0.04, (−1.1 + 1.6)² = 0.25; row 1: on the soft bounds, 0
    assert b.loss(mean).item() == pytest.approx((0.04 + 0.25) / 2, abs=1e-6)


def test_penalty_in_half_ranges_on_an_asymmetric_box():
    b = ActionBounds(gym.spaces.Box(np.array([0.0, -2.0], np.float32), np.array([4.0, 2.0], np.float32)), margin=0.5)
    # half-ranges 2 and 2; soft boxes [−1, 5] and [−3, 3]; (6 − 5) / 2 = 0.5 and (−4 + 3) / 2 = −0.5
    assert b.loss(torch.tensor([[6.0, -4.0]])).item() == pytest.approx(0.5, abs=1e-6)
    assert b.loss(torch.tensor([[4.9, 2.9]])).item() == 0.0
    grad_mean = torch.tensor([[6.0, 0.0]], requires_grad=True)
    b.loss(grad_mean).backward()
    assert grad_mean.grad[0].tolist() == pytest.approx([2 * (6 - 5) / 4, 0.0])  # d/dμ ((μ − 5) / 2)² at 6 = 0.5


def test_refused_on_discrete_and_unbounded_spaces():
    with pytest.raises(ValueError, match="bounds_loss_coef=0"):
        ActionBounds(gym.spaces.Discrete(2), 0.1)
    with pytest.raises(ValueError, match="finite action bounds"):
        ActionBounds(gym.spaces.Box(-np.inf, np.inf, (2,), np.float32), 0.1)
    with pytest.raises(ValueError, match="bounds_loss_coef=0"):
        reciperl.train("ppo", "CartPole-v1", steps=64, seed=0, overrides={"code_level.bounds_loss_coef": 1e-3,
                                                                           "rollout.num_envs": 2, "rollout.steps_per_env": 32})


def _saturated_update(coef: float, kind: str = "ppo") -> tuple[float, float]:
    """Mean action before and after one update with zero advantages on a policy whose mean sits at +3 on [−1, 1]."""
    from reciperl.learn.learner import Learner
    from reciperl.learn.storage import Batch
    from reciperl.learn.updater import update

    torch.manual_seed(0)
    r = load_recipe(kind, overrides={"code_level.bounds_loss_coef": coef, "code_level.adv_norm": "none", "rollout.num_envs": 4,
                                     "rollout.steps_per_env": 8, "code_level.entropy_coef": 0.0})
    lr = Learner(r, gym.spaces.Box(-1.0, 1.0, (3,), np.float32), gym.spaces.Box(-1.0, 1.0, (2,), np.float32), 4)
    m = lr.model
    with torch.no_grad():
        m.actor_head.bias[:2] = 3.0  # the mean half of [mean, log_std]
    obs = torch.randn(32, 3)
    with torch.no_grad():
        params = m.dist_params(obs)
        actions = m.dist.sample(params)
        logp = m.dist.log_prob(params, actions)
    zeros = torch.zeros(32)
    batch = Batch(obs, actions, logp, params, zeros, zeros.clone(), zeros.clone())
    before = m.dist.mode(params).mean().item()
    update(m, batch, r, lr.state, None, lr)
    with torch.no_grad():
        return before, m.dist.mode(m.dist_params(obs)).mean().item()


@pytest.mark.parametrize("kind", ["ppo", "trpo"])
def test_the_penalty_pulls_a_saturated_mean_back(kind):
    """Zero advantages: without the penalty nothing moves the mean; with it, the update pulls it toward the box."""
    b0, a0 = _saturated_update(0.0, kind)
    b1, a1 = _saturated_update(1.0, kind)
    assert b0 == pytest.approx(3.0, abs=0.1) and b1 == pytest.approx(b0)
    assert a0 == pytest.approx(b0, abs=1e-6)
    assert a1 < b1 - 0.05
