"""Imitation runs: BC and DAgger learn CartPole from the LQR, datasets add up, budgets hold, resume is exact."""

import pytest
import torch

import reciperl
from reciperl.experts.lqr import CartPoleLQR
from reciperl.imitation.dataset import load_dataset
from reciperl.imitation.run import ImitationRun, finish_imitation
from reciperl.io.checkpoint import load_checkpoint
from reciperl.io.rundir import checkpoint_path
from reciperl.recipe import load_recipe

TWIN = "reciperl/CartPole-v1"


LQR = object()


def _run(preset, overrides=(), expert=LQR, run_dir=None, seed=0, **kw):
    r = load_recipe(preset, ["rollout.num_envs=1", *overrides])
    return ImitationRun(r, TWIN, CartPoleLQR() if expert is LQR else expert, seed=seed, run_dir=run_dir, **kw)


def test_dagger_reaches_the_experts_500_and_datasets_add_up_over_rounds(tmp_path):
    run = _run("dagger", ["imitation.rounds=3", "imitation.epochs=30", "imitation.eval_episodes=4"], run_dir=tmp_path)
    out = finish_imitation(run, eval_episodes=10)
    assert out["eval"]["mean_return"] == 500.0  # the learning check: DAgger reaches the expert on seed 0
    per_round = [int(h["imitation/round_labels"]) for h in run.history]
    assert sum(per_round) == out["labels"] == len(run.dataset)
    assert [int(h["imitation/dataset_size"]) for h in run.history] == [sum(per_round[: i + 1]) for i in range(4)]
    assert run.dataset.labels_per_round() == dict(enumerate(per_round))
    on_disk = load_dataset(tmp_path / "dataset.npz")
    assert len(on_disk) == out["labels"] and torch.equal(on_disk.expert_actions, CartPoleLQR()(on_disk.obs))
    assert not bool(run.dataset.expert_acted[run.dataset.round > 0].any())  # beta = 0 after round 0 ("first")
    # the run directory is an ordinary one: the student loads, evaluates and exports like any run
    policy = reciperl.load(tmp_path)
    assert policy(torch.zeros(3, 4)).shape == (3,)
    assert (tmp_path / "curve.png").exists() and (tmp_path / "eval.json").exists()


def test_bc_with_enough_labels_balances():
    bc = finish_imitation(_run("bc", ["imitation.episodes_per_round=10", "imitation.epochs=15", "imitation.batch_size=128",
                                          "imitation.eval_episodes=2"]), eval_episodes=10)
    assert bc["labels"] == 5000 and bc["eval"]["mean_return"] >= 475  # 10 expert episodes are enough for BC


def test_label_budget_bounds_the_run_and_cuts_the_last_round():
    run = _run("dagger", ["imitation.rounds=50", "imitation.label_budget=800", "imitation.epochs=2",
                          "imitation.eval_episodes=1"])
    out = run.learn()
    assert out["labels"] == len(run.dataset) == 800
    assert out["rounds"] < 51


def test_from_scratch_rounds_reinitialise_and_leave_the_global_rng_alone():
    run = _run("dagger", ["imitation.rounds=1", "imitation.warm_start=false", "imitation.epochs=2"])
    run.run_round()
    state = torch.get_rng_state()
    before = run.learner.state.policy_flat.data.clone()
    run.reinitialise(1)
    assert not torch.equal(before, run.learner.state.policy_flat.data)
    assert torch.equal(state, torch.get_rng_state())


def _interrupting(after_calls):
    lqr, calls = CartPoleLQR(), [0]

    def expert(obs):
        calls[0] += 1
        if calls[0] == after_calls:
            raise KeyboardInterrupt
        return lqr(obs)
    expert.name, expert.observation_space, expert.action_space = "lqr", lqr.observation_space, lqr.action_space
    return expert


