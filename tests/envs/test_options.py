"""A recipe's env: section: constructor options checked against the env, carried by checkpoints and sweeps."""

import pytest

from reciperl.envs.options import EnvOptionError
from reciperl.io.rundir import checkpoint_path
from reciperl.learn.runner import Trainer
from reciperl.recipe import load_recipe
from reciperl.recipe.overrides import from_dict, to_dict

FAST = ["rollout.num_envs=2", "rollout.steps_per_env=8", "update.epochs=1", "update.minibatches=1", "train.total_steps=16"]


def test_config_fields_and_constructor_arguments_reach_the_env():
    t = Trainer(load_recipe("ppo", FAST + ["env.num_spikes=5", "env.obs_spikes=3"]), "reciperl/NavSpikes-v0")
    assert t.env.cfg.num_spikes == 5 and t.obs.shape == (2, 19 + 3 * 3)
    t = Trainer(load_recipe("ppo", FAST + ["env.max_episode_steps=50"]), "reciperl/CartPole-v1")
    assert t.env.params.max_episode_steps == 50
    t = Trainer(load_recipe("ppo", FAST + ["env.g=5.0"]), "Pendulum-v1")  # a Gymnasium id: gym.make kwargs
    assert t.env.envs[0].unwrapped.g == 5.0
    assert t.make_env(1).envs[0].unwrapped.g == 5.0  # evaluation copies get the same options


@pytest.mark.parametrize("env, opt, words", [
    ("reciperl/NavSpikes-v0", "env.num_spike=5", "unknown env option 'env.num_spike'.*Did you mean: num_spikes"),
    ("reciperl/NavSpikes-v0", "env.obs=lidar", "fixes obs by its id"),
    ("reciperl/NavSpikes-v0", "env.num_spikes=abc", "expects int"),
    ("Pendulum-v1", "env.gravity=5.0", "unknown env option 'env.gravity' for Pendulum-v1.*its options: g"),
])
def test_bad_options_are_one_clear_error(env, opt, words):
    with pytest.raises(EnvOptionError, match=words):
        Trainer(load_recipe("ppo", FAST + [opt]), env)


def test_options_need_an_env_id():
    from reciperl.envs.native.cartpole import BatchedCartPole

    with pytest.raises(ValueError, match="need an env id"):
        Trainer(load_recipe("ppo", FAST + ["env.max_episode_steps=50"]), BatchedCartPole)


def test_the_env_section_round_trips_through_yaml_and_resumes(tmp_path):
    r = load_recipe("ppo", FAST + ["env.num_spikes=4"])
    d = to_dict(r)
    assert d["env"] == {"num_spikes": 4} and from_dict(d) == r
    f = tmp_path / "r.yaml"
    f.write_text("extends: ppo\nenv:\n  num_spikes: 6\n  random_yaw: false\n")
    assert dict(load_recipe(str(f)).env) == {"num_spikes": 6, "random_yaw": False}
    t = Trainer(r, "reciperl/NavSpikes-v0", run_dir=tmp_path / "run")
    t.learn()
    resumed = Trainer.from_checkpoint(checkpoint_path(tmp_path / "run"))
    assert resumed.env.cfg.num_spikes == 4


def test_sweeps_vary_env_options_and_check_them_at_plan_time(tmp_path):
    from reciperl.experiments import sweep
    from reciperl.experiments.spec import SweepError

    f = tmp_path / "s.yaml"
    f.write_text("name: s\nbase: ppo\nenvs: [reciperl/NavSpikes-v0]\nseeds: [0]\nsteps: 1000\ngrid:\n  env.num_spikes: [5, 10]\n")
    _, runs = sweep.plan(f)
    assert sorted(r.overrides["env.num_spikes"] for r in runs) == [5, 10]
    f.write_text(f.read_text().replace("env.num_spikes", "env.num_spike"))
    with pytest.raises(SweepError, match="unknown env option 'env.num_spike'"):
        sweep.plan(f)
