"""The batched CartPole twin against Gymnasium's CartPole-v1, step for step."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import reciperl  # noqa: F401  (registers reciperl/CartPole-v1)
from reciperl.envs.native.cartpole import BatchedCartPole, CartPoleParams


def _gym_rollout(start: np.ndarray, actions: list[int]):
    e = gym.make("CartPole-v1").unwrapped
    e.reset(seed=0)
    e.state = start.copy()
    out = []
    for a in actions:
        o, r, te, _, _ = e.step(a)
        out.append((o, r, te, e.state.copy()))
        if te:
            break
    return out


@pytest.mark.parametrize("seed", range(5))
def test_float64_trajectory_is_bit_close_to_gymnasium(seed):
    rng = np.random.default_rng(seed)
    start = rng.uniform(-0.05, 0.05, size=4)
    actions = rng.integers(0, 2, size=200).tolist()
    ref = _gym_rollout(start, actions)
    env = BatchedCartPole(1, params=CartPoleParams(max_episode_steps=None))
    env.set_state(torch.tensor(start))
    for (o, r, te, state), a in zip(ref, actions):
        pre = env.state.clone()
        obs, rew, term, trunc, info = env.step(torch.tensor([a]))
        s = info["final_obs"][0] if "final_obs" in info else obs[0]
        assert r == rew[0].item() and te == bool(term[0]) and not trunc[0]
        if te:
            # the terminal state itself: compare the physics before the auto-reset
            from reciperl.envs.native.cartpole import dynamics

            assert np.allclose(dynamics(pre, torch.tensor([a]), env.params)[0].numpy(), state, rtol=0, atol=1e-12)
            break
        assert np.allclose(env.state[0].numpy(), state, rtol=0, atol=1e-12)
        assert np.array_equal(s.numpy(), o)


def test_float32_physics_within_tolerance():
    rng = np.random.default_rng(7)
    start = rng.uniform(-0.05, 0.05, size=4)
    actions = [int(i % 3 == 0) for i in range(60)]
    ref = _gym_rollout(start, actions)
    env = BatchedCartPole(1, params=CartPoleParams(max_episode_steps=None), physics_dtype=torch.float32)
    env.set_state(torch.tensor(start))
    for (o, _, te, _), a in zip(ref, actions):
        obs, _, term, _, info = env.step(torch.tensor([a]))
        got = info["final_obs"][0] if te else obs[0]
        assert bool(term[0]) == te and np.allclose(got.numpy(), o, atol=1e-4)


def test_many_envs_match_independent_gym_envs():
    n = 16
    rng = np.random.default_rng(1)
    starts = rng.uniform(-0.05, 0.05, size=(n, 4))
    env = BatchedCartPole(n, params=CartPoleParams(max_episode_steps=None))
    env.set_state(torch.tensor(starts))
    refs = []
    for i in range(n):
        e = gym.make("CartPole-v1").unwrapped
        e.reset(seed=i)
        e.state = starts[i].copy()
        refs.append(e)
    alive = np.ones(n, dtype=bool)
    for t in range(40):
        a = rng.integers(0, 2, size=n)
        _, _, term, _, info = env.step(torch.tensor(a))
        for i in np.flatnonzero(alive):
            o, _, te, _, _ = refs[i].step(int(a[i]))
            got = info["final_obs"][i] if te else env.state[i].float()
            assert bool(term[i]) == te and np.allclose(got.numpy(), o, atol=1e-6)
            if te:
                alive[i] = False


def test_truncation_at_500_and_auto_reset():
    env = BatchedCartPole(3)
    env.reset(seed=0)
    env.set_state(torch.zeros(3, 4))
    # the LQR controller balances for the full 500 steps
    k = torch.tensor([2.236, 4.333, 40.96, 10.71], dtype=torch.float64)
    for t in range(500):
        obs, rew, term, trunc, info = env.step((env.state @ k > 0).long())
        assert not term.any()
    assert trunc.all() and info["episode_length"].tolist() == [500, 500, 500]
    assert (env.steps == 0).all() and (obs.abs() <= 0.05).all()  # fresh reset states


def test_seeded_resets_are_reproducible_and_in_range():
    a, b = BatchedCartPole(8), BatchedCartPole(8)
    oa, ob = a.reset(seed=3), b.reset(seed=3)
    assert torch.equal(oa, ob) and (oa.abs() <= 0.05).all()
    assert not torch.equal(oa, BatchedCartPole(8).reset(seed=4))


def test_gymnasium_registration_and_checker():
    from gymnasium.utils.env_checker import check_env

    e = gym.make("reciperl/CartPole-v1")
    check_env(e.unwrapped)
    o, _ = e.reset(seed=0)
    steps, done = 0, False
    while not done:
        o, r, te, tr, _ = e.step(steps % 2)
        steps += 1
        done = te or tr
    assert steps <= 500
    v = gym.make_vec("reciperl/CartPole-v1", num_envs=32, vectorization_mode="vector_entry_point")
    obs, _ = v.reset(seed=0)
    assert obs.shape == (32, 4) and obs.dtype == np.float32
    for _ in range(30):
        obs, rew, term, trunc, infos = v.step(np.ones(32, dtype=np.int64))
    assert term.any() and "final_obs" in infos


def test_state_dict_round_trip():
    a = BatchedCartPole(4)
    a.reset(seed=1)
    for _ in range(7):
        a.step(torch.tensor([0, 1, 1, 0]))
    b = BatchedCartPole(4)
    b.load_state_dict(a.state_dict())
    assert b.steps.data_ptr() != a.steps.data_ptr()  # a copy: stepping one never advances the other
    for t in range(50):
        act = torch.tensor([t % 2, 1, 0, 1])
        assert torch.equal(a.step(act)[0], b.step(act)[0])


def test_render_rgb_array():
    f = BatchedCartPole(2).render(1)
    assert f.shape == (400, 600, 3) and f.dtype == np.uint8 and f.min() == 0


@pytest.mark.slow
def test_ppo_learns_the_batched_twin():
    res = reciperl.train("ppo", env="reciperl/CartPole-v1", steps=100_000, runs_dir=None, eval_episodes=10,
                         overrides=["lr.lr=1e-3"])
    assert res.eval["mean_return"] >= 475, res.eval


def test_play_records_a_gif_of_the_native_env(tmp_path):
    from PIL import Image

    from reciperl.evaluate.play import record_gif
    from reciperl.learn.runner import Trainer
    from reciperl.recipe import load_recipe

    t = Trainer(load_recipe("ppo", ["rollout.num_envs=4", "rollout.steps_per_env=16"]), "reciperl/CartPole-v1")
    out = record_gif(t.model, "reciperl/CartPole-v1", tmp_path / "c.gif", max_frames=20)
    assert 2 <= out["frames"] <= 20 and Image.open(tmp_path / "c.gif").n_frames > 1
