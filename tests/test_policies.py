"""reciperl.load and the Policy protocol: one builder for evaluation, export, opponents and experts."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import reciperl
from reciperl.envs.drones.hover import hover_controller
from reciperl.evaluate.evaluation import evaluate_policy
from reciperl.learn.runner import Trainer, env_factory
from reciperl.policies import CheckpointPolicy, FunctionPolicy, Policy, TrainedPolicy
from reciperl.recipe import load_recipe

FAST = ["rollout.num_envs=2", "rollout.steps_per_env=32", "update.epochs=1", "update.minibatches=1"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    cp = reciperl.train("ppo", env="CartPole-v1", steps=64, name="cp", runs_dir=root, eval_episodes=1, overrides=FAST)
    pe = reciperl.train("ppo", env="Pendulum-v1", steps=64, name="pe", runs_dir=root, eval_episodes=1, overrides=FAST)
    return root, cp, pe


def test_load_by_name_or_path_and_predict_every_kind(runs, monkeypatch):
    root, cp, _ = runs
    monkeypatch.chdir(root.parent)
    for ref in (root / "cp", root / "cp" / "checkpoints" / "last.pt"):
        pol = reciperl.load(ref)
        assert isinstance(pol, TrainedPolicy) and isinstance(pol, Policy)
    pol = reciperl.load("cp", runs_dir=root)  # a run name, resolved as the CLI does
    obs = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    a, state = pol.predict(obs, deterministic=True)  # Stable-Baselines3's protocol: (actions, state)
    assert isinstance(a, np.ndarray) and a.shape == (5,) and state is None
    one, _ = pol.predict(obs[0], deterministic=True)
    assert isinstance(one, np.ndarray) and one.shape == () and one == a[0]  # one observation: one action
    t, _ = pol.predict(torch.as_tensor(obs), deterministic=True)
    assert isinstance(t, torch.Tensor) and t.shape == (5,) and torch.equal(t, torch.as_tensor(a))
    assert torch.equal(pol(torch.as_tensor(obs)), cp.trainer.model.act_deterministic(torch.as_tensor(obs)))
    two, _ = pol.predict(obs[:2], deterministic=True)
    assert two.shape == (2,)  # a batch of two stays a batch (the tuple is unpacked, not the actions)
    s, _ = pol.predict(obs)  # SB3's default: sampled
    assert s.shape == (5,) and set(np.unique(s)) <= {0, 1}
    marker = object()
    assert pol.predict(obs, state=marker, episode_start=np.ones(5, bool))[1] is marker  # the state comes back as given
    with pytest.raises(ValueError, match="4 values"):
        pol.predict(np.zeros(3))


def test_the_spec_keeps_the_action_bounds(runs):
    _, _, pe = runs
    pol = reciperl.load(pe.run_dir)
    assert isinstance(pol.action_space, gym.spaces.Box) and float(pol.action_space.high[0]) == 2.0
    assert pol.predict(np.zeros(3, np.float32))[0].shape == (1,)


def test_checkpoint_policy_is_the_same_loader(runs):
    root, cp, _ = runs
    pol = CheckpointPolicy(root / "cp")
    assert isinstance(pol, TrainedPolicy)


def test_a_cnn_policy_loads_without_its_env(tmp_path):
    over = ["rollout.num_envs=2", "rollout.steps_per_env=8", "update.epochs=1", "update.minibatches=1", "train.total_steps=16",
            "network.hidden=16", "network.cnn_filters=4,4,4"]
    t = Trainer(load_recipe("thesis-nav-ppo", over), "reciperl/NavSpikesLidar-v0", run_dir=tmp_path)
    t.learn()
    pol = reciperl.load(tmp_path)
    assert pol.image is not None and pol.image.name == "lidar"
    obs = t.obs[:2]
    assert torch.equal(pol(obs), t.model.act_deterministic(obs))


def test_scripted_controllers_are_policies_and_evaluate():
    pol = FunctionPolicy(hover_controller, obs_dim=12)
    assert isinstance(pol, Policy)
    env = env_factory("reciperl/QuadcopterHover-v0")(2)
    ev = evaluate_policy(pol, env, episodes=2, seed=0)
    assert ev["episodes"] == 2 and ev["mean_return"] > 0
    assert pol.predict(np.zeros(12, np.float32))[0].shape == (4,)


class UnregisteredCartPole(gym.Env):
    """A custom env nobody registered: any gymnasium.Env instance trains."""

    def __init__(self):
        from gymnasium.envs.classic_control import CartPoleEnv

        self.inner = CartPoleEnv()
        self.observation_space, self.action_space = self.inner.observation_space, self.inner.action_space

    def reset(self, *, seed=None, options=None):
        return self.inner.reset(seed=seed)

    def step(self, a):
        o, r, te, tr, i = self.inner.step(a)
        return o, r, te, tr, i


def test_custom_env_instance_and_batched_env_class_train():
    res = reciperl.train("ppo", env=UnregisteredCartPole(), steps=128, runs_dir=None, eval_episodes=2, overrides=FAST)
    assert res.steps == 128 and res.trainer.env_id == "UnregisteredCartPole" and res.eval["episodes"] == 2
    from reciperl.envs.native.cartpole import BatchedCartPole

    # a batched torch env class (the VecEnv protocol: num_envs -> env), no marker attribute needed
    res = reciperl.train("ppo", env=BatchedCartPole, steps=128, runs_dir=None, eval_episodes=2, overrides=FAST)
    assert res.steps == 128 and res.eval["episodes"] == 2


# ---------------------------------------------------------------------- self-play runs: one policy per agent
SELFPLAY_TINY = ["rollout.num_envs=4", "rollout.steps_per_env=8", "multiagent.chunk_steps=64", "network.hidden=16,16",
                 "update.epochs=2", "multiagent.eval_episodes=0"]  # as tests/selfplay/test_runner.py's TINY


@pytest.fixture(scope="module")
def selfplay_run(tmp_path_factory):
    from reciperl.selfplay.runner import selfplay

    root = tmp_path_factory.mktemp("sp-runs")
    res = selfplay("ippo", steps=128, name="sp", runs_dir=root, overrides=SELFPLAY_TINY)  # 4 iterations, 2 chunks
    return root, res.runner


def _same_weights(a, b):
    sa, sb = a.model.state_dict(), b.model.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_a_selfplay_run_loads_as_each_sides_latest_policy(selfplay_run):
    from reciperl.io.rundir import checkpoint_path
    from reciperl.policies import AgentPolicies

    root, runner = selfplay_run
    run = root / "sp"
    for ref in (run, "sp", checkpoint_path(run)):  # a run directory, a run name, the run's own checkpoint
        pols = reciperl.load(ref, runs_dir=root)
        assert isinstance(pols, dict) and isinstance(pols, AgentPolicies) and list(pols) == ["attacker", "defender"]
        for side, pol in pols.items():
            assert isinstance(pol, TrainedPolicy) and isinstance(pol, Policy)
            assert _same_weights(pol, reciperl.load(run / side))  # exactly what loading the side's sub-run gives
            obs = runner.obs[side]
            assert torch.equal(pol(obs), runner.learners[side].model.act_deterministic(obs))  # the final policy
    defender = reciperl.load(run, agent="defender")
    assert isinstance(defender, TrainedPolicy) and _same_weights(defender, reciperl.load(run / "defender"))
    assert defender.predict(np.zeros(35, np.float32))[0].shape == (4,)
    assert _same_weights(reciperl.load(run / "defender", agent="defender"), defender)  # the side's sub-run: that side only


def test_agent_errors_name_the_sides_or_say_the_run_has_one_policy(selfplay_run, runs):
    root, _ = selfplay_run
    run = root / "sp"
    with pytest.raises(ValueError, match=r"has no agent 'pilot'; its agents: attacker, defender$"):
        reciperl.load(run, agent="pilot")
    cp = runs[0] / "cp"
    with pytest.raises(ValueError, match="picks one side of a self-play run, but .* holds a single policy"):
        reciperl.load(cp, agent="attacker")
    with pytest.raises(ValueError, match="holds the defender's policy only, not the attacker's"):
        reciperl.load(run / "defender", agent="attacker")


def test_a_selfplay_runs_policies_used_as_one_policy_say_how_to_pick_one(selfplay_run, capsys):
    from reciperl import cli
    from reciperl.policies import NotOnePolicyError

    root, runner = selfplay_run
    run = root / "sp"
    pols = reciperl.load(run)
    for use in (lambda: pols(runner.obs["defender"]), lambda: pols.predict(np.zeros(35)), lambda: pols.model):
        with pytest.raises(NotOnePolicyError, match=r"self-play run with one policy per agent \(attacker, defender\)"):
            use()
    assert not hasattr(pols, "model") and getattr(pols, "env_id", None) is None  # an AttributeError too
    import copy

    assert copy.deepcopy(pols).keys() == pols.keys()
    # code written for one policy (here `reciperl export`) fails with one readable line
    assert cli.main(["export", str(run), "--torchscript"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "agent='attacker'" in err and err.count("\n") == 1


def test_stable_baselines3_evaluate_policy_runs_on_a_loaded_policy(runs):
    """SB3's evaluate_policy calls predict(obs, state=..., episode_start=..., deterministic=...) on a VecEnv batch."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy as sb3_evaluate

    _, cp, _ = runs
    pol = reciperl.load(cp.run_dir)
    mean1, std1 = sb3_evaluate(pol, gym.make("CartPole-v1"), n_eval_episodes=3, deterministic=True)
    returns, lengths = sb3_evaluate(pol, make_vec_env("CartPole-v1", n_envs=4, seed=0), n_eval_episodes=8,
                                    deterministic=True, return_episode_rewards=True)
    assert len(returns) == len(lengths) == 8 and all(r == n for r, n in zip(returns, lengths))  # +1 per step
    assert mean1 > 0 and std1 >= 0
    # reciperl's own evaluation of the same policy plays the same kind of episodes (its deterministic mode)
    ours = reciperl.evaluate(cp.run_dir, episodes=8)
    assert abs(ours["mean_return"] - np.mean(returns)) <= max(50.0, 0.5 * ours["mean_return"])
