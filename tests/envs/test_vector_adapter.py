"""A Gymnasium vector env behind the VecEnv protocol: in every autoreset mode, exactly the episodes of GymVecEnv."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

import reciperl
from reciperl.envs.gym_adapter import EnvError, GymVecEnv
from reciperl.envs.vector_adapter import GymVectorAdapter, vector_env_factory
from reciperl.learn.runner import env_factory, env_name
from reciperl_test_data import CoinEnv

N = 4


def _cartpole() -> gym.Env:
    return gym.make("CartPole-v1")


def _trajectory(env, actions: list[torch.Tensor], seed: int = 3) -> list:
    out = [env.reset(seed=seed)]
    for a in actions:
        out.append(env.step(a))
    env.close()
    return out


def _assert_same(ref: list, got: list) -> int:
    """Every step equal (obs, reward, terminated, truncated and every info key); returns the episodes ended."""
    assert torch.equal(ref[0], got[0])
    ended = 0
    for t, (r, g) in enumerate(zip(ref[1:], got[1:])):
        for a, b in zip(r[:4], g[:4]):
            assert torch.equal(a, b), t
        assert r[4].keys() == g[4].keys(), t
        for k in ("final_obs", "done", "episode_return", "episode_length"):
            if k in r[4]:
                assert torch.equal(r[4][k], g[4][k]), (t, k)
        if "done" in r[4]:
            ended += int(r[4]["done"].sum())
    return ended


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
@pytest.mark.parametrize("cls", [SyncVectorEnv, AsyncVectorEnv])
def test_every_autoreset_mode_gives_exactly_the_unvectorised_episodes(cls, mode):
    rng = np.random.default_rng(0)
    actions = [torch.as_tensor(rng.integers(0, 2, N)) for _ in range(150)]  # random CartPole ends in ~20 steps
    ref = _trajectory(GymVecEnv(_cartpole, N), actions)
    adapter = GymVectorAdapter(cls([_cartpole] * N, autoreset_mode=mode))
    assert adapter.num_envs == N and adapter.env_id == "CartPole-v1" and adapter.obs_shape == (4,)
    assert _assert_same(ref, _trajectory(adapter, actions)) >= 20  # several episode ends in every sub-env


class _DictObs(gym.ObservationWrapper):
    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        box = env.observation_space
        self.observation_space = gym.spaces.Dict({"pos": gym.spaces.Box(box.low[:2], box.high[:2]),
                                                  "vel": gym.spaces.Box(box.low[2:], box.high[2:])})

    def observation(self, o):
        return {"pos": o[:2], "vel": o[2:]}


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_dict_observations_are_flattened_with_their_layout(mode):
    rng = np.random.default_rng(1)
    actions = [torch.as_tensor(rng.integers(0, 2, 2)) for _ in range(60)]
    make = lambda: _DictObs(_cartpole())  # noqa: E731
    ref_env = GymVecEnv(make, 2)
    adapter = GymVectorAdapter(SyncVectorEnv([make] * 2, autoreset_mode=mode))
    assert adapter.obs_layout == ref_env.obs_layout == {"pos": slice(0, 2), "vel": slice(2, 4)}
    assert adapter.single_observation_space == ref_env.single_observation_space
    assert _assert_same(_trajectory(ref_env, actions), _trajectory(adapter, actions)) > 0


def test_box_actions_are_clipped_and_match_gym_vec_env():
    actions = [torch.full((2, 1), 5.0 * (-1) ** t) for t in range(210)]  # outside [-2, 2]; Pendulum truncates at 200
    ref = _trajectory(GymVecEnv("Pendulum-v1", 2), actions)
    got = _trajectory(GymVectorAdapter(gym.make_vec("Pendulum-v1", num_envs=2, vectorization_mode="sync")), actions)
    assert _assert_same(ref, got) == 2


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_is_success_becomes_an_episode_metric(mode):
    adapter = GymVectorAdapter(SyncVectorEnv([CoinEnv] * 3, autoreset_mode=mode))
    adapter.reset(seed=0)
    *_, info = adapter.step(torch.tensor([1, 0, 1]))
    assert info["episode_metrics"]["is_success"].tolist() == [1.0, 0.0, 1.0]


def test_the_state_cannot_be_saved_and_a_resume_resets():
    adapter = GymVectorAdapter(SyncVectorEnv([_cartpole] * 2))
    assert adapter.state_dict() == {"supported": False}
    with pytest.warns(UserWarning, match="cannot be restored exactly"):
        assert adapter.load_state_dict(adapter.state_dict()) is False
    adapter.close()


def test_unusable_vector_envs_are_one_clear_line():
    native = gym.make_vec("CartPole-v1", num_envs=2)  # Gymnasium's CartPoleVectorEnv: a reset resets every row
    with pytest.raises(EnvError, match="cannot reset one sub-env alone.*vectorization_mode='sync'") as e:
        env_factory(native)
    assert "\n" not in str(e.value)
    native.close()
    no_shm = AsyncVectorEnv([_cartpole] * 2, shared_memory=False)  # its workers keep a pending auto-reset
    try:
        with pytest.raises(EnvError, match="shared_memory=False skips an action.*shared_memory=True"):
            GymVectorAdapter(no_shm)
        no_shm_same = GymVectorAdapter(AsyncVectorEnv([_cartpole] * 2, shared_memory=False,
                                                      autoreset_mode=AutoresetMode.SAME_STEP))
        no_shm_same.close()  # SAME_STEP needs no masked reset
    finally:
        no_shm.close()
    from reciperl_test_data import DictActionEnv

    with pytest.raises(EnvError, match="action space Dict.*is not supported"):
        GymVectorAdapter(SyncVectorEnv([DictActionEnv]))


def test_the_training_env_is_the_instance_once_and_evaluation_gets_copies():
    vec = SyncVectorEnv([_cartpole] * 3)
    make = vector_env_factory(vec)
    with pytest.raises(EnvError, match=r"vector env of 3 sub-envs but rollout.num_envs is 8: set rollout.num_envs=3 "
                                        r"\(--set rollout.num_envs=3, or overrides=\['rollout.num_envs=3'\]\)"):
        make(8)
    train = make(3)
    assert isinstance(train, GymVectorAdapter) and train.vec is vec
    again = make(3)  # a second training-size request: fresh copies, not the stepped instance
    assert isinstance(again, GymVecEnv) and again.num_envs == 3
    evaluation = make(8)
    assert isinstance(evaluation, GymVecEnv) and evaluation.num_envs == 8
    other = vector_env_factory(vec)(3)  # another factory over the same instance (a warm start's second phase)
    assert isinstance(other, GymVecEnv) and other.env_id == "CartPole-v1"
    for e in (train, again, evaluation, other):
        e.close()
    assert env_name(gym.make_vec("CartPole-v1", num_envs=2, vectorization_mode="sync")) == "CartPole-v1"
    assert env_name(AsyncVectorEnv([_cartpole] * 2)) == "CartPole-v1"  # the sub-env's registered id


def test_a_mismatched_num_envs_refuses_the_run_in_one_line(tmp_path):
    vec = gym.make_vec("CartPole-v1", num_envs=4, vectorization_mode="sync")
    with pytest.raises(EnvError, match="rollout.num_envs=4") as e:
        reciperl.train("ppo", env=vec, steps=64, runs_dir=tmp_path, overrides=["rollout.num_envs=2"])
    assert "\n" not in str(e.value) and not any(tmp_path.iterdir())  # refused before anything was written
    vec.close()


def test_ppo_learns_cartpole_from_a_vector_env_and_the_run_evaluates(tmp_path):
    # CartPole's PPO budget (lr 1e-3, 8 x 128 rollouts): 500 at seed 0 after 20k steps (about 6 s on one core)
    vec = gym.make_vec("CartPole-v1", num_envs=8, vectorization_mode="sync")
    res = reciperl.train("ppo", env=vec, steps=20_000, seed=0, runs_dir=tmp_path, name="vec", eval_episodes=5,
                         overrides=["lr.lr=1e-3", "rollout.num_envs=8", "rollout.steps_per_env=128"])
    assert res.eval["mean_return"] >= 300, res.eval  # a random policy scores about 20
    ev = reciperl.evaluate(res.run_dir, episodes=3)  # the checkpoint names the env by its id: CartPole-v1
    assert ev["episodes"] == 3 and ev["mean_return"] >= 300
    on_vec = reciperl.evaluate(res.run_dir, episodes=2, env=gym.make_vec("CartPole-v1", num_envs=8,
                                                                          vectorization_mode="sync"))
    assert on_vec["episodes"] == 2


def test_a_native_same_step_vector_env_trains_and_evaluates_on_batched_copies():
    from reciperl.envs.native.cartpole import BatchedCartPole

    vec = gym.make_vec("reciperl/CartPole-v1", num_envs=4)  # reciperl's numpy view of its batched twin: SAME_STEP
    make = env_factory(vec)
    train = make(4)
    assert isinstance(train, GymVectorAdapter) and train.env_id == "reciperl/CartPole-v1"
    train.reset(seed=0)
    ended = 0
    for _ in range(40):  # always left: episodes end in about 10 steps; final_obs comes from the view's info
        obs, _, _, _, info = train.step(torch.zeros(4, dtype=torch.long))
        if "done" in info:
            d = info["done"]
            ended += int(d.sum())
            assert info["final_obs"][d].abs().max() > 0.2 and obs[d].abs().max() <= 0.05  # fallen pole, fresh start
    assert ended >= 8
    evaluation = make(2)  # copies from the registered id: the batched env itself, not a per-env loop
    assert isinstance(evaluation, BatchedCartPole) and evaluation.num_envs == 2
    train.close()
    evaluation.close()
