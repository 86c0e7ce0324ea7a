"""Deterministic evaluation: per-copy episode quotas, returns, lengths and the env's episode metrics;
one seed per episode, the random policy, Gymnasium copies seeded from a list."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from reciperl.envs.gym_adapter import GymVecEnv
from reciperl.envs.vector import VecEnv
from reciperl.evaluate.evaluation import RandomPolicy, evaluate_policy
from reciperl.evaluate.seeded import SeedListGymVecEnv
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


class Seeded(Countdown):
    """Countdown whose episodes last ``seed % 5 + 1`` steps (episode k of copy i after reset(seed=s): s % 5 + 1)."""

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.resets: list = []
        self.limit = torch.ones(n, dtype=torch.long)

    def reset(self, seed=None):
        self.resets.append(seed)
        seeds = [seed] if isinstance(seed, int) else list(seed)
        self.limit = torch.tensor([s % 5 + 1 for s in seeds])
        return super().reset(seed)

    def step(self, actions):
        self.t += 1
        done = self.t >= self.limit
        info = {}
        if done.any():
            info = {"final_obs": torch.zeros(self.num_envs, 2), "done": done, "episode_return": self.t.double(),
                    "episode_length": self.t.clone()}
            self.t = torch.where(done, 0, self.t)
        return torch.zeros(self.num_envs, 2), torch.ones(self.num_envs), done, torch.zeros_like(done), info


def _zeros(obs):
    return torch.zeros(obs.shape[0], dtype=torch.long)


def test_one_seed_per_episode_together_or_one_after_another():
    policy = _zeros
    seeds = [4, 0, 2]
    together = Seeded(3)
    ev = evaluate_policy(policy, together, 3, seeds)
    assert together.resets == [seeds]  # one reset, one seed per copy
    assert ev["returns"] == [5.0, 1.0, 3.0] and ev["lengths"] == [5, 1, 3]  # in the seeds' order, not the finishing one
    apart = Seeded(1)
    ev1 = evaluate_policy(policy, apart, 3, seeds)
    assert apart.resets == seeds and ev1["returns"] == ev["returns"] and ev1["lengths"] == ev["lengths"]
    assert "lengths" not in evaluate_policy(policy, Seeded(3), 3, 0)  # an int seed: the fields as before
    with pytest.raises(ValueError, match="one seed per episode: got 2 seeds for 3 episodes"):
        evaluate_policy(policy, Seeded(3), 3, [1, 2])
    with pytest.raises(ValueError, match="one env copy per episode or a single copy"):
        evaluate_policy(policy, Seeded(2), 3, [1, 2, 3])


def test_random_policy_is_one_seeded_stream_of_its_own():
    space = gym.spaces.Discrete(3)
    a, b = RandomPolicy(space, 5), RandomPolicy(space, 5)
    obs = torch.zeros(4, 2)
    assert torch.equal(a(obs), b(obs)) and a(obs).shape == (4,)
    space.seed(0)
    space.sample()  # the space it was given is not its stream
    ref = gym.spaces.Discrete(3)
    ref.seed(5)
    draws = [int(ref.sample()) for _ in range(12)]
    c = RandomPolicy(space, 5)
    assert [int(x) for _ in range(3) for x in c(obs)] == draws
    box = RandomPolicy(gym.spaces.Box(-1, 1, (2,), np.float32), 0)(torch.zeros(3, 4))
    assert box.shape == (3, 2) and box.dtype == torch.float32 and (box.abs() <= 1).all()


def test_seed_list_gym_copies_reset_as_gymnasium_and_step_as_the_adapter():
    seeds = [1, 573147844013817084101]
    env = SeedListGymVecEnv("CartPole-v1", 2)
    obs = env.reset(seed=seeds)
    for i, s in enumerate(seeds):
        assert np.array_equal(obs[i].numpy(), gym.make("CartPole-v1").reset(seed=s)[0])
    assert torch.equal(env.reset(seed=3), GymVecEnv("CartPole-v1", 2).reset(seed=3))  # an int: the adapter's seeding
    with pytest.raises(ValueError, match="one seed per env"):
        env.reset(seed=[1, 2, 3])
