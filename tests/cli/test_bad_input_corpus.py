"""Bad values and crafted files: each is refused before any work, in one ``error:`` line naming the fix.

One case = the argv (built from a trained CartPole run and ``tmp_path``), a fragment the message must
hold, and the promise that the refused command created no run directory (``--runs-dir tmp_path/runs``
stays as it was). Every case goes through :func:`reciperl.cli.main`, as a user's command line does.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from reciperl.cli import main

FAST = ["--set", "rollout.num_envs=2", "--set", "rollout.steps_per_env=64", "--set", "update.epochs=2"]


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One tiny trained CartPole run, shared by the cases that need a real checkpoint."""
    runs = tmp_path_factory.mktemp("corpus") / "runs"
    assert main(["train", "ppo", "--env", "CartPole-v1", "--steps", "128", "--name", "cp", "--runs-dir", str(runs),
                 "--no-progress", "--eval-episodes", "1"] + FAST) == 0
    return runs / "cp"


def _train(*extra: str, env: str = "CartPole-v1") -> list[str]:
    return ["train", "ppo", "--env", env, "--steps", "128", "--no-progress"] + FAST + list(extra)


def _dataset(tmp: Path, kind: str) -> str:
    """A dataset whose observations are strings or complex numbers (every other array fine)."""
    from reciperl.imitation.dataset import ARRAYS

    arrays = {k: np.zeros(4, dtype=np.int64) for k in ARRAYS}
    arrays["obs"] = np.array([["a"] * 4] * 4) if kind == "str" else np.zeros((4, 4), dtype=complex)
    path = tmp / f"ds_{kind}.npz"
    np.savez(path, **arrays)
    return str(path)


def _json_file(tmp: Path, name: str, text: str) -> str:
    (tmp / name).parent.mkdir(parents=True, exist_ok=True)
    (tmp / name).write_text(text)
    return str(tmp / name)


DEEP = "[" * 100_000 + "]" * 100_000

