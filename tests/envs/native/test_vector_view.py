"""``gymnasium.make_vec`` of the native drone ids: one BatchedVectorEnv over the batched torch env."""

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch

import reciperl  # noqa: F401  (registers the ids)
from reciperl.envs.drones.combat import COMBAT_ATTACKER_ID, COMBAT_DEFENDER_ID, CombatConfig
from reciperl.envs.drones.hover import HoverConfig
from reciperl.envs.drones.nav import NavConfig
from reciperl.envs.native import HOVER_ID, NAV_CAMERA_ID, NAV_ID, NAV_LIDAR_ID, _DRONE_FACTORIES, register_all
from reciperl.envs.native.cartpole import CartPoleTwinVectorEnv
from reciperl.envs.native.vector_view import BatchedVectorEnv

# id -> (num_envs, observation size, config class); the camera variant is the slow one: 2 envs
DRONES = {
    HOVER_ID: (3, 12, HoverConfig),
    NAV_ID: (3, 43, NavConfig),
    NAV_LIDAR_ID: (3, 163, NavConfig),
    NAV_CAMERA_ID: (2, 19 + 3 * 80 * 80, NavConfig),
    COMBAT_DEFENDER_ID: (3, 35, CombatConfig),  # the default observation: the global state
    COMBAT_ATTACKER_ID: (3, 35, CombatConfig),
}
IDS = list(DRONES)


def _short(env_id):
    """Constructor kwargs for 2-step episodes (0.04 s at 50 Hz): every env ends within two steps."""
    return {"config": DRONES[env_id][2](episode_length_s=0.04)}


@pytest.mark.parametrize("mode", ["vector_entry_point", None])
@pytest.mark.parametrize("env_id", IDS)
def test_make_vec_gives_the_batched_env(env_id, mode):
    n, dim, _ = DRONES[env_id]
    kw = {} if mode is None else {"vectorization_mode": mode}
    v = gym.make_vec(env_id, num_envs=n, **kw)  # Gymnasium 1.x: a spec's vector_entry_point is the default
    assert isinstance(v, BatchedVectorEnv) and not isinstance(v, gym.vector.SyncVectorEnv)
    assert v.num_envs == v.env.num_envs == n
    assert v.spec.id == env_id and v.spec.kwargs["vectorization_mode"] == "vector_entry_point"
    assert v.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    assert v.single_observation_space.shape == (dim,) and v.single_observation_space.dtype == np.float32
    assert v.observation_space.shape == (n, dim) and v.action_space.shape == (n, 4)
    v.close()
    assert v.closed


@pytest.mark.parametrize("env_id", IDS)
def test_reset_step_and_final_obs(env_id):
    n, dim, _ = DRONES[env_id]
    v = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **_short(env_id))
    v.action_space.seed(0)
    obs, info = v.reset(seed=0)
    assert info == {} and obs.shape == (n, dim) and obs.dtype == np.float32 and obs in v.observation_space
    ended = 0
    for _ in range(2):
        obs, rew, term, trunc, infos = v.step(v.action_space.sample())
        assert obs.shape == (n, dim) and obs.dtype == np.float32 and obs in v.observation_space
        assert rew.shape == (n,) and rew.dtype == np.float64
        assert term.shape == trunc.shape == (n,) and term.dtype == trunc.dtype == np.bool_
        done = term | trunc
        if done.any():
            fo, mask = infos["final_obs"], infos["_final_obs"]
            assert fo.shape == (n, dim) and fo.dtype == np.float32 and np.array_equal(mask, done)
            assert np.array_equal(fo[~done], obs[~done])  # rows of envs still running hold this step's obs
            assert all(v.single_observation_space.contains(o) for o in fo[done])
            assert np.array_equal(infos["_episode_return"], done) and infos["episode_length"][done].min() >= 1
            ended += int(done.sum())
        else:
            assert infos == {}
    assert ended > 0
    v.close()


