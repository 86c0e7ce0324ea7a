"""Learning tests: every algorithm must *reach* a return, not just run."""

import pytest

import reciperl

# Fast learning checks on the batched CartPole twin (reciperl/CartPole-v1: Gymnasium's CartPole-v1
# step for step, without the per-env Python loop). (preset, steps, overrides): each reaches a
# deterministic eval return >= 475 at seed 0 within its budget (1.5-3.5 s each on 2 cores). Measured
# over seeds 0-2 with these settings: 3/3 for reinforce, a2c, esc, npg and trpo; 2/3 for iwpg, ppo and
# ppo-kl (the slow suite checks the presets' second seeds on Gymnasium's CartPole-v1).
_SLOW = pytest.mark.slow  # the fast suite keeps a2c and ppo; the others run in make test-slow (suite budget)
TWIN = [
    pytest.param("reinforce", 40_000, ["rollout.num_envs=16", "rollout.steps_per_env=256", "lr.lr=5e-3"], marks=_SLOW),
    ("a2c", 40_000, ["rollout.num_envs=16", "rollout.steps_per_env=64"]),
    pytest.param("iwpg", 40_000, ["rollout.num_envs=16", "rollout.steps_per_env=128", "update.epochs=5", "lr.lr=2e-3"],
                 marks=_SLOW),
    pytest.param("esc", 30_000, ["rollout.num_envs=16", "rollout.steps_per_env=128", "update.epochs=40"], marks=_SLOW),
    pytest.param("npg", 50_000, ["rollout.num_envs=16", "rollout.steps_per_env=128", "trust_region.delta=0.02"],
                 marks=_SLOW),
    pytest.param("trpo", 35_000, ["rollout.num_envs=16", "rollout.steps_per_env=128"], marks=_SLOW),
    ("ppo", 40_000, ["lr.lr=1e-3", "rollout.num_envs=16", "rollout.steps_per_env=128"]),
    pytest.param("ppo-kl", 40_000, ["lr.lr=1e-3", "objective.kl_target=0.03", "rollout.num_envs=16",
                                    "rollout.steps_per_env=128"], marks=_SLOW),
]

# The presets as they are on Gymnasium's CartPole-v1 (slow suite). PPO's preset learning rate
# (3e-4) is the MuJoCo default; CartPole wants 1e-3. Measured at seeds 0-2: ppo at 1e-3 reaches 500 on
# all three within 1.5e5 steps (seed 2 is at 185 after 1e5), ppo-kl within 2e5 (seed 1: 353 after 1.5e5).
CARTPOLE = [
    ("reinforce", 100_000, []),
    ("a2c", 100_000, []),
    ("iwpg", 100_000, []),
    ("esc", 100_000, []),
    ("npg", 100_000, []),
    ("trpo", 100_000, []),
    ("ppo", 150_000, ["lr.lr=1e-3"]),
    ("ppo-kl", 200_000, ["lr.lr=1e-3", "objective.kl_target=0.02"]),
]


@pytest.mark.parametrize("name, steps, overrides", TWIN)
def test_reaches_475_on_the_cartpole_twin(name, steps, overrides):
    res = reciperl.train(name, env="reciperl/CartPole-v1", steps=steps, seed=0, runs_dir=None, eval_episodes=10, overrides=overrides)
    assert res.eval["mean_return"] >= 475, res.eval


@pytest.mark.slow
@pytest.mark.parametrize("name, steps, overrides", CARTPOLE)
def test_reaches_475_on_cartpole(name, steps, overrides):
    res = reciperl.train(name, env="CartPole-v1", steps=steps, seed=0, runs_dir=None, eval_episodes=10, overrides=overrides)
    assert res.eval["mean_return"] >= 475, res.eval


@pytest.mark.slow
def test_ppo_learns_pendulum():
    # Pendulum's usual settings (RL Zoo): gamma 0.9, 4 x 1024 rollouts, lr 1e-3 (measured: -171 at seed 0)
    res = reciperl.train("ppo", env="Pendulum-v1", steps=150_000, seed=0, runs_dir=None, eval_episodes=10,
                         overrides=["rollout.gamma=0.9", "lr.lr=1e-3", "rollout.num_envs=4", "rollout.steps_per_env=1024",
                                    "update.minibatches=64"])
    assert res.eval["mean_return"] >= -300, res.eval  # a random policy scores about -1200


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("name, steps, overrides", CARTPOLE)
def test_other_seeds_reach_475(name, steps, overrides, seed):
    res = reciperl.train(name, env="CartPole-v1", steps=steps, seed=seed, runs_dir=None, eval_episodes=10, overrides=overrides)
    assert res.eval["mean_return"] >= 475, res.eval


def test_hopper_smoke():
    pytest.importorskip("mujoco")
    res = reciperl.train("ppo", env="Hopper-v5", steps=2048, seed=0, runs_dir=None, eval_episodes=2,
                         overrides=["rollout.num_envs=2", "rollout.steps_per_env=512"])
    assert res.steps == 2048 and res.eval["episodes"] == 2
    import math

    assert math.isfinite(res.eval["mean_return"])
