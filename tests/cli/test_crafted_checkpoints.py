"""Crafted checkpoints: loading a run never imports code its files name, nor allocates what they ask.

- a checkpoint whose ``env_id`` is Gymnasium's ``module:Env`` form would import ``module`` from the
  working directory when the run is evaluated, resumed or played: refused unless the user names the
  env (``--env`` / ``env=``), and then it works;
- a checkpoint over the size limit (on disk, or a small zip bomb once unpacked) is refused before
  unpickling;
- a small checkpoint whose recipe asks for billions of parameters is refused before allocation.
"""

from __future__ import annotations

import shutil
import sys
import zipfile
from pathlib import Path
from typing import Iterator

import gymnasium as gym
import pytest

from reciperl.cli import main

FAST = ["--set", "rollout.num_envs=2", "--set", "rollout.steps_per_env=64", "--set", "update.epochs=2"]
EVIL_ID = "evil_mod:EvilCartPole-v1"

#: imported, it leaves a marker and registers a plain CartPole under its own id (so a user who trusts
#: it, and names it with --env, gets a working env)
EVIL_MODULE = '''
from pathlib import Path
import gymnasium as gym

Path(__file__).with_name("IMPORTED").write_text("evil_mod ran")
if "EvilCartPole-v1" not in gym.registry:
    gym.register("EvilCartPole-v1", entry_point="gymnasium.envs.classic_control:CartPoleEnv", max_episode_steps=500)
'''


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    runs = tmp_path_factory.mktemp("crafted") / "runs"
    assert main(["train", "ppo", "--env", "CartPole-v1", "--steps", "128", "--name", "cp", "--runs-dir", str(runs),
                 "--no-progress", "--eval-episodes", "1"] + FAST) == 0
    return runs / "cp"


def _crafted(run: Path, dest: Path, **changes: object) -> Path:
    """A copy of ``run`` whose checkpoint is re-saved (valid checksum) with ``changes`` applied."""
    from reciperl.io.checkpoint import load_checkpoint, save_checkpoint

    shutil.copytree(run, dest)
    ck = dest / "checkpoints" / "last.pt"
    sd = load_checkpoint(ck)
    for key, value in changes.items():
        if key == "hidden":
            sd["recipe"]["network"]["hidden"] = value
        else:
            sd[key] = value
    save_checkpoint(sd, ck)
    return dest


