"""Env errors that point the right way: a run trained on an env object, a vector env or a batched env instance as ``env=``."""

from __future__ import annotations

import gymnasium as gym
import pytest

from reciperl.envs.gym_adapter import EnvError
from reciperl.envs.native.cartpole import BatchedCartPole
from reciperl.envs.registry import check_env_id_from_checkpoint, is_known_env_id
from reciperl.learn.runner import env_factory


class MyEnv(gym.Env):
    """A custom env with no registered id (its runs record the class name)."""

    def __init__(self) -> None:
        self.inner = gym.make("CartPole-v1")
        self.observation_space, self.action_space = self.inner.observation_space, self.inner.action_space

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN201
        return self.inner.reset(seed=seed)

    def step(self, a):  # noqa: ANN001, ANN201
        return self.inner.step(a)


def test_known_ids_are_native_multiagent_and_gymnasium_ones():
    assert all(is_known_env_id(i) for i in ("CartPole-v1", "reciperl/CartPole-v1", "reciperl/Combat-v0", "Hopper-v5"))
    assert not is_known_env_id("MyEnv") and not is_known_env_id("<lambda>")


def test_a_run_of_an_env_object_asks_for_the_env_not_a_similar_gymnasium_id():
    with pytest.raises(EnvError) as e:
        check_env_id_from_checkpoint("MyEnv", "runs/x/checkpoints/last.pt")
    msg = str(e.value)
    assert "no registered environment id" in msg and "env=MyEnv()" in msg and "Did you mean" not in msg
    with pytest.raises(EnvError, match="same class or factory\\), --env"):  # no call example for a lambda's name
        check_env_id_from_checkpoint("<lambda>", "p")
    check_env_id_from_checkpoint("CartPole-v1", "p")  # a registered id passes


def test_evaluating_a_run_of_an_env_object(tmp_path):
    import reciperl
    from reciperl.learn.runner import Trainer
    from reciperl.recipe import load_recipe

    run = tmp_path / "custom"
    run.mkdir()
    t = Trainer(load_recipe("ppo", ["rollout.num_envs=1", "rollout.steps_per_env=64", "train.total_steps=64"]), MyEnv(),
                run_dir=run)
    t.learn()
    t.save()  # the run's checkpoint names the env by its class: 'MyEnv'
    with pytest.raises(EnvError, match="names the env 'MyEnv', which is no registered environment id"):
        reciperl.evaluate("custom", episodes=1, runs_dir=tmp_path)
    assert reciperl.evaluate("custom", episodes=1, runs_dir=tmp_path, env=MyEnv)["episodes"] == 1


def test_a_vector_env_as_env_is_the_training_env_at_its_own_size():
    # (tests/envs/test_vector_adapter.py checks its episodes; here: what env_factory makes of one)
    from reciperl.envs.vector_adapter import GymVectorAdapter

    for v in (gym.make_vec("CartPole-v1", num_envs=2, vectorization_mode="sync"),
              gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 3)):
        made = env_factory(v)(v.num_envs)
        assert isinstance(made, GymVectorAdapter) and made.vec is v
        made.close()
    native = gym.make_vec("CartPole-v1", num_envs=2)  # Gymnasium's own batched CartPole cannot reset one row
    try:
        with pytest.raises(EnvError, match="cannot reset one sub-env alone"):
            env_factory(native)
    finally:
        native.close()


def test_a_batched_env_instance_or_junk_as_env():
    with pytest.raises(EnvError, match=r"not an instance \(BatchedCartPole of 4\): pass env=BatchedCartPole"):
        env_factory(BatchedCartPole(4))
    with pytest.raises(EnvError, match="env= takes a Gymnasium id"):
        env_factory(3)
