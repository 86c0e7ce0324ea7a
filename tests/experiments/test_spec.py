"""Sweep specs: expansion counts, reproducible toggle draws, --scale, and clear plan-time errors."""

import numpy as np
import pytest
import yaml

from reciperl.cli import main
from reciperl.experiments.spec import SweepError, draw_toggles, load_spec, parse_spec
from reciperl.experiments.sweep import format_plan, plan

BASE = {
    "name": "t",
    "base": "ppo",
    "envs": ["CartPole-v1"],
    "seeds": 2,
    "steps": 512,
    "eval_episodes": 2,
    "overrides": {"rollout": {"num_envs": 2, "steps_per_env": 64}},
}


def write(tmp_path, file="sweep.yaml", **changes):
    d = {**BASE, **changes}
    d = {k: v for k, v in d.items() if v is not None}
    p = tmp_path / file
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


def test_expansion_counts(tmp_path):
    f = write(tmp_path, envs=["CartPole-v1", "Pendulum-v1"], seeds=[0, 3, 7],
              grid={"lr.lr": [1e-4, 3e-4], "update.epochs": [2, 4, 8]},
              toggles=["code_level.reward_scale"], runs_per_cell=2)
    spec, runs = plan(f)
    assert spec.num_runs == len(runs) == 2 * 6 * 2 * 3
    assert len({r.run_id for r in runs}) == len(runs)
    assert {r.seed for r in runs} == {0, 3, 7}
    assert {(r.cell["lr.lr"], r.cell["update.epochs"]) for r in runs} == {(a, b) for a in (1e-4, 3e-4) for b in (2, 4, 8)}
    r = runs[0]
    assert r.overrides["rollout.num_envs"] == 2 and r.overrides["lr.lr"] == 1e-4 and "code_level.reward_scale" in r.overrides
    # a count of seeds is range(count); no grid and no toggles is one cell
    spec, runs = plan(write(tmp_path, "b.yaml", seeds=4))
    assert [r.seed for r in runs] == [0, 1, 2, 3] and len(spec.cells) == 1
    text = format_plan(*plan(f))
    assert "72 runs = 2 env(s) x 6 grid cell(s) x 2 draw(s) x 3 seed(s)" in text


def test_toggle_draws_are_reproducible_and_recorded(tmp_path):
    toggles = ["code_level.obs_norm", "code_level.reward_scale",
               {"key": "code_level.adv_norm", "on": "batch", "off": "none"},
               {"name": "clip", "on": {"code_level.grad_clip": 0.5}, "off": {"code_level.grad_clip": 0.0}, "p": 0.25}]
    f = write(tmp_path, grid={"lr.lr": [1e-4, 3e-4]}, toggles=toggles, runs_per_cell=16, toggle_seed=3, seeds=1)
    _, a = plan(f)
    _, b = plan(f)
    assert [r.run_id for r in a] == [r.run_id for r in b]
    assert [r.toggles for r in a] == [r.toggles for r in b]
    # the draw is recorded per run and applied to its overrides
    for r in a:
        assert set(r.toggles) == {"code_level.obs_norm", "code_level.reward_scale", "code_level.adv_norm", "clip"}
        assert r.overrides["code_level.obs_norm"] is r.toggles["code_level.obs_norm"]
        assert r.overrides["code_level.adv_norm"] == ("batch" if r.toggles["code_level.adv_norm"] else "none")
        assert r.overrides["code_level.grad_clip"] == (0.5 if r.toggles["clip"] else 0.0)
    # from numpy.random.default_rng(toggle_seed): cells x draws x toggles uniforms against p
    u = np.random.default_rng(3).random((2, 16, 4))
    expect = u < np.array([0.5, 0.5, 0.5, 0.25])
    got = np.array([[list(r.toggles.values()) for r in a[c * 16:(c + 1) * 16]] for c in range(2)])
    assert (got == expect).all()
    # another toggle seed gives another draw; both draw each toggle on and off
    _, c = plan(write(tmp_path, "b.yaml", grid={"lr.lr": [1e-4, 3e-4]}, toggles=toggles, runs_per_cell=16, toggle_seed=4,
                      seeds=1))
    assert [r.toggles for r in c] != [r.toggles for r in a]
    assert {r.toggles["code_level.obs_norm"] for r in a} == {True, False}