#: (id, argv from (run, tmp_path), message fragment)
CASES: list[tuple[str, Callable[[Path, Path], list[str]], str]] = [
    ("eval-episodes-0", lambda run, tmp: ["eval", str(run), "--episodes", "0"], "--episodes (episodes=) must be >= 1 (got 0)"),
    ("eval-episodes-negative", lambda run, tmp: ["eval", str(run), "--episodes", "-2"], "must be >= 1 (got -2)"),
    ("eval-seed-negative", lambda run, tmp: ["eval", str(run), "--seed", "-1"], "--seed (seed=) must be >= 0"),
    ("eval-other-env-spaces", lambda run, tmp: ["eval", str(run), "--env", "Pendulum-v1"],
     "its observation space is Box(3,), the policy's is Box(4,)"),
    ("train-eval-episodes-negative", lambda run, tmp: _train("--eval-episodes", "-3"), "--eval-episodes (eval_episodes=) must be >= 1 (got -3)"),
    ("train-eval-episodes-0", lambda run, tmp: _train("--eval-episodes", "0"), "leave the option out to use the recipe's train.eval_episodes"),
    ("train-seed-negative", lambda run, tmp: _train("--seed", "-1"), "--seed (seed=) must be >= 0 (got -1)"),
    ("env-num-spikes-negative", lambda run, tmp: _train("--set", "env.num_spikes=-5", env="reciperl/NavSpikes-v0"),
     "NavConfig.num_spikes must be >= 0, not -5: give env.num_spikes a value >= 0 (default 20)"),
    ("env-spike-radius-reversed", lambda run, tmp: _train("--set", "env.spike_radius=[0.2,0.1]", env="reciperl/NavSpikes-v0"),
     "low <= high"),
    ("env-cartpole-tau-0", lambda run, tmp: _train("--set", "env.tau=0", env="reciperl/CartPole-v1"), "env.tau a value > 0"),
    ("resume-eval-episodes-0", lambda run, tmp: ["resume", str(run), "--steps", "256", "--eval-episodes", "0", "--no-progress"],
     "--eval-episodes (eval_episodes=) must be >= 1 (got 0)"),
    ("play-seed-negative", lambda run, tmp: ["play", str(run), "--gif", str(tmp / "p.gif"), "--seed", "-1"], "--seed must be >= 0"),
    ("imitate-seed-negative", lambda run, tmp: ["imitate", "bc", "--expert", "lqr", "--env", "CartPole-v1", "--seed", "-1",
                                                "--no-progress"], "--seed must be >= 0 (got -1)"),
    ("imitate-eval-episodes-0", lambda run, tmp: ["imitate", "bc", "--expert", "lqr", "--env", "CartPole-v1",
                                                  "--eval-episodes", "0", "--no-progress"], "--eval-episodes must be >= 1 (got 0)"),
    ("selfplay-seed-negative", lambda run, tmp: ["selfplay", "ippo", "--seed", "-1", "--steps", "10", "--no-progress"],
     "--seed must be >= 0 (got -1)"),
    ("selfplay-eval-episodes-negative", lambda run, tmp: ["selfplay", "ippo", "--eval-episodes", "-1", "--steps", "10",
                                                          "--no-progress"], "--eval-episodes must be >= 0 (got -1)"),
    ("infoplane-k-0", lambda run, tmp: ["infoplane", "--k", "0", "--steps", "64", "--no-progress"], "--k must be >= 1"),
    ("infoplane-test-every-0", lambda run, tmp: ["infoplane", "--test-every", "0", "--steps", "64", "--no-progress"],
     "--test-every must be >= 1"),
    ("infoplane-seed-negative", lambda run, tmp: ["infoplane", "--seed", "-1", "--steps", "64", "--no-progress"], "--seed must be >= 0"),
    ("random-score-episodes-0", lambda run, tmp: ["random-score", "CartPole-v1", "--episodes", "0", "--cache", str(tmp / "rs.json")],
     "--episodes must be >= 1 (got 0)"),
    ("tournament-threads-0", lambda run, tmp: ["tournament", "a", "b", "--threads", "0", "--no-progress"], "--threads must be >= 1"),
    ("sweep-max-retries-negative", lambda run, tmp: ["sweep", "run", _json_file(tmp, "sw.yaml", "name: x\n"), "--max-retries", "-1",
                                                    "--sweeps-dir", str(tmp / "sweeps")], "--max-retries must be a whole number >= 0"),
    ("dataset-of-strings", lambda run, tmp: ["imitate", "bc", "--dataset", _dataset(tmp, "str"), "--env", "CartPole-v1",
                                             "--no-progress"], "non-numeric or complex arrays: obs (<U1)"),
    ("dataset-of-complex", lambda run, tmp: ["imitate", "bc", "--dataset", _dataset(tmp, "complex"), "--env", "CartPole-v1",
                                             "--no-progress"], "obs (complex128)"),
    ("results-json-list", lambda run, tmp: ["ratings", _json_file(tmp, "list.json", "[1, 2]")], "holds a JSON list, not an object"),
    ("results-deeply-nested", lambda run, tmp: ["ratings", _json_file(tmp, "deep.json", DEEP)], "nested too deeply"),
    ("population-json-list", lambda run, tmp: ["tournament", str(Path(_json_file(tmp, "pop/population.json", "[]")).parent),
                                               str(tmp / "pop"), "--no-progress"], "holds a JSON list, not an object"),
    ("population-deeply-nested", lambda run, tmp: ["tournament", str(Path(_json_file(tmp, "deep/population.json", DEEP)).parent),
                                                   str(tmp / "deep"), "--no-progress"], "nested too deeply"),
]