@pytest.mark.parametrize("env_id", [i for i in IDS if i != NAV_CAMERA_ID])
def test_view_matches_the_torch_env_step_for_step(env_id):
    n = DRONES[env_id][0]
    v = gym.make_vec(env_id, num_envs=n, **_short(env_id))
    ref = _DRONE_FACTORIES[env_id](n, torch.device("cpu"), **_short(env_id))
    assert np.array_equal(v.reset(seed=5)[0], ref.reset(5).numpy())
    rng = np.random.default_rng(0)
    for _ in range(3):
        a = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        obs, rew, term, trunc, infos = v.step(a)
        r_obs, r_rew, r_term, r_trunc, r_info = ref.step(torch.as_tensor(a))
        assert np.array_equal(obs, r_obs.numpy()) and np.array_equal(rew, r_rew.double().numpy())
        assert np.array_equal(term, r_term.numpy()) and np.array_equal(trunc, r_trunc.numpy())
        assert infos.keys() >= {"final_obs", "_final_obs"} if r_info else infos == {}
        if r_info:
            assert np.array_equal(infos["final_obs"], r_info["final_obs"].numpy())
            assert np.array_equal(infos["episode_return"], r_info["episode_return"].numpy())
            for k, m in r_info["episode_metrics"].items():
                assert np.array_equal(infos["episode_metrics"][k], m.numpy(), equal_nan=True)
                assert np.array_equal(infos["episode_metrics"]["_" + k], r_info["done"].numpy())


def test_outputs_are_copies_and_seeded_resets_repeat():
    v = gym.make_vec(HOVER_ID, num_envs=3)
    a = v.reset(seed=3)[0]
    first = v.step(np.zeros((3, 4), np.float32))[0]
    kept = first.copy()
    for _ in range(3):
        v.step(np.zeros((3, 4), np.float32))
    assert np.array_equal(first, kept)  # not a view of a buffer the torch env updates
    assert np.array_equal(v.reset(seed=[3, 4, 5])[0], a) and not np.array_equal(v.reset(seed=4)[0], a)


def test_render_rgb_array_and_kwargs():
    v = gym.make_vec(HOVER_ID, num_envs=2, render_mode="rgb_array", device="cpu")
    v.reset(seed=0)
    frame = v.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert gym.make_vec(HOVER_ID, num_envs=2).render() is None
    with pytest.raises(ValueError, match="render_mode"):
        gym.make_vec(HOVER_ID, num_envs=2, render_mode="human")
    with pytest.raises(TypeError):
        gym.make_vec(HOVER_ID, num_envs=2, no_such_option=1)  # extra kwargs reach the constructor


def test_sync_mode_still_vectorises_the_single_views():
    v = gym.make_vec(HOVER_ID, num_envs=2, vectorization_mode="sync")
    assert isinstance(v, gym.vector.SyncVectorEnv)
    assert v.reset(seed=0)[0].shape == (2, 12)


def test_registration_is_idempotent_and_adds_a_missing_vector_entry_point():
    saved = {i: copy.deepcopy(gym.registry[i]) for i in IDS}
    try:
        gym.registry[NAV_ID].vector_entry_point = None  # as registered before vector entry points existed
        gym.registry[HOVER_ID].vector_entry_point = "somewhere.else:custom"  # a user's own: kept
        before = len(gym.registry)
        register_all()
        assert len(gym.registry) == before
        assert gym.registry[NAV_ID].vector_entry_point == "reciperl.envs.native:make_nav_vec"
        assert gym.registry[NAV_ID].entry_point == saved[NAV_ID].entry_point
        assert gym.registry[HOVER_ID].vector_entry_point == "somewhere.else:custom"
    finally:
        for i, spec in saved.items():
            gym.registry[i] = spec
    assert isinstance(gym.make_vec(NAV_ID, num_envs=1), BatchedVectorEnv)


def test_cartpole_vector_env_is_a_batched_vector_env():
    v = gym.make_vec("reciperl/CartPole-v1", num_envs=4)
    assert isinstance(v, CartPoleTwinVectorEnv) and isinstance(v, BatchedVectorEnv) and v.core is v.env
    assert v.env.params.max_episode_steps == 500
    v.reset(seed=0)
    for _ in range(40):
        obs, rew, term, trunc, infos = v.step(np.ones(4, dtype=np.int64))
        if term.any():
            break
    assert term.any() and np.array_equal(infos["_final_obs"], term | trunc) and infos["episode_length"][term].min() > 0