def test_toggle_probability_extremes(tmp_path):
    spec = load_spec(write(tmp_path, toggles=["code_level.obs_norm"], toggle_p=0.0, runs_per_cell=8))
    assert not draw_toggles(spec).any()
    spec = load_spec(write(tmp_path, toggles=[{"key": "code_level.obs_norm", "p": 1.0}], runs_per_cell=8))
    assert draw_toggles(spec).all()


def test_scale_shrinks_steps_and_runs_and_keeps_the_first_draws(tmp_path):
    f = write(tmp_path, steps=10_000, runs_per_cell=10, toggles=["code_level.obs_norm", "code_level.reward_scale"])
    full, runs = plan(f)
    small, sruns = plan(f, scale=0.2)
    assert small.steps == 2000 and small.runs_per_cell == 2 and len(sruns) == 2 * 2
    assert all(r.steps == 2000 for r in sruns)
    assert [r.toggles for r in sruns] == [r.toggles for r in runs if r.draw < 2]
    assert "--scale 0.2" in format_plan(small, sruns)
    for bad in (0, 1.5, -1):
        with pytest.raises(SweepError, match=r"--scale must be in \(0, 1\]"):
            plan(f, scale=bad)


def test_values_are_coerced_and_ids_stable(tmp_path):
    # YAML 1.1 reads 1e-3 as a string: the recipe types it, so the run id does not depend on the spelling
    p = tmp_path / "a.yaml"
    p.write_text("name: t\nbase: ppo\nenvs: [CartPole-v1]\nsteps: 1e3\ngrid:\n  lr.lr: [1e-3]\n")
    q = tmp_path / "b.yaml"
    q.write_text("name: t\nbase: ppo\nenvs: [CartPole-v1]\nsteps: 1000\ngrid:\n  lr.lr: [0.001]\n")
    (ra,), (rb,) = plan(p)[1], plan(q)[1]
    assert ra.overrides["lr.lr"] == 0.001 and ra.steps == 1000
    assert ra.run_id == rb.run_id
    assert parse_spec({"name": "t", "base": "ppo", "envs": "CartPole-v1", "steps": 10}).envs == ["CartPole-v1"]


def test_base_yaml_relative_to_the_sweep_file(tmp_path):
    (tmp_path / "mine.yaml").write_text("extends: ppo\nadvantage: {lam: 0.5}\n")
    spec, runs = plan(write(tmp_path, base="mine.yaml"))
    assert spec.base_id == "mine.yaml" and runs[0].base == "mine.yaml"


