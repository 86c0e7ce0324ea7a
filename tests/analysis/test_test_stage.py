"""The Fibonacci-seed test stage, and the twin's Gymnasium-exact per-env seeding it relies on."""

from __future__ import annotations

import random

import gymnasium as gym
import numpy as np
import pytest
import torch

from reciperl.analysis.test_stage import (
    TestStage,
    TestStageRecorder,
    fibonacci_seeds,
    load_test_stage,
    probe_states,
)
from reciperl.envs.native.cartpole import (
    BatchedCartPole,
    CartPoleParams,
    gymnasium_reset_states,
)
from reciperl.experts.lqr import CartPoleLQR

FIB = fibonacci_seeds(100)
BIG = [FIB[92], FIB[99]]  # the first Fibonacci seed above 2**64, and the 100th


def _gym_state(seed: int) -> tuple[np.ndarray, np.ndarray, gym.Env]:
    e = gym.make("CartPole-v1")
    obs, _ = e.reset(seed=seed)
    return obs, e.unwrapped.state.copy(), e


def test_fibonacci_seeds_handle_big_integers():
    assert FIB[:8] == [1, 2, 3, 5, 8, 13, 21, 34]
    assert len(set(FIB)) == 100 and all(b == a + c for a, b, c in zip(FIB[1:], FIB[2:], FIB))
    assert FIB[99] == 573147844013817084101 and FIB[99] > 2**64 and FIB[91] < 2**64 < FIB[92]


def test_twin_reset_with_a_seed_list_is_gymnasiums_reset():
    seeds = [1, 2, 3, 5, 89, *BIG]
    env = BatchedCartPole(len(seeds))
    obs = env.reset(seed=seeds)
    for i, s in enumerate(seeds):
        o, state, _ = _gym_state(s)
        assert np.array_equal(obs[i].numpy(), o), s  # float32 observation, bit for bit
        assert np.array_equal(env.state[i].numpy(), state), s  # float64 internal state, bit for bit
    assert np.array_equal(gymnasium_reset_states(seeds), env.state.numpy())
    # the plain integer reset is unchanged: the twin's own torch generator
    a, b = BatchedCartPole(3).reset(seed=4), BatchedCartPole(3).reset(seed=4)
    assert torch.equal(a, b) and not np.allclose(a[0].numpy(), _gym_state(4)[0])
    with pytest.raises(ValueError, match="one seed per env"):
        BatchedCartPole(2).reset(seed=[1, 2, 3])


@pytest.mark.parametrize("seed", [3, BIG[1]])
def test_twin_episode_matches_gymnasium_step_for_step(seed):
    """A whole episode from the seed (LQR with a perturbation, so it ends), then the next reset."""
    lqr = CartPoleLQR()
    _, _, e = _gym_state(seed)
    env = BatchedCartPole(1, params=CartPoleParams(max_episode_steps=500))
    obs = env.reset(seed=[seed])
    o_gym = e.unwrapped.state.astype(np.float32)
    assert np.array_equal(obs[0].numpy(), o_gym)
    steps = 0
    while True:
        a = int(lqr(obs)[0]) if steps % 7 else 1 - int(lqr(obs)[0])  # every 7th action wrong: it falls eventually
        o_gym, r, te, tr, _ = e.step(a)
        obs, rew, term, trunc, info = env.step(torch.tensor([a]))
        got = info["final_obs"][0] if (term[0] or trunc[0]) else obs[0]
        steps += 1
        assert np.abs(got.numpy() - o_gym).max() <= 1e-6 and float(rew[0]) == r and bool(term[0]) == te, steps
        assert bool(trunc[0]) == tr
        if te or tr:
            break
    assert steps > 10
    # the auto-reset continues Gymnasium's stream for that seed (as a vector env seeded with the list)
    o_next, _ = e.reset()
    assert np.array_equal(obs[0].numpy(), o_next)


def test_state_dict_keeps_the_per_env_streams():
    a = BatchedCartPole(2, params=CartPoleParams(max_episode_steps=3))
    a.reset(seed=[5, BIG[0]])
    sd = a.state_dict()
    b = BatchedCartPole(2, params=CartPoleParams(max_episode_steps=3))
    b.load_state_dict(sd)
    act = torch.tensor([0, 1])
    for _ in range(7):  # through two truncations: resets from the restored streams
        assert torch.equal(a.step(act)[0], b.step(act)[0])


