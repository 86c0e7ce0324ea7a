"""``reciperl selfplay``: a run directory with both sides, --resume, one-line errors; sweep runs of self-play."""

import json
from pathlib import Path

import pytest
import yaml

from reciperl import cli
from reciperl.cli import selfplay as selfplay_cli
from reciperl.selfplay.population import Population

TINY = ["--set", "rollout.num_envs=4", "--set", "rollout.steps_per_env=8", "--set", "multiagent.chunk_steps=64",
        "--set", "network.hidden=16,16", "--set", "update.epochs=2", "--set", "multiagent.eval_episodes=0"]


@pytest.fixture
def main(monkeypatch):
    """``reciperl`` with the selfplay command registered (whether or not the package registers it yet)."""
    if selfplay_cli not in cli._GROUPS:
        monkeypatch.setattr(cli, "_GROUPS", cli._GROUPS + (selfplay_cli,))
    return cli.main


def test_selfplay_writes_a_run_with_both_sides_and_resumes(main, tmp_path, capsys):
    runs = tmp_path / "runs"
    rc = main(["selfplay", "s-ippo", "--env", "reciperl/Combat-v0", "--steps", "128", "--seed", "1", "--name", "sp",
               "--runs-dir", str(runs), "--no-progress", "--eval-episodes", "1", *TINY])
    assert rc == 0
    out = capsys.readouterr().out
    assert "self-play finished" in out and "defender vs scripted" in out and "attacker population" in out
    run = runs / "sp"
    assert yaml.safe_load((run / "recipe.yaml").read_text())["multiagent"]["pool_prob"] == 0.2
    head = (run / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"attacker/losses/policy", "defender/losses/policy", "defender/charts/learning_rate", "chunk/index",
            "chunk/pooled"} <= set(head)
    for side in ("attacker", "defender"):
        d = run / side
        assert (d / "metrics.csv").exists() and (d / "curve.png").exists() and (d / "checkpoints" / "last.pt").exists()
        assert len(Population.load(d / "population")) == 2
    assert len(json.loads((run / "chunks.json").read_text())) == 2
    ev = json.loads((run / "eval.json").read_text())
    assert set(ev) == {"attacker", "defender"} and ev["defender"]["episodes"] == 1
    assert (run / "checkpoints" / "last.pt").exists()
    # continue the same run to a larger budget
    assert main(["selfplay", "--resume", "sp", "--steps", "192", "--runs-dir", str(runs), "--no-progress",
                 "--eval-episodes", "0"]) == 0
    assert "resumed self-play finished" in capsys.readouterr().out
    assert len(Population.load(run / "defender" / "population")) == 3
    assert len((run / "metrics.csv").read_text().splitlines()) == 1 + 6


@pytest.mark.parametrize("argv, match", [
    (["selfplay"], "give a recipe"),
    (["selfplay", "ippo", "--resume", "x"], "not both"),
    (["selfplay", "ippo", "--env", "CartPole-v1"], "not a multi-agent env"),
    (["selfplay", "ippo", "--set", "multiagent.pool_prob=2"], "multiagent.pool_prob must be in"),
    (["selfplay", "ippo", "--set", "multiagent.pool_side=both"], "unknown recipe key"),
    (["selfplay", "--resume", "nope"], "does not exist"),
    (["selfplay", "ippo", "--set", "env.observation=lidar"], "observation"),
])
def test_bad_input_is_one_error_line(main, tmp_path, capsys, argv, match):
    assert main(argv + ["--runs-dir", str(tmp_path / "runs"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and match in err and err.count("\n") == 1
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())  # no half-made run left


def test_an_interrupted_selfplay_says_how_to_resume(main, tmp_path, capsys, monkeypatch):
    from reciperl.selfplay.runner import SelfPlayRunner

    real = SelfPlayRunner.iterate

    def iterate(self):
        if self.iteration == 2:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(SelfPlayRunner, "iterate", iterate)
    rc = main(["selfplay", "ippo", "--steps", "256", "--name", "cut", "--runs-dir", str(tmp_path), "--no-progress", *TINY])
    assert rc == 130
    assert f"reciperl selfplay --resume {tmp_path / 'cut'}" in capsys.readouterr().err


SWEEP = {
    "name": "sp",
    "base": "ippo",
    "envs": ["reciperl/Combat-v0"],
    "seeds": 1,
    "steps": 64,
    "eval_episodes": 1,
    "overrides": {"rollout": {"num_envs": 4, "steps_per_env": 8}, "update.epochs": 2, "network.hidden": [16, 16],
                  "multiagent.chunk_steps": 32, "multiagent.eval_episodes": 0, "env.observation": "egocentric"},
}


def _sweep_file(tmp_path, **kw):
    f = tmp_path / "sp.yaml"
    f.write_text(yaml.safe_dump({**SWEEP, **kw}, sort_keys=False))
    return f


def test_a_sweep_run_on_a_multiagent_env_is_a_selfplay_run(tmp_path):
    from reciperl.experiments import sweep
    from reciperl.experiments.backends import execute_run
    from reciperl.experiments.spec import SweepError, build_recipe
    from reciperl.recipe.overrides import to_dict

    spec, runs = sweep.plan(_sweep_file(tmp_path))
    (run,) = runs
    recipe = to_dict(build_recipe(run, sweep.base_recipe(spec)))
    res = execute_run(run, recipe, tmp_path / "runs")
    assert res["status"] == "done" and res["steps"] == 64 and res["score_episodes"] == 1
    assert res["score_mean"] == res["eval"]["defender"]["mean_return"]
    assert res["curve"]["key"] == "defender/charts/episodic_return" and res["curve"]["final_step"] == 64
    d = Path(res["run_dir"])
    assert (d / "run.json").exists() and len(Population.load(d / "attacker" / "population")) == 2
    again = execute_run(run, recipe, tmp_path / "runs")  # a finished run's checkpoint: nothing left to train
    assert again["resumed_from"] == 64 and again["steps"] == 64
    with pytest.raises(SweepError, match="observation"):
        sweep.plan(_sweep_file(tmp_path, overrides={**SWEEP["overrides"], "env.observation": "lidar"}))


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["local", "ray"])
def test_selfplay_sweep_on_the_local_and_ray_backends(tmp_path, backend):
    from reciperl.experiments import sweep

    if backend == "ray":
        pytest.importorskip("ray")
    f = _sweep_file(tmp_path, seeds=2)
    res = sweep.run(f, backend=backend, workers=2, root=tmp_path / "sweeps")
    assert res["done"] == res["total"] == 2


def test_a_budget_not_a_multiple_of_the_chunk_says_what_its_tail_did(main, tmp_path, capsys):
    assert selfplay_cli.partial_chunk_steps(96, 64) == 32 and selfplay_cli.partial_chunk_steps(128, 64) == 0
    runs = tmp_path / "runs"
    # 4 envs x 8 steps = 32 per iteration, chunks of 64: 96 steps are one whole chunk and a 32-step tail
    assert main(["selfplay", "ippo", "--steps", "96", "--name", "tail", "--runs-dir", str(runs), "--no-progress",
                 "--eval-episodes", "0", *TINY]) == 0
    out = capsys.readouterr().out
    assert "partial: 32 steps after the last whole chunk" in out
    assert len(Population.load(runs / "tail" / "defender" / "population")) == 1
