"""The env's global state as the ``state`` observation group (a centralised critic, as in MAPPO)."""

import numpy as np
import pytest
import torch

import reciperl
from reciperl.envs.state_obs import WithState
from reciperl.io.rundir import checkpoint_path
from reciperl.learn.runner import Trainer
from reciperl.recipe import load_recipe

FAST = ["rollout.num_envs=4", "rollout.steps_per_env=16", "update.epochs=1", "update.minibatches=2", "train.total_steps=128",
        "code_level.obs_norm=true", "env.episode_length_s=0.2",  # 10-step episodes: truncations in every rollout
        "env.observation=egocentric"]  # the actor's own 21-value view (the default is the 35-value global state)
MAPPO = ["network.actor_obs=obs", "network.critic_obs=state"]


def test_actor_on_its_observation_critic_on_the_global_state(tmp_path):
    t = Trainer(load_recipe("ppo", FAST + MAPPO), "reciperl/CombatDefender-v0", run_dir=tmp_path / "run")
    assert isinstance(t.env, WithState) and t.env.obs_layout["state"] == slice(21, 56)
    assert t.model.actor_trunk[0].in_features == 21 and t.model.critic_trunk[0].in_features == 35
    s = t.collect()
    # a truncated step bootstraps from V(final observation with the final global state)
    idx = s.truncated.nonzero()
    assert len(idx) > 0
    ti, ni = idx[0].tolist()
    assert s.final_obs.shape[-1] == 56
    assert torch.allclose(s.next_values[ti, ni], t.model.value(s.final_obs[ti, ni][None])[0])
    t.learn()
    pol = reciperl.load(tmp_path / "run")
    plain = np.zeros(21, np.float32)  # the actor reads no state: the plain observation is enough to act
    assert pol.predict(plain)[0].shape == (4,)
    assert torch.equal(pol(torch.zeros(3, 56)), pol(torch.zeros(3, 21)))
    resumed = Trainer.from_checkpoint(checkpoint_path(tmp_path / "run"))
    assert resumed.model.critic_trunk[0].in_features == 35
    ev = reciperl.evaluate(tmp_path / "run", episodes=2)
    assert ev["episodes"] == 2


def test_an_actor_that_reads_the_state_needs_it_to_act(tmp_path):
    t = Trainer(load_recipe("ppo", FAST + ["network.actor_obs=obs,state"]), "reciperl/CombatDefender-v0", run_dir=tmp_path)
    t.learn()
    pol = reciperl.load(tmp_path)
    with pytest.raises(ValueError, match="must have 56 values"):
        pol.predict(np.zeros(21, np.float32))


def test_an_env_without_a_global_state_is_a_clear_error():
    with pytest.raises(ValueError, match="has no global state"):
        Trainer(load_recipe("ppo", ["rollout.num_envs=2", "network.critic_obs=state"]), "reciperl/CartPole-v1")
