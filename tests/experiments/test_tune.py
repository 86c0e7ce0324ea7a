"""`reciperl tune`: Optuna search over a space file, resumable SQLite storage, pruning, best recipe YAML."""

from __future__ import annotations

from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna")

from reciperl.experiments.tune import TuneError, load_space, tune  # noqa: E402
from reciperl.recipe.overrides import RecipeError  # noqa: E402
from reciperl.recipe.registry import load_recipe  # noqa: E402

SPACE = """
steps: 1024
eval_every: 4
eval_episodes: 2
sampler_seed: 3
overrides: {rollout.num_envs: 2, rollout.steps_per_env: 64}
params:
  lr.lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
  update.epochs: {type: int, low: 1, high: 3}
"""


def _write(tmp_path: Path, text: str, name: str = "space.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_tune_best_recipe_and_resume(tmp_path: Path, capsys) -> None:
    space = _write(tmp_path, SPACE)
    db = tmp_path / "study.sqlite"
    res = tune("ppo", "CartPole-v1", space, trials=2, storage_path=db, study_name="s", out=tmp_path / "out")
    assert res["n_trials"] == 2 and db.exists()
    progress = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[tune s] trial ")]
    assert len(progress) == 2 and all("(best " in ln and "lr.lr=" in ln for ln in progress)  # one line per trial
    best = load_recipe(str(res["best_recipe"]))
    assert best.lr.lr == pytest.approx(res["best_params"]["lr.lr"])
    assert best.update.epochs == res["best_params"]["update.epochs"]
    assert 1e-4 <= best.lr.lr <= 1e-2 and 1 <= best.update.epochs <= 3
    assert (best.rollout.num_envs, best.rollout.steps_per_env, best.train.total_steps) == (2, 64, 1024)
    rows = (tmp_path / "out" / "trials.csv").read_text().splitlines()
    assert rows[0].startswith("number,state,value") and len(rows) == 3
    # resumable: a second call continues the same study in the same storage
    res2 = tune("ppo", "CartPole-v1", space, trials=1, storage_path=db, study_name="s", out=tmp_path / "out")
    assert res2["n_trials"] == 3
    assert len(optuna.load_study(study_name="s", storage=f"sqlite:///{db}").trials) == 3
    assert res2["best_value"] >= res["best_value"]


class _AlwaysPrune(optuna.pruners.BasePruner):
    def __init__(self) -> None:
        self.calls = 0

    def prune(self, study, trial) -> bool:  # noqa: ANN001
        self.calls += 1
        return True


def test_should_prune_is_consulted_after_each_report(tmp_path: Path) -> None:
    space = _write(tmp_path, SPACE.replace("steps: 1024", "steps: 768"))  # 6 iterations: one report at iteration 4
    pr = _AlwaysPrune()
    res = tune("ppo", "CartPole-v1", space, trials=1, storage_path=tmp_path / "p.sqlite", out=tmp_path / "o", pruner=pr)
    t = res["study"].trials[0]
    assert pr.calls == 1 and t.state == optuna.trial.TrialState.PRUNED
    assert list(t.intermediate_values) == [512]  # reported at the global step of the evaluation
    assert res["best_recipe"] is None and "PRUNED" in (tmp_path / "o" / "trials.csv").read_text()


def test_median_pruner_prunes_a_worse_trial() -> None:
    # the same rule the tuner applies: report(eval, step) then should_prune()
    study = optuna.create_study(direction="maximize", pruner=optuna.pruners.MedianPruner(n_startup_trials=0))
    for good in (10.0, 12.0):
        t = study.ask()
        t.report(good, step=512)
        assert not t.should_prune()
        study.tell(t, good)
    t = study.ask()
    t.report(1.0, step=512)
    assert t.should_prune()


def test_invalid_combination_is_pruned_with_reason(tmp_path: Path) -> None:
    # minibatches > batch size (2 x 8 = 16) is rejected by recipe validation: the trial is pruned, not a crash
    space = _write(tmp_path, """
steps: 64
overrides: {rollout.num_envs: 2, rollout.steps_per_env: 8}
params:
  update.minibatches: {type: categorical, choices: [64]}
""")
    res = tune("ppo", "CartPole-v1", space, trials=1, storage_path=tmp_path / "i.sqlite", out=tmp_path / "o")
    t = res["study"].trials[0]
    assert t.state == optuna.trial.TrialState.PRUNED and "exceeds the batch size" in t.user_attrs["error"]


@pytest.mark.parametrize("params,err,match", [
    ("lr.lrr: {type: float, low: 0.001, high: 0.01}", RecipeError, "lr.lr"),
    ("lr.lr: {type: gaussian, low: 0.001, high: 0.01}", TuneError, "type must be one of"),
    ("lr.lr: {type: float, low: 0.01, high: 0.001}", TuneError, "greater than high"),
    ("lr.lr: {type: float, low: 0.0, high: 0.01, log: true}", TuneError, "log: true needs low > 0"),
    ("update.epochs: {type: int, low: 1.5, high: 3}", TuneError, "must be an integer"),
    ("advantage.kind: {type: categorical, choices: []}", TuneError, "non-empty list"),
    ("lr.lr: 0.001", TuneError, "must be a mapping"),
])
def test_bad_space_files(tmp_path: Path, params: str, err: type, match: str) -> None:
    space = _write(tmp_path, f"params:\n  {params}\n")
    with pytest.raises(err, match=match):
        load_space(space, load_recipe("ppo"))


def test_bad_top_level(tmp_path: Path) -> None:
    r = load_recipe("ppo")
    with pytest.raises(TuneError, match="unknown top-level key 'lr.lr'"):
        load_space(_write(tmp_path, "lr.lr: {type: float, low: 0.001, high: 0.01}\n"), r)
    with pytest.raises(TuneError, match="pruner must be"):
        load_space(_write(tmp_path, "pruner: hyperband\nparams: {lr.lr: {type: float, low: 0.001, high: 0.01}}\n"), r)
    with pytest.raises(RecipeError, match="unknown recipe key"):
        load_space(_write(tmp_path, "overrides: {rollout.num_env: 2}\nparams: {lr.lr: {type: float, low: 0.001, high: 0.01}}\n"), r)
    with pytest.raises(TuneError, match="does not exist"):
        load_space(tmp_path / "missing.yaml", r)


def test_cli_tune(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from reciperl.cli import main

    space = _write(tmp_path, SPACE.replace("steps: 1024", "steps: 256"))
    rc = main(["tune", "ppo", "--env", "CartPole-v1", "--space", str(space), "--trials", "1", "--study", "c",
               "--tunes-dir", str(tmp_path / "tunes")])
    out = capsys.readouterr().out
    assert rc == 0 and "best value" in out and "lr.lr" in out
    assert (tmp_path / "tunes" / "c.sqlite").exists() and (tmp_path / "tunes" / "c" / "best_recipe.yaml").exists()
    bad = _write(tmp_path, "params: {lr.lr: {type: float, low: 1, high: 0}}\n", "bad.yaml")
    assert main(["tune", "ppo", "--env", "CartPole-v1", "--space", str(bad), "--trials", "1",
                 "--tunes-dir", str(tmp_path / "tunes")]) == 2
    assert "greater than high" in capsys.readouterr().err


@pytest.mark.slow
def test_parallel_workers_share_one_study(tmp_path: Path) -> None:
    space = _write(tmp_path, SPACE)
    db = tmp_path / "par.sqlite"
    res = tune("ppo", "CartPole-v1", space, trials=4, storage_path=db, study_name="par", out=tmp_path / "par", workers=2)
    assert res["n_trials"] == 4 and res["best_recipe"] is not None
    states = {t.state for t in optuna.load_study(study_name="par", storage=f"sqlite:///{db}").trials}
    assert states <= {optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED}
    with pytest.raises(TuneError, match="workers must be >= 1"):
        tune("ppo", "CartPole-v1", space, trials=1, storage_path=db, study_name="par", workers=0)


@pytest.mark.slow
def test_ray_backend_runs_the_trials(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    space = _write(tmp_path, SPACE)
    db = tmp_path / "ray.sqlite"
    res = tune("ppo", "CartPole-v1", space, trials=2, storage_path=db, study_name="r", out=tmp_path / "r",
               workers=2, backend="ray")
    assert res["n_trials"] == 2 and (tmp_path / "r" / "trials.csv").exists()
    with pytest.raises(TuneError, match="unknown backend"):
        tune("ppo", "CartPole-v1", space, trials=1, storage_path=db, study_name="r", backend="slurm")


# ------------------------------------------------------------------------------- --storage that is not a database
def _sqlite(path: Path, *stmts: str) -> Path:
    import sqlite3

    con = sqlite3.connect(path)
    for s in stmts:
        con.execute(s)
    con.commit()
    con.close()
    return path


def _bad_storages(tmp_path: Path) -> list[tuple[Path | str, str]]:
    (tmp_path / "notes.txt").write_text("not a database\n")
    (tmp_path / "folder").mkdir()
    _sqlite(tmp_path / "results.sqlite", "CREATE TABLE runs (run_id TEXT)")
    _sqlite(tmp_path / "whole.sqlite", "CREATE TABLE t (x)", *[f"INSERT INTO t VALUES ({i})" for i in range(50)])
    data = (tmp_path / "whole.sqlite").read_bytes()
    (tmp_path / "cut.sqlite").write_bytes(data[:100] + b"\0" * 200)  # a valid header, then garbage
    return [
        (tmp_path / "notes.txt", "is not a SQLite database"),
        (tmp_path / "folder", "is a directory, not a SQLite file"),
        (tmp_path / "missing" / "study.sqlite", f"the folder {tmp_path / 'missing'} does not exist"),
        (tmp_path / "notes.txt" / "study.sqlite", "is a file, not a folder"),
        (tmp_path / "results.sqlite", "not an Optuna study storage (it holds the tables runs)"),
        (tmp_path / "cut.sqlite", "is a damaged SQLite database"),
        (f"sqlite:///{tmp_path / 'x.sqlite'}", "not a URL"),
    ]


def test_storage_that_is_not_a_database_is_one_clear_error(tmp_path: Path) -> None:
    from reciperl.experiments.tune import check_storage

    for storage, words in _bad_storages(tmp_path):
        with pytest.raises(TuneError) as e:
            check_storage(storage)
        assert str(e.value).startswith(f"--storage {storage}") and words in str(e.value), (storage, str(e.value))
    assert not (tmp_path / "missing").exists()  # a typo in an explicit --storage folder starts nothing


def test_storage_that_is_fine(tmp_path: Path) -> None:
    from reciperl.experiments.tune import check_storage

    assert check_storage(tmp_path / "new.sqlite") == tmp_path / "new.sqlite"
    (tmp_path / "empty.sqlite").write_bytes(b"")
    assert check_storage(tmp_path / "empty.sqlite") == tmp_path / "empty.sqlite"
    # an existing study file (the tables Optuna's RDB storage creates; a real one is resumed in the first test)
    _sqlite(tmp_path / "study.sqlite", "CREATE TABLE studies (study_id INTEGER)", "CREATE TABLE alembic_version (v)")
    assert check_storage(tmp_path / "study.sqlite") == tmp_path / "study.sqlite"
    # the default storage (no --storage) may create its tunes folder
    assert check_storage(tmp_path / "tunes" / "s.sqlite", explicit=False) == tmp_path / "tunes" / "s.sqlite"


def test_tune_refuses_a_bad_storage_before_training(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from reciperl.cli import main

    space = _write(tmp_path, SPACE)
    (tmp_path / "notes.txt").write_text("hello\n")
    with pytest.raises(TuneError, match=r"--storage .*notes.txt is not a SQLite database"):
        tune("ppo", "CartPole-v1", space, trials=1, storage_path=tmp_path / "notes.txt", out=tmp_path / "o")
    assert not (tmp_path / "o").exists()
    rc = main(["tune", "ppo", "--env", "CartPole-v1", "--space", str(space), "--trials", "1",
               "--storage", str(tmp_path / "nowhere" / "s.sqlite"), "--tunes-dir", str(tmp_path / "tunes")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith(f"error: --storage {tmp_path / 'nowhere' / 's.sqlite'}") and "\n" not in err


def test_storage_with_a_broken_optuna_schema(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # a file with a 'studies' table looks like an Optuna storage; Optuna then fails inside SQLAlchemy
    # (StorageInternalError from "no such column: studies.study_id"); simulated here, as opening a real
    # RDB storage the first time costs half a second of imports
    import sqlite3

    db = _sqlite(tmp_path / "fake.sqlite", "CREATE TABLE studies (x)")

    def broken(*a: object, **k: object) -> None:
        try:
            raise sqlite3.OperationalError("no such column: studies.study_id")
        except sqlite3.OperationalError as e:
            raise optuna.exceptions.StorageInternalError("An exception is raised during the commit.") from e

    monkeypatch.setattr(optuna, "load_study", broken)
    with pytest.raises(TuneError, match=r"--storage .*fake.sqlite cannot be used as an Optuna study storage "
                                        r"\(no such column: studies.study_id\)"):
        tune("ppo", "CartPole-v1", _write(tmp_path, SPACE), trials=1, storage_path=db, out=tmp_path / "o")


def test_space_file_with_a_recursive_anchor(tmp_path: Path) -> None:
    space = _write(tmp_path, "params: &p {lr.lr: *p}\n")
    with pytest.raises(TuneError, match=rf"search-space file {space} has a recursive YAML anchor"):
        load_space(space, load_recipe("ppo"))
