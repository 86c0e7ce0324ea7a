"""The Learner on its own: a hand-written loop over it is exactly what the Runner does."""

import gymnasium as gym
import pytest
import torch

from reciperl.envs.native.cartpole import BatchedCartPole
from reciperl.learn.callbacks import Callback
from reciperl.learn.learner import Learner
from reciperl.learn.runner import Trainer
from reciperl.recipe import load_recipe

R = ["rollout.num_envs=4", "rollout.steps_per_env=32", "update.epochs=2", "update.minibatches=2", "train.total_steps=256",
     "code_level.obs_norm=true", "code_level.reward_scale=true"]


def test_a_hand_written_loop_over_a_learner_equals_the_trainer():
    r = load_recipe("ppo", R)
    trainer = Trainer(r, "reciperl/CartPole-v1", seed=3)
    trainer.learn()

    torch.manual_seed(3)  # what Trainer does for the process (the learner has its own generator)
    env = BatchedCartPole(4)
    learner = Learner(r, env.single_observation_space, env.single_action_space, 4, seed=3)
    steps = []

    class Count(Callback):
        def on_optimizer_step(self, event):
            steps.append(event.which)

    obs = env.reset(seed=3)
    for it in range(2):
        learner.apply_schedules(it / 2)
        for _ in range(learner.steps_per_env):
            a = learner.act(obs)
            obs, rew, term, trunc, info = env.step(a)
            learner.observe(rew, term, trunc, info.get("final_obs"))
        learner.finish_rollout(obs)
        learner.update([Count()])  # a plain list of callbacks works too
    assert steps == ["policy"] * 8
    for k, v in trainer.model.state_dict().items():
        assert torch.equal(v, learner.model.state_dict()[k]), k


def test_learner_state_round_trips():
    r = load_recipe("ppo", R)
    env = BatchedCartPole(4)
    a = Learner(r, env.single_observation_space, env.single_action_space, 4, seed=0)
    b = Learner(r, env.single_observation_space, env.single_action_space, 4, seed=9)
    b.load_state_dict(a.state_dict())
    obs = env.reset(seed=0)
    assert torch.equal(a.act(obs), b.act(obs))  # same weights, same generator state


def test_misuse_is_a_clear_error():
    r = load_recipe("ppo", R)
    env = BatchedCartPole(4)
    learner = Learner(r, env.single_observation_space, env.single_action_space, 4)
    with pytest.raises(RuntimeError, match="call act"):
        learner.observe(torch.zeros(4), torch.zeros(4, dtype=torch.bool), torch.zeros(4, dtype=torch.bool))
    with pytest.raises(RuntimeError, match="after 0 of 32 steps"):
        learner.finish_rollout(env.reset(seed=0))
    with pytest.raises(ValueError, match=r"Discrete, MultiDiscrete \(1-D\), MultiBinary \(1-D\) and 1-D Box are supported"):
        Learner(r, env.single_observation_space, gym.spaces.Tuple((gym.spaces.Discrete(2), gym.spaces.Discrete(3))), 4)
