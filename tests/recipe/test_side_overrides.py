"""multiagent.side_overrides: one side's learner settings in a self-play recipe, parsed, validated and
applied to that side's learner alone (its optimiser, its noise, its checkpoints), bit-exact on resume."""

import math

import pytest
import torch

from reciperl.io.checkpoint import load_checkpoint
from reciperl.learn.callbacks import Callback
from reciperl.recipe.overrides import RecipeError
from reciperl.recipe.registry import load_recipe
from reciperl.recipe.side_overrides import parse_side_overrides, side_learner_recipe
from reciperl.selfplay.runner import SelfPlayRunner
from reciperl.selfplay.warm_start import side_experts, side_recipe

TINY = ["rollout.num_envs=4", "rollout.steps_per_env=8", "multiagent.chunk_steps=64", "network.hidden=16,16",
        "update.epochs=2", "multiagent.eval_episodes=0", "train.total_steps=192"]
WIDER = "multiagent.side_overrides=attacker:noise.std_init=0.3,attacker:lr.lr=1e-3,defender:advantage.lam=0.8"


def test_items_parse_per_side_and_only_the_named_side_changes():
    assert parse_side_overrides(["attacker:noise.std_init=0.3", " defender : lr.lr = 1e-3"]) == {
        "attacker": {"noise.std_init": "0.3"}, "defender": {"lr.lr": "1e-3"}}
    r = load_recipe("ippo", TINY + [WIDER])
    att, dfd = side_learner_recipe(r, "attacker"), side_learner_recipe(r, "defender")
    assert (att.noise.std_init, att.lr.lr, att.advantage.lam) == (0.3, 1e-3, r.advantage.lam)
    assert (dfd.noise.std_init, dfd.lr.lr, dfd.advantage.lam) == (r.noise.std_init, r.lr.lr, 0.8)
    for s in (att, dfd):  # the shared sections are the run's, and a side's recipe has no overrides of its own
        assert s.rollout == r.rollout and s.network == r.network and s.env == r.env and s.multiagent.side_overrides == ()
    assert side_learner_recipe(load_recipe("ippo", TINY), "attacker") == load_recipe("ippo", TINY)


@pytest.mark.parametrize("item, match", [
    ("attacker=noise.std_init", "is not side:key=value"),
    ("attacker:noise.std_init", "is not side:key=value"),
    (":noise.std_init=0.3", "is not side:key=value"),
    ("attacker:rollout.num_envs=8", "rollout.num_envs, which both sides share"),
    ("attacker:network.hidden=8", "network.hidden, which both sides share"),
    ("attacker:noise=0.3", "noise, which both sides share"),
    ("attacker:noise.std_init=-1", "for the attacker: noise.std_init must be > 0"),
    ("attacker:noise.stdinit=0.3", "unknown recipe key 'noise.stdinit'. Did you mean: noise.std_init"),
    ("attacker:lr.lr=0.1,attacker:lr.lr=0.2", "sets lr.lr of the attacker twice"),
])
def test_a_bad_item_is_one_line_naming_it(item, match):
    with pytest.raises(RecipeError, match=match):
        load_recipe("ippo", TINY + [f"multiagent.side_overrides={item}"])


def test_a_side_the_game_lacks_is_refused_with_the_sides():
    r = load_recipe("ippo", TINY + ["multiagent.side_overrides=pilot:lr.lr=1e-3"])
    with pytest.raises(RecipeError, match="names the side 'pilot'; the sides of reciperl/Combat-v0 are attacker, defender"):
        SelfPlayRunner(r, seed=0)


def test_each_learner_gets_its_sides_settings_and_checkpoints_record_them(tmp_path):
    r = load_recipe("ippo", TINY + [WIDER])
    run = SelfPlayRunner(r, seed=0, run_dir=tmp_path / "run")
    assert run.recipe == r  # the run's recipe keeps the overrides (what recipe.yaml and resume read)
    la, ld = run.learners["attacker"], run.learners["defender"]
    assert math.isclose(la.model.log_std.exp()[0].item(), 0.3, rel_tol=1e-6)
    assert math.isclose(ld.model.log_std.exp()[0].item(), r.noise.std_init, rel_tol=1e-6)
    assert [g["lr"] for g in la.state.optimizer.param_groups][0] == 1e-3
    assert [g["lr"] for g in ld.state.optimizer.param_groups][0] == r.lr.lr
    assert la.recipe.advantage.lam == r.advantage.lam and ld.recipe.advantage.lam == 0.8
    run.learn()
    for side, std in (("attacker", 0.3), ("defender", r.noise.std_init)):
        pol = load_checkpoint(tmp_path / "run" / side / "checkpoints" / "last.pt")
        assert pol["recipe"]["noise"]["std_init"] == std and pol["recipe"]["multiagent"]["side_overrides"] == []
    assert load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")["recipe"]["multiagent"]["side_overrides"] == list(
        r.multiagent.side_overrides)




def test_resume_keeps_each_sides_settings_bit_exactly(tmp_path):
    class Stop(Callback):
        def on_iteration_end(self, runner, stats):
            if runner.iteration == 3:
                raise KeyboardInterrupt

    r = load_recipe("ippo", TINY + [WIDER, "train.total_steps=192"])
    ref = SelfPlayRunner(r, seed=2, run_dir=tmp_path / "ref")
    ref.learn()
    cut = SelfPlayRunner(r, seed=2, run_dir=tmp_path / "cut", callbacks=[Stop()])
    with pytest.raises(KeyboardInterrupt):
        cut.learn()
    again = SelfPlayRunner.from_checkpoint(tmp_path / "cut")
    assert again.learners["attacker"].recipe.lr.lr == 1e-3 and again.learners["defender"].recipe.lr.lr == r.lr.lr
    again.learn()
    for s in ref.sides:
        a, b = ref.learners[s].model.state_dict(), again.learners[s].model.state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a)


def test_the_warm_starts_imitation_starts_from_the_sides_noise():
    r = load_recipe("ippo-engage-warm", ["multiagent.side_overrides=attacker:noise.std_init=0.05"])
    experts = side_experts(r, ("attacker", "defender"))
    assert side_recipe(r, "attacker", experts).noise.std_init == 0.05
    assert side_recipe(r, "defender", experts).noise.std_init == 0.01


def test_a_resumed_key_reaches_every_side_but_a_sides_override_still_wins(tmp_path):
    from reciperl.recipe.overrides import apply_overrides

    r = load_recipe("ippo", TINY + [WIDER, "train.total_steps=64"])
    SelfPlayRunner(r, seed=0, run_dir=tmp_path / "run").learn()
    again = SelfPlayRunner.from_checkpoint(tmp_path / "run", recipe=apply_overrides(r, ["lr.lr=5e-4"]))
    att, dfd = again.learners["attacker"], again.learners["defender"]
    assert att.recipe.lr.lr == 1e-3 and att.state.optimizer.param_groups[0]["lr"] == 1e-3
    assert dfd.recipe.lr.lr == 5e-4 and dfd.state.optimizer.param_groups[0]["lr"] == 5e-4
