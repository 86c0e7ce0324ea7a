"""Expert names, their spaces, and the refusal of an expert that is not a policy of the env."""

import gymnasium as gym
import pytest
import torch

from reciperl.experts import BUILTIN_EXPERTS, ExpertError, builtin_expert, check_expert, make_expert


@pytest.mark.parametrize("name", sorted(BUILTIN_EXPERTS))
def test_every_builtin_expert_is_a_named_policy_with_spaces(name):
    e = builtin_expert(name)
    assert e.name == name
    obs = torch.zeros(3, e.observation_space.shape[0])
    a = e(obs)
    assert a.shape[0] == 3
    if isinstance(e.action_space, gym.spaces.Box):
        assert a.shape[1:] == e.action_space.shape


def test_hover_expert_is_the_envs_controller():
    from reciperl.envs.drones.hover import hover_controller as from_env
    from reciperl.experts.hover import hover_controller

    assert from_env is hover_controller


def test_wrong_spaces_are_refused_in_one_line_naming_both():
    lqr = builtin_expert("lqr")
    with pytest.raises(ExpertError) as e:
        check_expert(lqr, 3, gym.spaces.Box(-2, 2, (1,)), "Pendulum-v1")
    msg = str(e.value)
    assert "\n" not in msg and "Box(4,)" in msg and "Discrete(2)" in msg and "Box(3,)" in msg and "Pendulum-v1" in msg
    with pytest.raises(ExpertError, match="Discrete\\(3\\)"):
        check_expert(lqr, 4, gym.spaces.Discrete(3), "other")
    check_expert(lqr, 4, gym.spaces.Discrete(2), "CartPole-v1")  # fits


def test_builtin_names_cannot_be_confused_with_runs(tmp_path):
    runs = tmp_path / "runs"
    (runs / "lqr").mkdir(parents=True)
    with pytest.raises(ExpertError, match="builtin:lqr"):
        make_expert("lqr", runs_dir=runs)
    assert make_expert("builtin:lqr", runs_dir=runs).name == "lqr"
    assert make_expert("lqr", runs_dir=tmp_path / "none").name == "lqr"
    with pytest.raises(ExpertError, match="built-in experts: lqr"):
        make_expert("builtin:nope")
    with pytest.raises(ExpertError, match="neither a built-in expert"):
        make_expert("no-such-run", runs_dir=runs)


def test_a_trained_run_is_an_expert(tmp_path):
    import reciperl

    res = reciperl.train("ppo", env="reciperl/CartPole-v1", steps=512, runs_dir=tmp_path, name="r",
                         overrides=["rollout.num_envs=2", "rollout.steps_per_env=128"])
    e = make_expert("r", runs_dir=tmp_path)
    check_expert(e, 4, gym.spaces.Discrete(2), "reciperl/CartPole-v1")
    assert e(torch.zeros(2, 4)).shape == (2,)
    assert res.run_dir.name == "r"