def test_stage_starts_from_gymnasiums_resets_and_follows_gymnasium():
    stage = TestStage(episodes=4, deterministic=True, max_steps=200)
    lqr = CartPoleLQR()
    res = stage.run(policy=lqr)
    assert res.returns.tolist() == [200.0] * 4 and res.lengths.tolist() == [200] * 4  # the LQR balances
    for i, s in enumerate(FIB[:4]):
        assert np.array_equal(res.states[i, 0], _gym_state(s)[0])
    # one stochastic policy episode against Gymnasium, with the actions the stage took
    model = _model()
    res = TestStage(episodes=4).run(model=model)
    for i in range(4):
        _, _, e = _gym_state(FIB[i])
        n = int(res.lengths[i])
        assert res.returns[i] == n and np.isnan(res.states[i, n:]).all() and (res.actions[i, n:] == -1).all()
        for t in range(n):
            o, r, te, _, _ = e.step(int(res.actions[i, t]))
            if t + 1 < n:
                assert np.abs(res.states[i, t + 1] - o).max() <= 1e-6
            assert te == (t + 1 == n)
    assert res.probs.shape[:2] == res.states.shape[:2] and np.allclose(np.nansum(res.probs, -1)[res.lengths > 0, 0], 1)
    assert np.all(np.nanmax(res.entropies, 1) <= np.log(2) + 1e-6)


def test_stage_touches_no_global_random_stream_and_repeats_itself():
    model = _model()
    torch_state, np_state, py_state = torch.get_rng_state(), np.random.get_state(), random.getstate()
    stage = TestStage(episodes=10)
    a, b = stage.run(model=model), stage.run(model=model)
    assert torch.equal(torch.get_rng_state(), torch_state) and random.getstate() == py_state
    assert all(np.array_equal(x, y) for x, y in zip(np.random.get_state()[1:], np_state[1:]))
    assert np.array_equal(a.actions, b.actions)  # re-seeded every stage: common random numbers


def test_recorder_in_a_run_saves_every_stage(tmp_path):
    from reciperl.learn.runner import Trainer
    from reciperl.recipe.registry import load_recipe

    r = load_recipe("infoplane-ppo", ["rollout.steps_per_env=128", "update.epochs=1", "train.total_steps=256"])
    ts = TestStageRecorder(TestStage("CartPole-v1", episodes=8), trajectory_stages=2)
    Trainer(r, "reciperl/CartPole-v1", seed=0, callbacks=[ts]).learn()
    assert len(ts.summaries) == 3 and ts.summaries[-1]["after_training"]  # before both collections, and after
    d = load_test_stage(ts.save(tmp_path / "ts.npz"))
    assert d["seeds"] == FIB[:8] and d["returns"].shape == (3, 8) and d["stage_global_step"].tolist() == [0, 128, 256]
    assert d["trajectory_stage"].tolist() == [0, 2] and d["states"].shape[:2] == (2, 8) and d["probs"].shape[-1] == 2


def test_recorder_every_n_runs_the_stage_before_every_nth_collection():
    from reciperl.learn.runner import Trainer
    from reciperl.recipe.registry import load_recipe

    r = load_recipe("infoplane-ppo", ["rollout.steps_per_env=64", "update.epochs=1", "train.total_steps=320"])
    ts = TestStageRecorder(TestStage("CartPole-v1", episodes=2, max_steps=10), trajectory_stages=None, every=2)
    Trainer(r, "reciperl/CartPole-v1", seed=0, callbacks=[ts]).learn()  # 5 collections: iterations 0..4
    assert [s["iteration"] for s in ts.summaries] == [0, 2, 4, 5] and ts.summaries[-1]["after_training"]
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="every must be an integer >= 1"):
            TestStageRecorder(every=bad)


def test_probe_states_mix_the_initial_policy_and_the_reference():
    stage = TestStage(episodes=5)
    p = probe_states(stage, 300, model=_model(), reference=CartPoleLQR())
    assert p.shape == (300, 4) and p.dtype == torch.float32 and torch.isfinite(p).all()
    assert torch.equal(p, probe_states(stage, 300, model=_model(), reference=CartPoleLQR()))
    few = probe_states(stage, 10**6, model=_model())  # fewer states visited than asked: all of them
    assert few.shape[0] < 10**6


def test_any_gymnasium_id_uses_a_seeded_vector_env():
    stage = TestStage("Pendulum-v1", episodes=3, max_steps=20, seeds=[1, 2, BIG[1]])
    res = stage.run(policy=lambda o: torch.zeros(o.shape[0], 1))
    e = gym.make("Pendulum-v1")
    assert np.allclose(res.states[2, 0], e.reset(seed=BIG[1])[0]) and res.lengths.tolist() == [20] * 3


def _model():
    from reciperl.envs.native.cartpole import observation_space
    from reciperl.learn.learner import Learner
    from reciperl.recipe.registry import load_recipe

    torch.manual_seed(0)
    return Learner(load_recipe("infoplane-ppo", []), observation_space(CartPoleParams()), gym.spaces.Discrete(2), 1).model
