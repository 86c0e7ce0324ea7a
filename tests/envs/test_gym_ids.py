"""The torch-free table of Gymnasium ids names every native env, and registering it is idempotent."""

from __future__ import annotations

import gymnasium as gym

from reciperl.envs import native
from reciperl.envs.gym_ids import GYM_IDS, register_gym_ids
from reciperl.envs.registry import NATIVE


def test_every_native_env_has_a_gym_id_and_back():
    assert set(GYM_IDS) == set(NATIVE)
    assert {native.HOVER_ID, native.NAV_ID, native.NAV_LIDAR_ID, native.NAV_CAMERA_ID, native.NAV_DISTILL_ID} <= set(GYM_IDS)


def test_registration_is_idempotent_and_keeps_the_specs():
    before = {i: gym.registry[i] for i in GYM_IDS}
    register_gym_ids()
    assert all(gym.registry[i] is before[i] for i in GYM_IDS)
    assert gym.registry["reciperl/CartPole-v1"].max_episode_steps == 500
    assert all(gym.registry[i].vector_entry_point == GYM_IDS[i][1] for i in GYM_IDS)
