"""Observation groups: actor and critic each read named slices of the one flat observation."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import reciperl
from reciperl.envs.gym_adapter import GymVecEnv
from reciperl.learn.runner import Trainer
from reciperl.recipe import load_recipe

FAST = ["rollout.num_envs=2", "rollout.steps_per_env=32", "update.epochs=1", "update.minibatches=1"]


class PrivilegedCartPole(gym.Env):
    """CartPole with a Dict observation: what the actor may see, and a privileged extra for the critic."""

    def __init__(self):
        from gymnasium.envs.classic_control import CartPoleEnv

        self.inner = CartPoleEnv()
        self.observation_space = gym.spaces.Dict({
            "sensors": gym.spaces.Box(-np.inf, np.inf, (4,), np.float32),
            "privileged": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
        })
        self.action_space = self.inner.action_space

    def _obs(self, o):
        return {"sensors": o.astype(np.float32), "privileged": np.array([o[2] * 10, o[3]], np.float32)}

    def reset(self, *, seed=None, options=None):
        o, i = self.inner.reset(seed=seed)
        return self._obs(o), i

    def step(self, a):
        o, r, te, tr, i = self.inner.step(a)
        return self._obs(o), r, te, tr, i


def test_a_dict_observation_is_flat_with_named_groups():
    v = GymVecEnv(PrivilegedCartPole(), 2)
    assert v.single_observation_space.shape == (6,)
    # gymnasium's Dict orders its keys (sorted for a plain dict): the layout follows the flattening
    assert v.obs_layout == {"privileged": slice(0, 2), "sensors": slice(2, 6)}
    o = v.reset(seed=0)
    assert torch.allclose(o[:, v.obs_layout["privileged"]][:, 0], o[:, v.obs_layout["sensors"]][:, 2] * 10)


def test_actor_and_critic_read_their_own_groups_and_the_policy_loads_with_them(tmp_path):
    over = FAST + ["network.actor_obs=sensors", "network.critic_obs=sensors,privileged", "code_level.obs_norm=true"]
    res = reciperl.train("ppo", env=PrivilegedCartPole(), steps=128, name="g", runs_dir=tmp_path, eval_episodes=2, overrides=over)
    m = res.trainer.model
    assert m.actor_trunk[0].in_features == 4 and m.critic_trunk[0].in_features == 6
    obs = torch.randn(5, 6)
    changed = obs.clone()
    changed[:, :2] += 100.0  # the privileged group: the actor must not see it, the critic must
    assert torch.equal(m.dist_params(obs), m.dist_params(changed))
    assert not torch.allclose(m.value(obs), m.value(changed))
    pol = reciperl.load(tmp_path / "g")
    assert torch.equal(pol(obs), m.act_deterministic(obs))


def test_native_env_groups():
    r = load_recipe("ppo", FAST + ["train.total_steps=64", "network.actor_obs=base", "network.critic_obs=base,spikes"])
    t = Trainer(r, "reciperl/NavSpikes-v0")
    base = t.env.obs_layout["base"]
    assert t.model.actor_trunk[0].in_features == base.stop - base.start
    t.learn()


def test_unknown_group_and_shared_trunk_with_two_inputs_are_clear_errors():
    with pytest.raises(ValueError, match="names lidar, which the observation does not have; its groups: privileged, sensors"):
        Trainer(load_recipe("ppo", FAST + ["network.actor_obs=lidar"]), PrivilegedCartPole())
    with pytest.raises(ValueError, match="network.shared=true needs actor and critic to read the same observation groups"):
        Trainer(load_recipe("ppo", FAST + ["network.shared=true", "network.actor_obs=sensors", "network.critic_obs=privileged"]),
                PrivilegedCartPole())
    with pytest.raises(ValueError, match="its groups: none"):
        Trainer(load_recipe("ppo", FAST + ["network.actor_obs=sensors"]), "CartPole-v1")
