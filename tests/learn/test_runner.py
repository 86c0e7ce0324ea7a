"""Runner semantics: determinism, bit-exact resume, Ctrl-C checkpoints, divergence detection."""

import gymnasium as gym
import pytest
import torch

from reciperl.io.checkpoint import load_checkpoint
from reciperl.io.rundir import checkpoint_path, create_run_dir
from reciperl.learn.runner import Trainer
from reciperl.learn.updater import DivergenceError
from reciperl.recipe import load_recipe
from reciperl_test_data import NaNAfter

SMALL = ["rollout.num_envs=2", "rollout.steps_per_env=64", "update.epochs=2", "update.minibatches=2"]


def _recipe(name="ppo", extra=(), steps=512):
    return load_recipe(name, SMALL + list(extra) + [f"train.total_steps={steps}"])


def _same(a: Trainer, b: Trainer) -> None:
    sa, sb = a.model.state_dict(), b.model.state_dict()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    assert a.global_step == b.global_step and a.iteration == b.iteration
    assert torch.equal(a.obs, b.obs)


@pytest.mark.parametrize("name, extra", [("ppo", []), ("trpo", []), ("esc", []),
                                          ("ppo", ["code_level.reward_scale=true"])])
def test_same_seed_same_run(name, extra):
    r = _recipe(name, extra)
    a, b = Trainer(r, "CartPole-v1", seed=3), Trainer(r, "CartPole-v1", seed=3)
    a.learn(), b.learn()
    _same(a, b)
    c = Trainer(r, "CartPole-v1", seed=4)
    c.learn()
    assert not torch.equal(a.model.actor_head.weight, c.model.actor_head.weight)


@pytest.mark.parametrize("env, extra", [("CartPole-v1", ["lr.schedule=linear"]),
                                         ("Pendulum-v1", ["code_level.reward_scale=true", "code_level.obs_norm=true"])])
def test_interrupted_and_resumed_equals_uninterrupted(tmp_path, env, extra):
    r = _recipe("ppo", extra, steps=640)  # 5 iterations
    full = Trainer(r, env, seed=1)
    full.learn()
    part = Trainer(r, env, seed=1)
    part.learn(stop_after_iterations=2)
    path = part.save(tmp_path / "ck.pt")
    resumed = Trainer.from_checkpoint(path)
    resumed.learn()
    _same(full, resumed)


def test_n_plus_resume_n_equals_2n(tmp_path):
    """Constant schedules: train N, resume to 2N, equal to a 2N run bit for bit."""
    r = _recipe("ppo", ["lr.schedule=constant"], steps=256)
    a = Trainer(r, "CartPole-v1", seed=0)
    a.learn()
    p = a.save(tmp_path / "n.pt")
    b = Trainer.from_checkpoint(p)
    b.learn(512)
    two_n = Trainer(load_recipe("ppo", SMALL + ["lr.schedule=constant", "train.total_steps=512"]), "CartPole-v1", seed=0)
    two_n.learn()
    _same(two_n, b)


def test_mujoco_env_state_resumes_exactly(tmp_path):
    pytest.importorskip("mujoco")
    r = _recipe("ppo", [], steps=384)
    full = Trainer(r, "Hopper-v5", seed=0)
    full.learn()
    part = Trainer(r, "Hopper-v5", seed=0)
    part.learn(stop_after_iterations=1)
    resumed = Trainer.from_checkpoint(part.save(tmp_path / "h.pt"))
    resumed.learn()
    _same(full, resumed)


def test_ctrl_c_leaves_resumable_checkpoint(tmp_path):
    run = create_run_dir("ctrlc", tmp_path)
    t = Trainer(_recipe("ppo", steps=640), "CartPole-v1", seed=0, run_dir=run)
    calls = {"n": 0}
    orig = t.iterate

    def interrupting():
        if calls["n"] == 2:
            raise KeyboardInterrupt
        calls["n"] += 1
        return orig()

    t.iterate = interrupting  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        t.learn()
    sd = load_checkpoint(checkpoint_path(run))
    assert sd["runner"]["counters"]["iteration"] == 2
    resumed = Trainer.from_checkpoint(checkpoint_path(run), run_dir=run)
    resumed.learn()
    assert resumed.iteration == 5


def test_nan_observation_stops_with_clear_message_and_keeps_checkpoint(tmp_path):
    run = create_run_dir("nan", tmp_path)

    def make():
        return NaNAfter(gym.make("CartPole-v1"), 200)

    r = _recipe("ppo", ["train.checkpoint_every=1"], steps=640)
    t = Trainer(r, make, seed=0, run_dir=run, env_id="nan-cartpole")
    with pytest.raises(DivergenceError, match="NaN/inf observation"):
        t.learn()
    sd = load_checkpoint(checkpoint_path(run))
    # each copy steps 64 times per iteration: its 200th step falls in iteration 4, so 3 is the last good one
    assert sd["runner"]["counters"]["iteration"] == 3
    for v in sd["learner"]["model"].values():
        assert torch.isfinite(v).all()


def test_nan_loss_is_detected():
    t = Trainer(_recipe("ppo", ["lr.lr=1e30", "code_level.grad_clip=0", "code_level.obs_norm=false"]), "CartPole-v1", seed=0)
    with pytest.raises(DivergenceError, match="NaN/inf"):
        t.learn()


def test_box_actions_clipped_at_env_but_stored_unclipped():
    r = _recipe("ppo", ["noise.std_init=5.0", "noise.std_mode=fixed"], steps=128)
    t = Trainer(r, "Pendulum-v1", seed=0)
    s = t.collect()
    assert s.actions.abs().max() > 2.0  # Pendulum's bound is 2: samples beyond it are kept as drawn
    lp = t.dist.log_prob(s.dist_params, s.actions)
    assert torch.allclose(lp, s.logp, atol=1e-5)


def test_truncation_bootstraps_from_final_observation():
    r = _recipe("ppo", ["rollout.num_envs=1", "rollout.steps_per_env=600", "update.minibatches=4"], steps=600)
    t = Trainer(r, lambda: gym.wrappers.TimeLimit(gym.make("CartPole-v1").unwrapped, 20), seed=0, env_id="cp20")
    s = t.collect()
    tr = s.truncated[:, 0].nonzero().squeeze(-1)
    assert len(tr) > 0
    for i in tr.tolist():
        v_final = t.model.value(s.final_obs[i, 0][None])[0]
        assert torch.allclose(s.next_values[i, 0], v_final)
        if i + 1 < 600:
            assert not torch.allclose(s.next_values[i, 0], s.values[i + 1, 0])


def test_evaluation_is_deterministic_and_does_not_touch_training_rng():
    t = Trainer(_recipe(), "CartPole-v1", seed=0)
    before = torch.get_rng_state()
    e1, e2 = t.evaluate(5), t.evaluate(5)
    assert e1 == e2 and e1["episodes"] == 5 and e1["deterministic"]
    assert torch.equal(before, torch.get_rng_state())
