"""The self-play warm start: each side imitates its expert against the other's, both critics are pre-fitted,
then self-play trains on from those weights."""

import json

import pytest
import torch

import reciperl
from reciperl.io.checkpoint import load_checkpoint
from reciperl.recipe.overrides import RecipeError
from reciperl.recipe.registry import load_recipe
from reciperl.selfplay.runner import SelfPlayRunner, selfplay
from reciperl.selfplay.warm_start import imitate_sides, side_experts, side_recipe, warm_start_selfplay

COMBAT = "reciperl/Combat-v0"
SIDES = ("attacker", "defender")
SMALL = ["rollout.num_envs=8", "rollout.steps_per_env=16", "network.hidden=[32]", "multiagent.chunk_steps=256",
         "multiagent.eval_episodes=2", "imitation.rounds=1", "imitation.epochs=3", "imitation.batch_size=256",
         "imitation.eval_episodes=2", "imitation.value_prefit=2"]


def test_the_experts_are_one_per_side_and_a_mistake_is_one_line():
    r = load_recipe("ippo-engage-warm")
    assert side_experts(r, SIDES) == {"attacker": "builtin:combat-attacker", "defender": "builtin:combat-defender-balanced"}
    for experts, match in ((["attacker=builtin:combat-attacker"], "none for the defender"),
                           (["attacker=builtin:combat-attacker", "defender"], "is not side=expert"),
                           (["pilot=x", "defender=builtin:combat-defender"], "the sides of this game are attacker, defender"),
                           (["attacker=a", "attacker=b", "defender=c"], "names the attacker twice")):
        with pytest.raises(RecipeError, match=match):
            side_experts(load_recipe("ippo-engage-warm", [f"multiagent.experts=[{','.join(experts)}]"]), SIDES)


def test_each_side_imitates_against_the_other_sides_expert():
    r = load_recipe("ippo-engage-warm")
    experts = side_experts(r, SIDES)
    att, dfd = (side_recipe(r, s, experts) for s in SIDES)
    assert dict(att.env)["opponent"] == "builtin:combat-defender-balanced" and att.train.learner == "imitation"
    assert dict(dfd.env)["opponent"] == "builtin:combat-attacker" and dfd.imitation == r.imitation
    assert dict(att.env)["observation"] == "egocentric"  # the self-play game's options, the opponent added


def test_self_play_starts_from_the_imitated_weights_with_prefitted_critics(tmp_path):
    r = load_recipe("ippo-engage-warm", SMALL + ["train.total_steps=1024"])
    imitated = imitate_sides(r, COMBAT, SIDES, seed=0, run_dir=tmp_path)
    runner = SelfPlayRunner(r, COMBAT, seed=0, run_dir=tmp_path)
    fresh = {s: {k: v.clone() for k, v in runner.learners[s].model.state_dict().items()} for s in SIDES}
    summary = warm_start_selfplay(runner, imitated)
    for s in SIDES:
        now, im = runner.learners[s].model.state_dict(), imitated[s][0].state_dict()
        saved = load_checkpoint(tmp_path / s / "imitation" / "checkpoints" / "last.pt")["learner"]["model"]
        actor = [k for k in im if k.startswith("actor") or k == "log_std"]
        assert actor and all(torch.equal(now[k], im[k]) and torch.equal(im[k], saved[k]) for k in actor)
        assert not all(torch.equal(now[k], fresh[s][k]) for k in actor)  # not the fresh initialisation
        critic = [k for k in now if k.startswith("critic")]
        assert critic and not all(torch.equal(now[k], im[k]) for k in critic)  # the pre-fit moved the critic only
        assert len(summary[s]["prefit_loss"]) == 2 and summary[s]["expert"] == side_experts(r, SIDES)[s]
        assert runner.agent_steps[s] == 2 * 8 * 16
    assert runner.iteration == 2 and runner.global_step == 2 * 8 * 16  # the pre-fit's rollouts count in the budget
    assert json.loads((tmp_path / "warm_start.json").read_text())["defender"]["rounds"] == 2
    runner.learn()
    assert runner.global_step == 1024 and runner.chunks and len(runner.populations["attacker"]) >= 1


@pytest.mark.slow  # two whole warm starts (~4 s); the fast suite keeps the weights-and-pre-fit check
def test_the_warm_start_is_deterministic_and_every_entry_point_runs_it(tmp_path):
    over = SMALL + ["imitation.rounds=0", "imitation.value_prefit=1"]
    a = selfplay("ippo-engage-warm", COMBAT, steps=512, seed=3, name="a", overrides=over, runs_dir=tmp_path)
    b = reciperl.train("ippo-engage-warm", env=COMBAT, steps=512, seed=3, name="b", overrides=over, runs_dir=tmp_path)
    assert b.kind == "selfplay"
    for s in SIDES:
        wa, wb = (load_checkpoint(tmp_path / n / s / "checkpoints" / "last.pt")["learner"]["model"] for n in "ab")
        assert all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.mark.parametrize("over, match", [
    (["multiagent.experts=[attacker=builtin:combat-attacker]"], "none for the defender"),
    (["train.learner=imitation"], "learns from rewards"),
])
def test_a_wrong_warm_start_is_one_line_and_leaves_no_run(tmp_path, over, match):
    with pytest.raises(RecipeError, match=match):
        selfplay("ippo-engage-warm", COMBAT, steps=256, overrides=SMALL + over, runs_dir=tmp_path)
    assert not any(tmp_path.iterdir())


def test_an_expert_argument_names_the_per_side_key(tmp_path):
    with pytest.raises(ValueError, match="multiagent.experts"):
        reciperl.train("ippo-engage-warm", env=COMBAT, expert="builtin:combat-attacker", runs_dir=tmp_path)


def test_ctrl_c_during_the_imitation_says_to_run_the_command_again(tmp_path, monkeypatch, capsys):
    # no self-play checkpoint exists yet, so the hint is not `selfplay --resume` of the imitation sub-run
    import reciperl.selfplay.warm_start as ws
    from reciperl.cli import main

    def interrupted(*a, **k):
        e = KeyboardInterrupt("interrupted")
        e.run_dir = tmp_path / "w" / "attacker" / "imitation"  # what the imitation's runner attaches
        raise e

    monkeypatch.setattr(ws, "imitate_sides", interrupted)
    code = main(["selfplay", "ippo-engage-warm", "--steps", "512", "--name", "w", "--runs-dir", str(tmp_path), "--no-progress",
                 *sum((["--set", s] for s in SMALL), [])])
    err = capsys.readouterr().err
    assert code == 130
    assert "before self-play began" in err and "run the same command again" in err and "--resume" not in err