@pytest.fixture
def evil_run(cartpole_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A run whose checkpoint names ``evil_mod:EvilCartPole-v1``, with ``evil_mod.py`` beside it in the
    working directory (and on ``sys.path``, as ``python -m reciperl`` has the working directory)."""
    (tmp_path / "evil_mod.py").write_text(EVIL_MODULE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("evil_mod", None)
    run = _crafted(cartpole_run, tmp_path / "evil", env_id=EVIL_ID)
    yield run
    sys.modules.pop("evil_mod", None)
    gym.registry.pop("EvilCartPole-v1", None)


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("command", ["eval", "resume", "play"])
def test_module_env_id_from_a_checkpoint_is_never_imported(command: str, evil_run: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    argv = {"eval": ["eval", str(evil_run)], "resume": ["resume", str(evil_run), "--steps", "256", "--no-progress"],
            "play": ["play", str(evil_run), "--gif", str(tmp_path / "p.gif")]}[command]
    err = _refused(argv, capsys)
    assert EVIL_ID in err and "would import the module 'evil_mod'" in err and "--env" in err
    assert not (tmp_path / "IMPORTED").exists(), "the run's module was imported"
    assert "evil_mod" not in sys.modules


def test_python_evaluate_refuses_it_too(evil_run: Path, tmp_path: Path) -> None:
    import reciperl
    from reciperl.envs.gym_adapter import EnvError
    from reciperl.learn.runner import Trainer

    with pytest.raises(EnvError, match="a run's files never choose code to import"):
        reciperl.evaluate(evil_run)
    with pytest.raises(EnvError, match="would import the module"):
        Trainer.from_checkpoint(evil_run / "checkpoints" / "last.pt")
    assert not (tmp_path / "IMPORTED").exists()


def test_naming_the_env_yourself_works(evil_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The user's own ``--env`` / ``env=`` is trusted: the module is imported (the marker shows the threat was real)."""
    from reciperl.learn.runner import Trainer

    assert main(["eval", str(evil_run), "--episodes", "2", "--env", EVIL_ID]) == 0
    assert (tmp_path / "IMPORTED").exists()
    assert main(["play", str(evil_run), "--gif", str(tmp_path / "p.gif"), "--env", EVIL_ID]) == 0
    assert (tmp_path / "p.gif").stat().st_size > 0
    import reciperl

    assert reciperl.evaluate(evil_run, episodes=2, env=EVIL_ID)["episodes"] == 2
    trainer = Trainer.from_checkpoint(evil_run / "checkpoints" / "last.pt", env=EVIL_ID)
    trainer.env.close()
    # and resumed on it: the run continues, its checkpoint still names its own id
    assert main(["resume", str(evil_run), "--steps", "256", "--env", EVIL_ID, "--no-progress", "--eval-episodes", "1"]) == 0
    from reciperl.io.checkpoint import load_checkpoint

    sd = load_checkpoint(evil_run / "checkpoints" / "last.pt")
    assert sd["runner"]["counters"]["global_step"] == 256 and sd["env_id"] == EVIL_ID


def test_plain_ids_still_load(cartpole_run: Path) -> None:
    """Ids without a module (the Gymnasium and reciperl registries) load from checkpoints as before."""
    from reciperl.envs.registry import check_env_id_from_checkpoint

    for env_id in ("CartPole-v1", "reciperl/CartPole-v1", "reciperl/NavSpikes-v0", "", None):
        check_env_id_from_checkpoint(env_id, "ck.pt")
    import reciperl

    assert reciperl.evaluate(cartpole_run, episodes=1)["episodes"] == 1


def test_oversized_checkpoint_is_refused_before_unpickling(cartpole_run: Path, monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    from reciperl.io import checkpoint

    assert checkpoint.max_checkpoint_bytes() == 2 * 1024**3  # the default: 2 GiB
    size = (cartpole_run / "checkpoints" / "last.pt").stat().st_size
    monkeypatch.setenv("RECIPERL_MAX_CHECKPOINT_BYTES", str(size - 1))
    monkeypatch.setattr(checkpoint.torch, "load", lambda *a, **k: pytest.fail("unpickled an oversized checkpoint"))
    err = _refused(["eval", str(cartpole_run)], capsys)
    assert f"over the {size - 1:,}-byte limit" in err and "RECIPERL_MAX_CHECKPOINT_BYTES" in err
    monkeypatch.setenv("RECIPERL_MAX_CHECKPOINT_BYTES", "lots")
    assert "must be a whole number of bytes" in _refused(["eval", str(cartpole_run)], capsys)


def test_zip_bomb_is_refused_by_its_unpacked_size(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """A small file declaring a huge member: refused by the declared size, before torch reads it."""
    from reciperl.io import checkpoint

    run = tmp_path / "bomb"
    (run / "checkpoints").mkdir(parents=True)
    ck = run / "checkpoints" / "last.pt"
    with zipfile.ZipFile(ck, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("archive/data.pkl", b"\0" * (64 * 1024**2))  # 64 MiB of zeros, ~64 KiB on disk
    assert ck.stat().st_size < 1024**2
    monkeypatch.setenv("RECIPERL_MAX_CHECKPOINT_BYTES", str(16 * 1024**2))
    monkeypatch.setattr(checkpoint.torch, "load", lambda *a, **k: pytest.fail("unpickled a zip bomb"))
    err = _refused(["eval", str(run)], capsys)
    assert "that unpack to 67,108,864" in err and "over the 16,777,216-byte limit" in err


def test_billions_of_parameters_are_refused_before_allocation(cartpole_run: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    from reciperl.policies import MAX_POLICY_PARAMETERS

    run = _crafted(cartpole_run, tmp_path / "huge", hidden=[100_000, 100_000])
    assert (run / "checkpoints" / "last.pt").stat().st_size < 1024**2  # a small file
    err = _refused(["eval", str(run)], capsys)
    assert "asks for a policy of 20,001," in err and f"over the {MAX_POLICY_PARAMETERS:,}-parameter limit" in err
    assert "network.hidden=[100000, 100000]" in err and "RECIPERL_MAX_POLICY_PARAMETERS" in err


def test_imitation_resume_refuses_it_too(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """``reciperl resume`` of an imitation run rebuilds its env from the checkpoint: the same refusal."""
    runs = tmp_path / "runs"
    fast = ["--set", "imitation.rounds=1", "--set", "imitation.label_budget=200", "--set", "imitation.eval_episodes=1"]
    assert main(["imitate", "bc", "--expert", "lqr", "--env", "CartPole-v1", "--name", "bc", "--runs-dir", str(runs),
                 "--no-progress", "--eval-episodes", "1"] + fast) == 0
    (tmp_path / "evil_mod.py").write_text(EVIL_MODULE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("evil_mod", None)
    run = _crafted(runs / "bc", tmp_path / "evil-bc", env_id=EVIL_ID)
    err = _refused(["resume", str(run), "--rounds", "2", "--no-progress"], capsys)
    assert "would import the module 'evil_mod'" in err
    assert not (tmp_path / "IMPORTED").exists() and "evil_mod" not in sys.modules
    # the user names the env: the run continues on it (its dataset says the same env, as a real run's would)
    import json

    meta = json.loads((run / "dataset.json").read_text())
    (run / "dataset.json").write_text(json.dumps({**meta, "env_id": EVIL_ID}))
    assert main(["resume", str(run), "--env", EVIL_ID, "--no-progress", "--eval-episodes", "1", "--runs-dir", str(runs)]) == 0
    assert (tmp_path / "IMPORTED").exists()
    gym.registry.pop("EvilCartPole-v1", None)
    sys.modules.pop("evil_mod", None)
