"""The thesis's navigation presets: one shared trunk with policy and value heads, normalisers, eq. 4.2 observation."""

import pytest
import torch
from torch import nn

from reciperl.learn.runner import Trainer
from reciperl.nn.encoders import ImageEncoder
from reciperl.recipe import load_recipe

TINY = {"rollout.num_envs": 8, "rollout.steps_per_env": 4, "train.total_steps": 32, "update.epochs": 1,
        "update.minibatches": 1, "train.eval_episodes": 1}


def _linears(trunk):
    return [m for m in trunk if isinstance(m, nn.Linear)]


def test_thesis_nav_ppo_is_one_cnn_trunk_with_two_heads():
    r = load_recipe("thesis-nav-ppo", TINY)
    assert r.network.shared and r.code_level.value_norm and r.code_level.obs_norm
    assert dict(r.env) == {"observation": "thesis"}
    t = Trainer(r, "reciperl/NavSpikesLidar-v0")
    assert t.env.cfg.observation == "thesis" and t.env.obs_layout["lidar"] == slice(19, 163)
    m = t.model
    assert m.shared and m.critic_trunk is None  # one trunk ...
    enc = m.actor_trunk[0]
    assert isinstance(enc, ImageEncoder) and enc.block.name == "lidar" and enc.block.start == 19
    assert [c.out_channels for c in enc.cnn if isinstance(c, nn.Conv2d)] == [32, 64, 64]
    assert [(x.in_features, x.out_features) for x in _linears(m.actor_trunk)] == [(enc.out_dim, 512), (512, 256), (256, 128)]
    # ... and two heads on its 128 features: the Gaussian mean (4 actions) and the value
    assert (m.actor_head.in_features, m.actor_head.out_features) == (128, 4)
    assert (m.critic_head.in_features, m.critic_head.out_features) == (128, 1)
    assert m.value_norm is not None and m.obs_norm is not None
    before = [p.detach().clone() for p in m.actor_trunk.parameters()]
    t.learn()  # one short iteration: builds, collects, updates
    assert all(not torch.equal(a, p) for a, p in zip(before, m.actor_trunk.parameters()))
    # the value alone reaches the shared trunk, down to the first convolution
    for p in m.parameters():
        p.grad = None
    m.value_raw(torch.randn(3, 163)).sum().backward()
    assert enc.cnn[0].weight.grad is not None and enc.cnn[0].weight.grad.abs().sum() > 0
    assert m.actor_head.weight.grad is None


@pytest.mark.parametrize("preset,env_id,block", [("nav-lidar-ppo", "reciperl/NavSpikesLidar-v0", None),
                                                 ("thesis-nav-camera-ppo", "reciperl/NavSpikesCamera-v0", "camera")])
def test_the_derived_presets_share_the_trunk_too(preset, env_id, block):
    over = dict(TINY)
    if block == "camera":  # the rendering is the costly part: 2 envs
        over.update({"rollout.num_envs": 2, "train.total_steps": 8, "network.hidden": (16,)})
    t = Trainer(load_recipe(preset, over), env_id)
    m = t.model
    assert m.shared and m.critic_trunk is None and m.value_norm is not None
    assert t.env.cfg.observation == "thesis"
    first = m.actor_trunk[0]
    if block is None:  # flat: the MLP reads the 19 + 144 values
        assert isinstance(first, nn.Linear) and first.in_features == 163
        assert [x.out_features for x in _linears(m.actor_trunk)] == [256, 128, 64]
    else:
        assert isinstance(first, ImageEncoder) and first.block.name == block and first.block.start == 19
    assert m.critic_head.in_features == m.actor_head.in_features
    t.learn()
