"""Multi-agent protocol, the fixed-opponent single-agent view and checkpointed opponents."""

import pytest
import torch

import reciperl
from reciperl.envs.drones.combat import (
    AGENTS,
    COMBAT_ATTACKER_ID,
    COMBAT_DEFENDER_ID,
    BatchedCombat,
    CombatConfig,
    attacker_controller,
    defender_controller,
    make_combat_attacker,
    make_combat_defender,
)
from reciperl.envs.multiagent import FixedOpponentEnv, MultiAgentVecEnv
from reciperl.envs.vector import VecEnv
from reciperl.policies import CheckpointPolicy

FIXED = CombatConfig(randomize_episode_start=False)


class Spy:
    """An opponent that records the observations it is given (the global state by default) and plays the scripted attacker."""

    def __init__(self):
        self.seen = []

    def __call__(self, obs):
        self.seen.append(obs.clone())
        return attacker_controller(obs)


def test_batched_combat_speaks_the_multi_agent_protocol():
    env = BatchedCombat(2)
    assert isinstance(env, MultiAgentVecEnv)
    assert not isinstance(FixedOpponentEnv(env, "defender", attacker_controller), MultiAgentVecEnv)


def test_fixed_opponent_env_is_a_vec_env_for_the_learner():
    spy = Spy()
    env = FixedOpponentEnv(BatchedCombat(8, config=FIXED), "defender", spy, env_id="test/defender")
    assert isinstance(env, VecEnv) and env.env_id == "test/defender" and env.num_envs == 8
    assert env.single_observation_space.shape == (35,) and env.single_action_space.shape == (4,)
    obs = env.reset(seed=0)
    assert obs.shape == (8, 35)
    inner = env.env
    ended = 0
    g = torch.Generator().manual_seed(0)
    for t in range(120):
        before = inner.state().clone()
        obs, r, te, tr, info = env.step(torch.rand(8, 4, generator=g) * 2 - 1)
        # the opponent acted on its own observation (the global state) of the previous step
        assert torch.equal(spy.seen[-1], before)
        assert obs.shape == (8, 35) and r.shape == (8,) and te.shape == tr.shape == (8,)
        assert torch.equal(obs, inner.state())
        if info:
            assert set(info) >= {"final_obs", "done", "episode_return", "episode_length", "episode_metrics"}
            assert info["final_obs"].shape == (8, 35) and info["episode_return"].shape == (8,)
            assert info["episode_return"].dtype == torch.float64
            assert "reward_terms/defender/distance" in info["episode_metrics"] and "outcome/defender_win" in info["episode_metrics"]
            assert "final_state" in info and "outcome" in info  # passed through
            ended += int(info["done"].sum())
    assert ended > 0
    assert env.render(0).shape == (320, 640, 3)
    env.close()


def test_evaluation_flag_is_forwarded():
    env = make_combat_defender(16)
    assert env.evaluation is False
    env.reset(seed=0)
    assert len(env.env.steps.unique()) > 1  # random episode starts in training
    env.evaluation = True
    assert env.env.evaluation is True
    env.reset(seed=0)
    assert (env.env.steps == 0).all()


def test_unknown_learner_names_the_agents():
    with pytest.raises(ValueError, match="attacker, defender"):
        FixedOpponentEnv(BatchedCombat(1), "pilot", attacker_controller)


def test_state_dict_round_trip_resumes_exactly(tmp_path):
    a = make_combat_attacker(8)
    a.reset(seed=3)
    g = torch.Generator().manual_seed(0)
    for _ in range(10):
        a.step(torch.rand(8, 4, generator=g) * 2 - 1)
    torch.save(a.state_dict(), tmp_path / "s.pt")
    b = make_combat_attacker(8)
    assert b.load_state_dict(torch.load(tmp_path / "s.pt", weights_only=True))
    gb = torch.Generator().manual_seed(1)
    g.manual_seed(1)
    for _ in range(40):
        x = a.step(torch.rand(8, 4, generator=g) * 2 - 1)
        y = b.step(torch.rand(8, 4, generator=gb) * 2 - 1)
        assert all(torch.equal(u, v) for u, v in zip(x[:4], y[:4]))


