"""The Gymnasium adapter: same-step auto-reset, final observations, episode statistics, state."""

import contextlib

import gymnasium as gym
import numpy as np
import pytest
import torch

from reciperl.envs.gym_adapter import EnvError, GymVecEnv
from reciperl_test_data import CoinEnv


def test_matches_independent_gym_envs_with_final_obs():
    v = GymVecEnv("CartPole-v1", 3)
    obs = v.reset(seed=10)
    refs = [gym.make("CartPole-v1") for _ in range(3)]
    ref_obs = [e.reset(seed=10 + i)[0] for i, e in enumerate(refs)]
    assert np.allclose(obs.numpy(), np.stack(ref_obs))
    rets = np.zeros(3)
    for t in range(300):
        a = torch.tensor([t % 2, (t // 3) % 2, 1 if t % 5 else 0])
        obs, rew, term, trunc, info = v.step(a)
        for i, e in enumerate(refs):
            o, r, te, tr, _ = e.step(int(a[i]))
            rets[i] += r
            assert rew[i] == r and term[i] == te and trunc[i] == tr
            if te or tr:
                assert np.allclose(info["final_obs"][i].numpy(), o)
                assert info["done"][i] and info["episode_return"][i] == rets[i]
                rets[i] = 0
                o, _ = e.reset()
            assert np.allclose(obs[i].numpy(), o)


def test_box_actions_are_clipped_at_the_boundary():
    v = GymVecEnv("Pendulum-v1", 1)
    v.reset(seed=0)
    e = gym.make("Pendulum-v1")
    e.reset(seed=0)
    _, r, *_ = v.step(torch.tensor([[50.0]]))
    _, r_ref, *_ = e.step(np.array([2.0], dtype=np.float32))
    assert np.isclose(r.item(), r_ref)


def test_state_round_trip_classic_control():
    v = GymVecEnv("CartPole-v1", 2)
    v.reset(seed=0)
    for _ in range(5):
        v.step(torch.tensor([0, 1]))
    sd = v.state_dict()
    w = GymVecEnv("CartPole-v1", 2)
    w.reset(seed=99)
    assert w.load_state_dict(sd)
    for t in range(60):
        a = torch.tensor([t % 2, 1])
        o1, r1, te1, tr1, _ = v.step(a)
        o2, r2, te2, tr2, _ = w.step(a)
        assert torch.equal(o1, o2) and torch.equal(te1, te2)


def test_unknown_env_and_unsupported_spaces():
    with pytest.raises(EnvError, match="unknown environment"):
        GymVecEnv("NoSuchEnv-v0", 1)
    with pytest.raises(EnvError, match="not a Box"):
        GymVecEnv("Blackjack-v1", 1)


def test_gym_instance_is_accepted_and_copied():
    inst = gym.make("CartPole-v1")
    v = GymVecEnv(inst, 3)
    assert v.envs[0] is inst and v.env_id == "CartPole-v1" and len(v.envs) == 3
    v.reset(seed=0)
    v.step(torch.tensor([0, 1, 0]))


def test_instance_without_spec_is_copied_and_an_uncopyable_one_is_a_clear_error():
    import threading

    from gymnasium.envs.classic_control import CartPoleEnv

    v = GymVecEnv(CartPoleEnv(), 2)  # unregistered: the other copies are deep copies
    assert v.envs[0] is not v.envs[1] and v.reset(seed=0).shape == (2, 4)
    env = CartPoleEnv()
    env.lock = threading.Lock()  # an attribute deepcopy cannot copy
    with pytest.raises(EnvError, match="no registration spec and cannot be deep-copied"):
        GymVecEnv(env, 2)


def test_is_success_at_an_episode_end_becomes_an_episode_metric():
    env = GymVecEnv(CoinEnv, 3)
    env.reset(seed=0)
    *_, info = env.step(torch.tensor([1, 0, 1]))
    assert info["episode_metrics"]["is_success"].tolist() == [1.0, 0.0, 1.0]
    quiet = GymVecEnv(lambda: CoinEnv(report_every=2), 2)  # the first episode reports nothing, the second does
    quiet.reset(seed=0)
    *_, info = quiet.step(torch.tensor([1, 1]))
    assert "episode_metrics" not in info
    *_, info = quiet.step(torch.tensor([1, 0]))
    assert info["episode_metrics"]["is_success"].tolist() == [1.0, 0.0]
    *_, info = quiet.step(torch.tensor([0, 0]))  # reported once: from then on, NaN where an episode says nothing
    assert np.isnan(info["episode_metrics"]["is_success"].numpy()).all()
    plain = GymVecEnv("CartPole-v1", 1)  # an env without the key reports no such metric
    plain.reset(seed=0)
    for _ in range(200):
        *_, info = plain.step(torch.tensor([0]))
        assert "episode_metrics" not in info


# ---------------------------------------------------------------------- a missing or mismatched physics engine
@contextlib.contextmanager
def _without(engine: str, package: str, replacement=None):
    """As if ``engine`` were not installed (``None`` in ``sys.modules`` makes ``import engine`` fail), or
    were ``replacement``: Gymnasium's env modules are dropped, so they are imported again. Afterwards
    every module under both names is the one from before (also as its parent package's attribute):
    a half-imported env module must not outlive the test."""
    import sys

    def ours(m: str) -> bool:
        return any(m == n or m.startswith(n + ".") for n in (engine, package))

    saved = {m: mod for m, mod in sys.modules.items() if ours(m)}
    for m in saved:
        del sys.modules[m]
    sys.modules[engine] = replacement
    try:
        yield
    finally:
        for m in [m for m in sys.modules if ours(m)]:
            del sys.modules[m]
        sys.modules.update(saved)
        for m, mod in saved.items():
            parent, _, child = m.rpartition(".")
            if parent in sys.modules:
                setattr(sys.modules[parent], child, mod)


@pytest.mark.parametrize("env_id, engine, package, extra", [
    ("Hopper-v5", "mujoco", "gymnasium.envs.mujoco", "mujoco"),
    ("LunarLander-v3", "Box2D", "gymnasium.envs.box2d", "box2d"),
])
def test_a_missing_engine_is_one_line_naming_the_extra(capsys, tmp_path, env_id, engine, package, extra):
    from reciperl.cli import main

    with _without(engine, package):
        with pytest.raises(EnvError) as e:
            GymVecEnv(env_id, 1)
        msg = str(e.value)
        assert "\n" not in msg and "is not installed" in msg and f"pip install -e '.[{extra}]'" in msg, msg
        assert main(["train", "ppo", "--env", env_id, "--steps", "64", "--runs-dir", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: environment '{env_id}' needs ") and f".[{extra}]" in err, err
    assert not any(tmp_path.iterdir())  # no run directory left behind


def test_a_mismatched_engine_is_one_line_too():
    """A MuJoCo whose API is not the one Gymnasium's code calls (an old or broken build)."""
    import types

    with _without("mujoco", "gymnasium.envs.mujoco", types.ModuleType("mujoco")):
        with pytest.raises(EnvError) as e:
            GymVecEnv("Hopper-v5", 1)
    msg = str(e.value)
    assert "\n" not in msg and "needs MuJoCo" in msg and "pip install -e '.[mujoco]'" in msg, msg


def test_a_mujoco_py_id_names_the_current_version():
    with pytest.raises(EnvError, match=r"Hopper-v3' is a mujoco-py env .* use Hopper-v5"):
        GymVecEnv("Hopper-v3", 1)


def test_other_import_errors_still_say_what_is_missing():
    from reciperl.envs.gym_adapter import dependency_error

    msg = dependency_error("CartPole-v1", ImportError("No module named 'pygame'"))
    assert msg == "environment 'CartPole-v1' needs an optional dependency (No module named 'pygame'); install it and try again"


def test_the_engines_work_again_after_those_tests():
    """The simulated missing engines leave nothing behind (a later Hopper-v5 test makes a real one)."""
    env = GymVecEnv("Hopper-v5", 1)
    assert env.single_observation_space.shape == (11,)
    env.close()