def test_ctrl_c_keeps_the_last_round_and_resume_equals_an_uninterrupted_run(tmp_path):
    over = ["imitation.rounds=2", "imitation.epochs=5", "imitation.eval_episodes=2"]
    full = _run("dagger", over, run_dir=tmp_path / "full")
    full.learn()
    probe = _run("dagger", over)  # how many expert calls rounds 0 and 1 take
    probe.run_round()
    probe.run_round()
    calls = probe.history[0]["imitation/round_labels"] + probe.history[1]["imitation/round_labels"]  # one env: a call per label
    cut = _run("dagger", over, expert=_interrupting(int(calls) + 5), run_dir=tmp_path / "cut")
    with pytest.raises(KeyboardInterrupt) as e:
        cut.learn()
    assert e.value.run_dir == tmp_path / "cut"
    sd = load_checkpoint(checkpoint_path(tmp_path / "cut"))
    assert sd["imitation"]["round"] == 2 and not sd["imitation"]["finished"]  # rounds 0 and 1 completed
    resumed = ImitationRun.from_checkpoint(tmp_path / "cut", expert=CartPoleLQR())
    assert len(resumed.dataset) == sd["imitation"]["labels"]
    resumed.learn()
    assert torch.equal(resumed.learner.state.policy_flat.data, full.learner.state.policy_flat.data)
    assert torch.equal(resumed.dataset.obs, full.dataset.obs)
    assert [h["eval/mean_return"] for h in resumed.history] == [h["eval/mean_return"] for h in full.history]


def test_a_finished_run_extended_by_rounds_refits_from_its_policy_and_keeps_its_dataset(tmp_path):
    over = ["imitation.rounds=1", "imitation.epochs=3", "imitation.eval_episodes=1"]
    run = _run("dagger", over, run_dir=tmp_path)
    run.learn()
    labels, best = run.labels, run.best["model"]
    more = ImitationRun.from_checkpoint(tmp_path, expert=CartPoleLQR())
    with pytest.raises(ValueError, match="already has imitation.rounds=1"):
        more.extend(1)
    more.extend(3)
    assert not more.finished and more.num_rounds == 4
    assert all(torch.equal(v, best[k]) for k, v in more.model.state_dict().items())  # it goes on from the run's policy
    more.learn()
    assert [h["imitation/round"] for h in more.history] == [0, 1, 2, 3] and more.labels > labels
    assert len(more.dataset) == more.labels and more.dataset.labels_per_round()[0] == run.dataset.labels_per_round()[0]
    sd = load_checkpoint(checkpoint_path(tmp_path))
    assert sd["recipe"]["imitation"]["rounds"] == 3 and sd["imitation"]["round"] == 4 and sd["imitation"]["finished"]
    with pytest.raises(ValueError, match="round 0 only"):
        _run("bc", ["imitation.epochs=1"]).extend(2)


def test_resume_rounds_on_the_command_line(tmp_path, capsys):
    from reciperl.cli import main

    common = ["--env", TWIN, "--runs-dir", str(tmp_path), "--no-progress", "--set", "rollout.num_envs=1"]
    assert main(["imitate", "dagger", "--expert", "lqr", "--name", "d", "--set", "imitation.rounds=1",
                 "--set", "imitation.epochs=2", "--set", "imitation.eval_episodes=1", "--eval-episodes", "1", *common]) == 0
    assert main(["resume", "d", "--rounds", "2", "--runs-dir", str(tmp_path), "--no-progress", "--eval-episodes", "1"]) == 0
    assert load_checkpoint(checkpoint_path(tmp_path / "d"))["imitation"]["round"] == 3
    capsys.readouterr()
    assert main(["resume", "d", "--steps", "100", "--runs-dir", str(tmp_path)]) == 2
    assert "extend it with --rounds N" in capsys.readouterr().err
    assert main(["train", "ppo", "--name", "p", "--steps", "64", "--eval-episodes", "1", *common[:-2],
                 "--set", "rollout.num_envs=1", "--set", "rollout.steps_per_env=64"]) == 0
    capsys.readouterr()
    assert main(["resume", "p", "--rounds", "2", "--runs-dir", str(tmp_path)]) == 2
    assert "--rounds extends imitation runs" in capsys.readouterr().err


def test_bc_from_a_recorded_dataset_and_the_expert_check(tmp_path):
    from reciperl.envs.registry import make_vec_env
    from reciperl.experts import ExpertError, builtin_expert
    from reciperl.imitation.collect import collect_round

    d, _ = collect_round(make_vec_env(TWIN, 1), CartPoleLQR(), None, 1.0, 2, torch.Generator())
    d.provenance.update({"expert": "lqr", "env_id": TWIN})
    path = d.save(tmp_path / "lqr.npz")
    run = _run("bc", ["imitation.epochs=5"], expert=None, dataset=path)
    out = run.learn()
    assert out["labels"] == 1000 and run.expert_name == "lqr"
    with pytest.raises(ValueError, match="needs an expert"):
        _run("dagger", expert=None)
    with pytest.raises(ExpertError, match="Box\\(12,\\)"):
        _run("bc", expert=builtin_expert("hover-pd"))