def test_factories_and_a_short_rollout():
    for make, learner, env_id in ((make_combat_defender, "defender", COMBAT_DEFENDER_ID),
                                  (make_combat_attacker, "attacker", COMBAT_ATTACKER_ID)):
        env = make(16, torch.device("cpu"))
        assert env.learner == learner and env.env_id == env_id
        assert env.opponent is (attacker_controller if learner == "defender" else defender_controller)
        obs = env.reset(seed=0)
        episodes = 0
        off = torch.zeros(16, 4)
        off[:, 0] = -1.0  # a learner that cuts its motors: it falls from <= 1.5 m within ~27 steps
        for _ in range(100):
            obs, r, te, tr, info = env.step(off)
            if info:
                episodes += int(info["done"].sum())
                assert torch.isfinite(info["episode_return"]).all()
        assert episodes >= 16 and torch.isfinite(obs).all()


def test_checkpoint_policy_reproduces_the_trained_models_deterministic_actions(tmp_path):
    from reciperl.envs.registry import NATIVE, register_native
    from reciperl.io.rundir import checkpoint_path

    if COMBAT_DEFENDER_ID not in NATIVE:  # until reciperl.envs.native registers the combat ids
        register_native(COMBAT_DEFENDER_ID, make_combat_defender)
    res = reciperl.train("ppo", env=COMBAT_DEFENDER_ID, steps=64, runs_dir=None, eval_episodes=1,
                         overrides={"rollout.num_envs": 4, "rollout.steps_per_env": 16, "update.epochs": 1,
                                    "update.minibatches": 1})
    path = res.trainer.save(checkpoint_path(tmp_path))  # a run directory's checkpoints/last.pt
    obs = make_combat_defender(32).reset(seed=5) + 0.3 * torch.randn(32, 35)
    for source in (tmp_path, path):
        policy = CheckpointPolicy(source)
        assert policy.env_id == COMBAT_DEFENDER_ID and policy.observation_dim == 35 and policy.action_space.shape == (4,)
        got = policy(obs)
        assert got.shape == (32, 4) and not got.requires_grad
        assert torch.equal(got, res.model.act_deterministic(obs).detach())
    # the loaded defender can play the defender side of a fixed-opponent env (here: the attacker learns)
    env = FixedOpponentEnv(BatchedCombat(4, config=FIXED), "attacker", CheckpointPolicy(tmp_path))
    env.reset(seed=0)
    for _ in range(5):
        env.step(torch.zeros(4, 4))


def test_checkpoint_policy_rejects_a_non_checkpoint(tmp_path):
    from reciperl.io.checkpoint import CheckpointError

    bad = tmp_path / "x.pt"
    torch.save({"hello": torch.zeros(1)}, bad)
    with pytest.raises(CheckpointError):
        CheckpointPolicy(bad)


def test_single_env_gym_view_passes_check_env():
    from gymnasium.utils.env_checker import check_env

    from reciperl.envs.drones.combat import make_combat_defender_view

    env = make_combat_defender_view(render_mode="rgb_array")
    check_env(env, skip_render_check=True)
    env.reset(seed=0)
    assert env.render().shape == (320, 640, 3)


def test_agents_constant():
    assert AGENTS == ("attacker", "defender")


def test_the_multiagent_combat_id_takes_checked_env_options():
    from reciperl.envs.gym_adapter import EnvError
    from reciperl.envs.multiagent import COMBAT_ID, make_multiagent_env
    from reciperl.envs.options import EnvOptionError

    env = make_multiagent_env(COMBAT_ID, 3, options={"observation": "egocentric"})
    assert env.observation_space("defender").shape == (21,) and env.env_id == COMBAT_ID
    assert make_multiagent_env(COMBAT_ID, 2).observation_space("attacker").shape == (35,)  # thesis: the global state
    with pytest.raises(EnvOptionError, match="env.nope"):
        make_multiagent_env(COMBAT_ID, 2, options={"nope": 1})
    with pytest.raises(EnvError, match="not a multi-agent env"):
        make_multiagent_env("CartPole-v1", 2)
