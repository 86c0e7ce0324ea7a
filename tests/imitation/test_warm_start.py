"""One entry point for every kind of run, and the warm start: imitation rounds, a value pre-fit, then PPO
from the imitated actor."""

import pytest
import torch

import reciperl
from reciperl.experts.lqr import CartPoleLQR
from reciperl.imitation.warm_start import warm_start_trainer
from reciperl.io.checkpoint import load_checkpoint
from reciperl.recipe.registry import load_recipe

TWIN = "reciperl/CartPole-v1"
SMALL = ["rollout.num_envs=4", "rollout.steps_per_env=128", "imitation.rounds=1", "imitation.epochs=20",
         "imitation.eval_episodes=2", "imitation.value_prefit=3"]


def test_the_rl_phase_starts_from_the_imitated_actor_with_a_prefitted_critic(tmp_path):
    r = load_recipe("dagger-ppo", SMALL + ["train.total_steps=2560"])
    trainer, info = warm_start_trainer(r, TWIN, CartPoleLQR(), seed=0, run_dir=tmp_path)
    imitated = load_checkpoint(tmp_path / "imitation" / "checkpoints" / "last.pt")["learner"]["model"]
    now = trainer.learner.model.state_dict()
    actor = [k for k in imitated if k.startswith("actor") or k == "log_std"]
    assert actor and all(torch.equal(now[k], imitated[k]) for k in actor)  # the imitated actor, bit for bit
    assert now["obs_norm.count"] > imitated["obs_norm.count"]  # the normaliser goes on from the dataset's moments
    losses = info["prefit_loss"]
    assert len(losses) == 3 and losses[-1] < 0.7 * losses[0]  # the critic learns the imitated policy's returns
    assert trainer.iteration == 3 and trainer.global_step == 3 * 4 * 128  # the pre-fit's rollouts count in the budget
    trainer.learn()
    assert trainer.iteration == trainer.num_iterations == 5
    assert trainer.episode_stats.returns and min(trainer.episode_stats.returns) > 100  # PPO goes on from an expert-like actor


def test_imitation_lr_and_a_frozen_normaliser_for_the_policy_gradient_phase(tmp_path):
    r = load_recipe("dagger-ppo", SMALL + ["imitation.rounds=0", "imitation.value_prefit=1", "imitation.lr=0.002",
                                           "lr.lr=1e-5", "lr.schedule=constant", "train.total_steps=1024",
                                           "code_level.obs_norm_until=1"])
    trainer, _ = warm_start_trainer(r, TWIN, CartPoleLQR(), seed=0, run_dir=tmp_path)
    imitated = load_checkpoint(tmp_path / "imitation" / "checkpoints" / "last.pt")["learner"]
    assert [g["lr"] for g in imitated["optimizer"]["param_groups"]] == [0.002]  # the supervised fit ran at imitation.lr
    assert [g["lr"] for g in trainer.learner.state.optimizer.param_groups] == [1e-5]  # PPO at lr.lr
    trainer.learn()
    now = trainer.learner.model.state_dict()
    assert imitated["model"]["obs_norm.count"] > 1000  # the dataset's moments ...
    for k in ("obs_norm.mean", "obs_norm.var", "obs_norm.count"):  # ... are kept through the pre-fit and PPO
        assert torch.equal(now[k], imitated["model"][k])
    with pytest.raises(ValueError, match="imitation.lr"):
        load_recipe("dagger-ppo", ["imitation.lr=-1"])


def test_one_entry_point_trains_every_kind(tmp_path):
    ws = reciperl.train("dagger-ppo", env=TWIN, steps=1024, expert="lqr", runs_dir=tmp_path, name="ws", eval_episodes=2,
                        overrides=SMALL + ["imitation.rounds=0", "imitation.epochs=5", "imitation.value_prefit=1"])
    assert ws.kind == "warm_start" and ws.info["rounds"] == 1 and ws.steps == 1024
    assert (tmp_path / "ws" / "imitation" / "dataset.npz").exists() and (tmp_path / "ws" / "eval.json").exists()
    im = reciperl.train("dagger", env=TWIN, expert=CartPoleLQR(), runs_dir=None,
                        overrides=["rollout.num_envs=1", "imitation.rounds=1", "imitation.epochs=5", "imitation.eval_episodes=1"])
    assert im.kind == "imitation" and im.steps == im.info["labels"] == len(im.runner.dataset)
    sp = reciperl.train("ippo", env="reciperl/Combat-v0", steps=256, runs_dir=None,
                        overrides=["rollout.num_envs=4", "rollout.steps_per_env=8", "multiagent.chunk_steps=64",
                                   "multiagent.eval_episodes=1", "network.hidden=[16]"])
    assert sp.kind == "selfplay" and set(sp.eval) == {"attacker", "defender"} and sp.steps == 256


@pytest.mark.parametrize("recipe, env, kw, match", [
    ("ppo", TWIN, {"expert": "lqr"}, "learns from rewards"),
    ("ippo", "reciperl/Combat-v0", {"expert": "lqr"}, "multi-agent env"),
    ("dagger-ppo", TWIN, {}, "imitates an expert first"),
    ("dagger", TWIN, {}, "needs an expert"),
])
def test_a_wrong_combination_is_one_line_and_leaves_no_run(tmp_path, recipe, env, kw, match):
    with pytest.raises(ValueError, match=match):
        reciperl.train(recipe, env=env, runs_dir=tmp_path, **kw)
    assert not any(tmp_path.iterdir())