BAD = [
    (dict(gird={"lr.lr": [1]}), "unknown key 'gird'. Did you mean: grid"),
    (dict(grid={"lr.lrr": [1e-3]}), "grid axis: unknown recipe key 'lr.lrr'. Did you mean: lr.lr"),
    (dict(toggles=["code_level.obs_nrom"]), "unknown recipe key 'code_level.obs_nrom'. Did you mean: code_level.obs_norm"),
    (dict(overrides={"advantage.lamda": 0.9}), "overrides: unknown recipe key 'advantage.lamda'. Did you mean: advantage.lam"),
    (dict(grid={"lr.lr": [1e-3, -1.0]}), "run with lr.lr=-1.0: lr.lr must be > 0"),
    (dict(grid={"update.epochs": ["ten"]}), "update.epochs='ten' has the wrong type"),
    (dict(grid={"objective.kind": ["clip", "clipp"]}), "objective.kind='clipp' is not valid"),
    (dict(grid={"trust_region.kind": ["trpo"]}), "set value.optimizer=separate"),
    (dict(grid={}), "'grid' is empty"),
    (dict(grid={"lr.lr": []}), "grid axis 'lr.lr' is an empty list"),
    (dict(grid={"lr.lr": 0.1}), "grid axis 'lr.lr' must be a list"),
    (dict(grid={"lr.lr": [1e-3, 1e-3]}), "grid axis 'lr.lr' lists a value twice"),
    (dict(toggles=[]), "'toggles' is empty"),
    (dict(toggles=["code_level.adv_norm"]), "toggle 'code_level.adv_norm' is not a boolean key"),
    (dict(toggles=["code_level.grad_clip"]), "toggle 'code_level.grad_clip' is not a boolean key"),
    (dict(grid={"code_level.obs_norm": [True, False]}, toggles=["code_level.obs_norm"]),
     "'code_level.obs_norm' is both a grid axis and a toggle"),
    (dict(toggles=["code_level.obs_norm", {"key": "code_level.obs_norm"}]), "toggle 'code_level.obs_norm' is listed twice"),
    (dict(overrides={"code_level.obs_norm": False}, toggles=["code_level.obs_norm"]), "'code_level.obs_norm' is both in 'overrides' and a toggle"),
    (dict(grid={"rollout.num_envs": [1, 2]}), "'rollout.num_envs' is both in 'overrides' and a grid axis"),
    (dict(grid={"train.total_steps": [100]}), "set 'steps:' instead"),
    (dict(envs=[]), "'envs' must be a non-empty list"),
    (dict(envs=["CartPole-v9"]), "unknown environment 'CartPole-v9'. Did you mean: CartPole-v1"),
    (dict(envs=["CartPole-v1", "CartPole-v1"]), "'CartPole-v1' is listed twice"),
    (dict(envs=None), "'envs' is required"),
    (dict(seeds=[]), "'seeds' is an empty list"),
    (dict(seeds=0), "'seeds: 0' must be a positive count"),
    (dict(seeds=[1, 2, 1]), "duplicate seed 1"),
    (dict(steps=0), "'steps: 0' must be positive"),
    (dict(steps=-5), "'steps: -5' must be positive"),
    (dict(steps=None), "'steps' (env steps per run) is required"),
    (dict(runs_per_cell=0), "'runs_per_cell: 0' must be positive"),
    (dict(base="ppoo"), "unknown recipe 'ppoo'. Did you mean: ppo"),
    (dict(name=None), "'name' is required"),
    (dict(toggle_p=1.5), "'toggle_p' must be a probability"),
    (dict(toggles=[{"name": "x", "on": {"code_level.grad_clip": 0.5}}]), "'off' must give a value for every key"),
]


@pytest.mark.parametrize("changes, msg", BAD, ids=[m[:40] for _, m in BAD])
def test_bad_sweep_files_fail_at_plan_time(changes, msg, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    f = write(tmp_path, **changes)
    with pytest.raises(SweepError) as e:
        plan(f)
    assert msg in str(e.value) and str(f) in str(e.value)
    # the CLI: one clear line, exit 2, nothing run or written
    assert main(["sweep", "plan", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and msg in err and "Traceback" not in err
    assert main(["sweep", "run", str(f)]) == 2
    assert not (tmp_path / "sweeps").exists()


def test_malformed_files(tmp_path, capsys):
    p = tmp_path / "x.yaml"
    p.write_text("- just\n- a list\n")
    assert main(["sweep", "plan", str(p)]) == 2
    assert "must be a mapping" in capsys.readouterr().err
    p.write_text("name: [unclosed\n")
    assert main(["sweep", "plan", str(p)]) == 2
    assert "not valid YAML" in capsys.readouterr().err
    assert main(["sweep", "plan", str(tmp_path / "missing.yaml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_plan_cli_prints_runs_and_count(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    f = write(tmp_path, grid={"lr.lr": [1e-4, 3e-4]}, toggles=["code_level.obs_norm"], runs_per_cell=3)
    assert main(["sweep", "plan", str(f)]) == 0
    out = capsys.readouterr().out
    _, runs = plan(f)
    assert all(r.run_id in out for r in runs)
    assert "12 runs = 1 env(s) x 2 grid cell(s) x 3 draw(s) x 2 seed(s)" in out
    assert main(["sweep", "plan", str(f), "--scale", "0.5"]) == 0
    assert "8 runs" in capsys.readouterr().out
    assert not (tmp_path / "sweeps").exists()


def test_recursive_anchor_in_a_sweep_file_is_one_clear_error(tmp_path):
    from reciperl.experiments.spec import SweepError, load_spec

    p = tmp_path / "rec.yaml"
    p.write_text("name: rec\nbase: ppo\nenvs: [CartPole-v1]\nseeds: [0]\noverrides: &a\n  x: *a\n")
    with pytest.raises(SweepError, match="recursive YAML anchor"):
        load_spec(p)
