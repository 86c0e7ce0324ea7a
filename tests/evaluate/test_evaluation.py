"""Deterministic evaluation: per-copy episode quotas, returns, lengths and the env's episode metrics."""

import gymnasium as gym
import numpy as np
import torch

from reciperl.envs.vector import VecEnv
from reciperl.evaluate.evaluation import evaluate_policy
from reciperl.nn.actor_critic import ActorCritic
from reciperl.nn.distributions import Categorical
from reciperl.recipe import load_recipe


class Countdown:
    """Copy i ends its episodes after i + 1 steps with reward 1 per step and metric ``flag`` = episode index."""

    def __init__(self, n: int) -> None:
        self.num_envs, self.device = n, torch.device("cpu")
        self.single_observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
        self.single_action_space = gym.spaces.Discrete(2)
        self.evaluation = False
        self.t = torch.zeros(n, dtype=torch.long)
        self.episode = torch.zeros(n)

    def reset(self, seed=None):
        self.t.zero_()
        self.episode.zero_()
        return torch.zeros(self.num_envs, 2)

    def step(self, actions):
        self.t += 1
        done = self.t >= torch.arange(1, self.num_envs + 1)
        info = {}
        if done.any():
            info = {"final_obs": torch.zeros(self.num_envs, 2), "done": done, "episode_return": self.t.double(),
                    "episode_length": self.t.clone(), "episode_metrics": {"flag": self.episode.clone()}}
            self.episode += done.float()
            self.t = torch.where(done, 0, self.t)
        return torch.zeros(self.num_envs, 2), torch.ones(self.num_envs), done, torch.zeros_like(done), info

    def state_dict(self):
        return {"supported": False}

    def load_state_dict(self, state):
        return False

    def close(self):
        pass


def test_quotas_returns_and_episode_metrics_over_the_counted_episodes_only():
    r = load_recipe("ppo")
    model = ActorCritic(2, Categorical(2), r.network, r.noise, r.code_level)
    env = Countdown(3)
    assert isinstance(env, VecEnv)
    ev = evaluate_policy(model, env, episodes=7, seed=0)  # quotas 3, 2, 2
    assert env.evaluation is True
    assert ev["episodes"] == 7 and sorted(ev["returns"]) == [1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0]
    assert ev["mean_length"] == np.mean([1, 1, 1, 2, 2, 3, 3])
    # copy 0 counts its episodes 0, 1, 2; copies 1 and 2 their episodes 0, 1 (later ones are not counted)
    assert ev["metrics"] == {"flag": np.mean([0, 1, 2, 0, 1, 0, 1])}
