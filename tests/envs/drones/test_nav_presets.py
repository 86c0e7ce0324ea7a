"""The thesis's navigation presets: one shared trunk with policy and value heads, normalisers, eq. 4.2 observation;
the CPU preset nav-lidar-ppo with separate networks."""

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


def test_the_camera_preset_shares_the_trunk_too():
    over = dict(TINY)
    over.update({"rollout.num_envs": 2, "train.total_steps": 8, "network.hidden": (16,)})  # the rendering is the costly part
    t = Trainer(load_recipe("thesis-nav-camera-ppo", over), "reciperl/NavSpikesCamera-v0")
    m = t.model
    assert m.shared and m.critic_trunk is None and m.value_norm is not None
    assert t.env.cfg.observation == "thesis"
    first = m.actor_trunk[0]
    assert isinstance(first, ImageEncoder) and first.block.name == "camera" and first.block.start == 19
    assert m.critic_head.in_features == m.actor_head.in_features
    t.learn()


def test_the_cpu_preset_has_separate_networks_on_the_thesis_observation():
    # nav-lidar-ppo departs from the thesis's shared trunk: with it every run settled into hovering
    # (BENCHMARKS.md, "Longer runs, more ablations"); separate networks, no value normalisation
    r = load_recipe("nav-lidar-ppo", TINY)
    assert not r.network.shared and not r.code_level.value_norm and r.code_level.obs_norm
    t = Trainer(r, "reciperl/NavSpikesLidar-v0")
    m = t.model
    assert not m.shared and m.critic_trunk is not None and m.value_norm is None
    assert t.env.cfg.observation == "thesis"
    for trunk in (m.actor_trunk, m.critic_trunk):  # flat: each MLP reads the 19 + 144 values
        assert isinstance(trunk[0], nn.Linear) and trunk[0].in_features == 163
        assert [x.out_features for x in _linears(trunk)] == [256, 128, 64]
    assert load_recipe("nav-lidar-ppo").train.total_steps == 20_000_000
    t.learn()


def test_the_curriculum_preset_is_the_cpu_preset_with_the_progress_term_and_the_crash_curriculum():
    r, base = load_recipe("nav-lidar-curriculum-ppo", TINY), load_recipe("nav-lidar-ppo", TINY)
    assert r.network == base.network and r.code_level == base.code_level and r.lr == base.lr and r.noise == base.noise
    assert dict(r.env) == {"observation": "thesis", "progress_reward_scale": 1.0, "crash_penalty_final": -40.0,
                           "crash_penalty_ramp_start": 8_000_000, "crash_penalty_ramp_steps": 8_000_000}
    assert load_recipe("nav-lidar-curriculum-ppo").train.total_steps == 30_000_000
    t = Trainer(r, "reciperl/NavSpikesLidar-v0")
    env = t.env
    assert env.cfg.progress_reward_scale == 1.0
    assert [env.crash_penalty_at(x) for x in (0, 8_000_000, 12_000_000, 16_000_000, 30_000_000)] == [-10.0, -10.0, -25.0, -40.0, -40.0]
    t.learn()
    assert env.env_steps == 32  # the curriculum's clock: the training env's own steps


def test_the_distillation_teacher_is_the_cpu_preset_on_the_privileged_observation():
    r, base = load_recipe("nav-teacher-ppo", TINY), load_recipe("nav-lidar-ppo", TINY)
    assert r.network == base.network and r.code_level == base.code_level and r.lr == base.lr
    assert load_recipe("nav-teacher-ppo").train.total_steps == 30_000_000
    t = Trainer(r, "reciperl/NavSpikes-v0")
    # base + the 8 nearest spikes: exactly the privileged group of reciperl/NavSpikesDistill-v0, which it labels
    assert t.env.obs_layout["spikes"] == slice(19, 43) and t.model.actor_trunk[0].in_features == 43
