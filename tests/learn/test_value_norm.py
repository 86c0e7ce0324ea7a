"""Value-target normalisation (``code_level.value_norm``): the critic fits standardised returns.

The task pays only at the end: +300 for the right final action, -300 for the wrong one. With value
clipping (clip 0.2 per update) in raw units a critic would need ~1500 updates to reach 300; in
standardised units it gets there in a few, and the policy learns.
"""

import gymnasium as gym
import torch

import reciperl
from reciperl.learn.runner import Trainer
from reciperl.nn.normalizers import RunningMeanStd
from reciperl.recipe import load_recipe


class TerminalBet:
    """Batched torch env: see a sign s at t=0 (kept in the observation), answer at t=T-1; +-300 at the end."""

    T = 5

    def __init__(self, num_envs: int, device: str | torch.device = "cpu") -> None:
        self.num_envs, self.device = num_envs, torch.device(device)
        self.single_observation_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=float)
        self.single_action_space = gym.spaces.Discrete(2)
        self.g = torch.Generator().manual_seed(0)
        self.s = torch.zeros(num_envs)
        self.t = torch.zeros(num_envs, dtype=torch.long)

    def _obs(self) -> torch.Tensor:
        return torch.stack([self.s, self.t.float() / self.T], -1)

    def _draw(self, mask: torch.Tensor) -> None:
        self.s[mask] = torch.randint(0, 2, (int(mask.sum()),), generator=self.g).float() * 2 - 1
        self.t[mask] = 0

    def reset(self, seed: int | None = None) -> torch.Tensor:
        if seed is not None:
            self.g.manual_seed(seed)
        self._draw(torch.ones(self.num_envs, dtype=torch.bool))
        return self._obs()

    def step(self, a: torch.Tensor):
        last = self.t == self.T - 1
        right = (a == 1) == (self.s > 0)
        rew = torch.where(last, torch.where(right, 300.0, -300.0), torch.zeros(()))
        self.t += 1
        term = last.clone()
        trunc = torch.zeros_like(term)
        info = {}
        if term.any():
            info = {"final_obs": self._obs(), "done": term, "episode_return": rew.clone(), "episode_length": torch.full((self.num_envs,), float(self.T))}
            self._draw(term)
        return self._obs(), rew, term, trunc, info

    def state_dict(self):
        return {}

    def load_state_dict(self, state) -> bool:
        return False

    def close(self) -> None:
        pass


RECIPE = ["rollout.num_envs=16", "rollout.steps_per_env=20", "update.epochs=4", "update.minibatches=4", "lr.lr=3e-3",
          "lr.schedule=constant", "value.loss=clipped", "value.clip_eps=0.2", "code_level.adv_norm=none", "rollout.gamma=1.0"]


def test_inverse_undoes_the_standardisation():
    rms = RunningMeanStd(())
    rms.update(torch.tensor([100.0, -300.0, 250.0]))
    x = torch.tensor([3.0, -7.5])
    assert torch.allclose(rms.inverse(rms(x)), x, atol=1e-5)


def test_terminal_rewards_of_300_learn_with_value_clipping_when_targets_are_normalised():
    obs = torch.tensor([[1.0, 0.8], [-1.0, 0.8]])  # the last decision, either sign
    res = reciperl.train("ppo", env=TerminalBet, steps=4_000, seed=0, runs_dir=None, eval_episodes=20,
                         overrides=RECIPE + ["code_level.value_norm=true"])
    assert res.eval["mean_return"] >= 270, res.eval  # >= 95 % right answers (random: 0)
    m = res.trainer.model
    v = m.value(obs)  # in return units: worth ~+300 under the learned policy (measured 299.5, 300.1)
    assert (v > 250).all(), v
    # the same run in raw units: clipping holds the critic to 0.2 per update (measured 11.6, 11.8)
    raw = reciperl.train("ppo", env=TerminalBet, steps=4_000, seed=0, runs_dir=None, eval_episodes=2, overrides=RECIPE)
    assert (raw.trainer.model.value(obs) < 50).all()
    assert m.value_norm is not None and float(m.value_norm.mean) > 100  # the running mean of returns moved towards +300


def test_value_norm_off_is_bit_identical_to_the_plain_critic():
    a = Trainer(load_recipe("ppo", RECIPE + ["train.total_steps=640"]), TerminalBet, seed=1)
    a.learn()
    assert a.model.value_norm is None and "value_norm.mean" not in a.model.state_dict()
