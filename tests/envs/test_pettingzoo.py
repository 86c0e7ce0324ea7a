"""The PettingZoo ParallelEnv adapter over the batched combat env."""

import sys
import warnings

import numpy as np
import pytest
import torch
from pettingzoo import ParallelEnv
from pettingzoo.test import parallel_api_test, parallel_seed_test

import reciperl.envs.pettingzoo as pz
from reciperl.envs.drones.combat import OUTCOMES, BatchedCombat, CombatConfig
from reciperl.envs.pettingzoo import ParallelEnvAdapter, combat_parallel_env


def test_passes_the_parallel_api_test_without_warnings():
    env = combat_parallel_env()
    assert isinstance(env, ParallelEnv) and isinstance(env, ParallelEnvAdapter)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "live agent was not given ...", space warnings, ...
        parallel_api_test(env, num_cycles=600)  # random actions crash within ~50 steps: whole episodes


def test_passes_the_parallel_seed_test():
    parallel_seed_test(combat_parallel_env, num_cycles=200)


def test_episode_end_empties_agents_and_reports_the_shared_done():
    env = combat_parallel_env(render_mode="rgb_array")
    assert env.metadata["render_modes"] == ["rgb_array"] and env.metadata["name"] == "reciperl_combat_v0"
    obs, infos = env.reset(seed=0)
    assert env.agents == env.possible_agents == ["attacker", "defender"] and set(infos) == set(env.agents)
    for a in env.agents:
        assert obs[a].dtype == np.float32 and obs[a].shape == (35,) and env.observation_space(a).contains(obs[a])
        assert env.observation_space(a) is env.observation_space(a) and env.action_space(a) is env.action_space(a)
    s = env.state()
    assert s.shape == (35,) and s.dtype == np.float32 and env.state_space.shape == (35,)
    off = np.array([-1.0, 0.0, 0.0, 0.0], dtype=np.float32)  # both cut their motors: both crash together
    for t in range(100):
        obs, rew, term, trunc, infos = env.step({a: off for a in env.agents})
        assert set(obs) == set(rew) == set(term) == set(trunc) == set(infos) == {"attacker", "defender"}
        assert term["attacker"] == term["defender"] and trunc["attacker"] == trunc["defender"]
        assert all(isinstance(r, float) for r in rew.values())
        if term["attacker"] or trunc["attacker"]:
            break
    assert env.agents == [] and term["attacker"]
    for a in ("attacker", "defender"):
        info = infos[a]
        assert OUTCOMES[info["outcome"]] in OUTCOMES and info["episode_length"] == t + 1
        assert "reward_terms/attacker/crash" in info and "outcome/draw" in info
        assert isinstance(info["episode_return"], float)
    # the last observation (the global state: p_d z at 2, p_a z at 9) and the state are the finished
    # episode's (drones below the crash floor)
    assert min(obs["attacker"][2], obs["attacker"][9]) < 0.1 and np.array_equal(obs["attacker"], obs["defender"])
    st = env.state()
    assert min(st[2], st[9]) < 0.1
    img = env.render()
    assert img.shape == (320, 640, 3) and img.dtype == np.uint8
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: off for a in ("attacker", "defender")})
    env.reset()
    assert env.agents == ["attacker", "defender"]
    env.close()


def test_render_mode_none_renders_nothing_and_missing_actions_are_errors():
    env = combat_parallel_env()
    env.reset(seed=1)
    assert env.render() is None
    with pytest.raises(ValueError, match="defender"):
        env.step({"attacker": np.zeros(4, np.float32)})
    with pytest.raises(ValueError, match="render_mode"):
        combat_parallel_env(render_mode="human")


def test_adapter_over_a_custom_factory_and_seeded_resets():
    cfg = CombatConfig(randomize_episode_start=False)
    env = ParallelEnvAdapter(lambda n: BatchedCombat(n, config=cfg), name="custom_v0")
    assert env.metadata["name"] == "custom_v0"
    o1, _ = env.reset(seed=3)
    o2, _ = env.reset(seed=3)
    o3, _ = env.reset()
    assert np.array_equal(o1["attacker"], o2["attacker"]) and not np.array_equal(o1["attacker"], o3["attacker"])
    with pytest.raises(ValueError, match="exactly one"):
        ParallelEnvAdapter(lambda n: BatchedCombat(2))


def test_pettingzoo_is_only_needed_for_the_adapter(monkeypatch):
    monkeypatch.setitem(sys.modules, "pettingzoo", None)  # as if not installed
    monkeypatch.delitem(pz.__dict__, "ParallelEnvAdapter")  # drop the built class (restored afterwards)
    with pytest.raises(ImportError, match="pip install"):
        pz.ParallelEnvAdapter  # noqa: B018
    assert torch.is_tensor(BatchedCombat(1).reset(seed=0)["attacker"])
