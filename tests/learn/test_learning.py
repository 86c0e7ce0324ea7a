"""Learning tests: every algorithm must *reach* a return, not just run."""

import pytest

import reciperl

# (preset, steps): each reaches a deterministic eval return >= 475 on CartPole-v1 within its budget
CARTPOLE_BUDGETS = [
    ("reinforce", 100_000),
    ("a2c", 100_000),
    ("iwpg", 100_000),
    ("esc", 100_000),
    ("npg", 100_000),
    ("trpo", 100_000),
    ("ppo", 60_000),
]


@pytest.mark.parametrize("name, steps", CARTPOLE_BUDGETS)
def test_reaches_475_on_cartpole(name, steps):
    res = reciperl.train(name, env="CartPole-v1", steps=steps, seed=0, runs_dir=None, eval_episodes=10)
    assert res.eval["mean_return"] >= 475, res.eval


@pytest.mark.slow
def test_ppo_learns_pendulum():
    res = reciperl.train("ppo", env="Pendulum-v1", steps=150_000, seed=0, runs_dir=None, eval_episodes=10,
                         overrides=["rollout.num_envs=8", "rollout.steps_per_env=512", "lr.lr=1e-3", "code_level.reward_scale=true",
                                    "update.minibatches=16"])
    assert res.eval["mean_return"] >= -400, res.eval


@pytest.mark.slow
@pytest.mark.parametrize("name", ["reinforce", "a2c", "iwpg", "esc", "npg", "trpo", "ppo", "ppo-kl"])
def test_second_seed_reaches_475(name):
    steps = 200_000 if name == "ppo-kl" else 100_000
    res = reciperl.train(name, env="CartPole-v1", steps=steps, seed=1, runs_dir=None, eval_episodes=10)
    assert res.eval["mean_return"] >= 475, res.eval


def test_hopper_smoke():
    pytest.importorskip("mujoco")
    res = reciperl.train("ppo", env="Hopper-v5", steps=2048, seed=0, runs_dir=None, eval_episodes=2,
                         overrides=["rollout.num_envs=2", "rollout.steps_per_env=512"])
    assert res.steps == 2048 and res.eval["episodes"] == 2
    import math

    assert math.isfinite(res.eval["mean_return"])