@pytest.mark.parametrize("argv, msg", [pytest.param(f, m, id=i) for i, f, m in CASES])
def test_bad_input_is_refused_before_work(argv: Callable[[Path, Path], list[str]], msg: str, cartpole_run: Path,
                                          tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = tmp_path / "runs"
    runs.mkdir()
    args = argv(cartpole_run, tmp_path)
    before = {p: p.stat().st_mtime_ns for p in cartpole_run.rglob("*")}
    capsys.readouterr()
    assert main(args + ["--runs-dir", str(runs)] if args[0] not in ("random-score", "sweep") else args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    assert msg in err, err
    assert list(runs.iterdir()) == [], "a refused command created a run directory"
    assert not (tmp_path / "rs.json").exists(), "a refused random-score cached a result"
    assert {p: p.stat().st_mtime_ns for p in cartpole_run.rglob("*")} == before, "a refused command changed the run"


def test_tune_refuses_a_changed_direction(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Optuna keeps a stored study's direction and ignores the asked one: the resumed study is refused."""
    pytest.importorskip("optuna")
    space = tmp_path / "space.yaml"
    text = ("steps: 128\neval_every: 4\neval_episodes: 1\noverrides: {rollout.num_envs: 2, rollout.steps_per_env: 64}\n"
            "params:\n  update.epochs: {type: int, low: 1, high: 2}\n")
    space.write_text(text)
    argv = ["tune", "ppo", "--env", "CartPole-v1", "--space", str(space), "--trials", "1", "--study", "s",
            "--tunes-dir", str(tmp_path / "tunes")]
    assert main(argv) == 0
    space.write_text(text + "direction: minimize\n")
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert "study 's'" in err and "created to maximize" in err and "--study NAME" in err
    import optuna

    assert len(optuna.load_study(study_name="s", storage=f"sqlite:///{tmp_path / 'tunes' / 's.sqlite'}").trials) == 1


def test_eval_episodes_zero_is_refused_by_the_api_too() -> None:
    """``reciperl.train(eval_episodes=0)`` is refused like the CLI's (0 never means "the default")."""
    import reciperl

    with pytest.raises(ValueError, match="eval_episodes"):
        reciperl.train("ppo", env="CartPole-v1", steps=128, eval_episodes=0, runs_dir=None)
    with pytest.raises(ValueError, match="episodes"):
        reciperl.evaluate("nowhere", episodes=0)


def test_results_file_json_roundtrip_unchanged(tmp_path: Path) -> None:
    """The checks read a results file as before: an object goes on to the format check."""
    from reciperl.selfplay.tournament import load_results

    p = tmp_path / "r.json"
    p.write_text(json.dumps({"kind": "something-else"}))
    with pytest.raises(ValueError, match="not a tournament results file"):
        load_results(p)


def test_a_device_out_of_memory_is_one_line_naming_the_batch_and_the_run_is_kept(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """CUDA's out-of-memory error (simulated on the CPU: the second update raises it) is one line naming the
    rollout batch, the minibatches and a smaller setting; the first iteration's checkpoint is kept."""
    import torch

    from reciperl.cli import main
    from reciperl.learn.learner import Learner

    real, calls = Learner.update, []

    def update(self, *a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 2.00 GiB (GPU 0; 79.1 GiB total capacity)")
        return real(self, *a, **k)

    monkeypatch.setattr(Learner, "update", update)
    rc = main(["train", "ppo", "--env", "CartPole-v1", "--steps", "1024", "--runs-dir", str(tmp_path), "--name", "oom",
               "--no-progress", "--set", "rollout.num_envs=4", "--set", "rollout.steps_per_env=128", "--set", "update.minibatches=4"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "the device ran out of memory (CUDA out of memory. Tried to allocate 2.00 GiB" in err
    assert "4 x 128 = 512 samples in update.minibatches=4 minibatch(es) of 128" in err and "--set update.minibatches=8" in err
    assert str(tmp_path / "oom" / "checkpoints" / "last.pt") in err and (tmp_path / "oom" / "checkpoints" / "last.pt").exists()
