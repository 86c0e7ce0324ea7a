"""The crafted-checkpoint corpus: valid SHA-256, wrong contents, through every loader of every learner kind.

A checkpoint re-saved with :func:`~reciperl.io.checkpoint.save_checkpoint` passes its checksum
whatever it holds, so each case below is a file an attacker (or a bug) could hand to ``reciperl``:
a missing key, integer or float64 weights, a wrong shape, NaN / inf, a wrong type at each key, an
extra weight, a truncated file, a recipe that does not validate. Every case must end in one clear
line (``error: ...`` from the command line, one reciperl exception line from Python): never a
traceback, never a silent accept.

The runs (one per learner kind: policy gradient, self-play, imitation, warm start, Information
Plane) are trained once per session, tiny. The corpus is 10 loader paths x 18 cases = 180: a
resume of every kind (each kind has its own resume code) and ``load`` / ``eval`` / ``play`` /
``export`` on the kinds that reach their other code paths. The fast suite runs 60 of them (six kinds
of damage on every path, ~10 s with the runs); ``-m slow`` the other 120 and the 15 remaining
loader x kind pairs (270 cases). Each path is first checked to work on the untouched checkpoint, so
a refusal is the crafted content's doing. ``python -m benchmarks.crafted_checkpoints`` counts the
outcomes of every case (clean, not one line, tracebacks, silent accepts) on any checkout.
"""

from __future__ import annotations

import copy
import hashlib
import io
import shutil
from pathlib import Path
from typing import Any, Callable

import pytest
import torch

from reciperl.cli import main
from reciperl.io.checkpoint import FORMAT, FORMAT_VERSION, load_checkpoint, save_checkpoint

KINDS = ("pg", "sp", "im", "ws", "ip")  # policy gradient, self-play, imitation, warm start, Information Plane
LOADERS = ("load", "eval", "resume", "play", "export")

#: 10 paths: every kind's resume, and each other loader on the kinds whose code differs (self-play
#: policies load as one per side; the rest share the policy loader)
FAST_PATHS = [("resume", k) for k in KINDS] + [("load", "pg"), ("load", "sp"), ("eval", "im"), ("play", "ws"), ("export", "ip")]
SLOW_PATHS = [(ld, k) for ld in LOADERS for k in KINDS if (ld, k) not in FAST_PATHS]

PG_FAST = ["--set", "rollout.num_envs=2", "--set", "rollout.steps_per_env=64", "--set", "update.epochs=1", "--no-progress"]


def _build(runs: Path) -> dict[str, Path]:
    assert main(["train", "ppo", "--env", "CartPole-v1", "--steps", "128", "--name", "pg", "--runs-dir", str(runs),
                 "--eval-episodes", "1"] + PG_FAST) == 0
    assert main(["selfplay", "ippo", "--steps", "32", "--name", "sp", "--runs-dir", str(runs), "--no-progress",
                 "--set", "rollout.num_envs=4", "--set", "rollout.steps_per_env=8", "--set", "multiagent.chunk_steps=32",
                 "--set", "network.hidden=16,16", "--set", "update.epochs=1", "--set", "multiagent.eval_episodes=0"]) == 0
    assert main(["imitate", "bc", "--expert", "lqr", "--env", "CartPole-v1", "--name", "im", "--runs-dir", str(runs),
                 "--no-progress", "--eval-episodes", "1", "--set", "rollout.num_envs=1", "--set", "imitation.epochs=1",
                 "--set", "imitation.eval_episodes=1"]) == 0
    assert main(["train", "dagger-ppo", "--env", "CartPole-v1", "--expert", "lqr", "--steps", "128", "--name", "ws",
                 "--runs-dir", str(runs), "--eval-episodes", "1", "--set", "imitation.rounds=1", "--set", "imitation.epochs=1",
                 "--set", "imitation.eval_episodes=1", "--set", "imitation.label_budget=100"] + PG_FAST) == 0
    from reciperl.analysis.infoplane import run_infoplane

    run_infoplane(steps=64, overrides=["rollout.steps_per_env=64", "update.epochs=1"], probe=16, figures=False,
                  runs_dir=runs, name="ip")
    return {k: runs / k for k in KINDS}


@pytest.fixture(scope="session")
def crafted_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The five tiny runs, trained once per session (never modified: each case works on a copy)."""
    torch.set_num_threads(1)
    return _build(tmp_path_factory.mktemp("crafted-corpus") / "runs")


# ---------------------------------------------------------------------- the crafted contents
def _models(sd: dict[str, Any]) -> list[dict[str, Any]]:
    out = [sd["learner"]["model"]] if isinstance(sd.get("learner"), dict) else []
    return out + [a["learner"]["model"] for a in (sd.get("agents") or {}).values()]


def _weight(m: dict[str, Any]) -> str:
    return next(k for k, v in m.items() if v.dim() == 2)  # the first layer's weight matrix


def _first_agent(sd: dict[str, Any]) -> dict[str, Any] | None:
    return next(iter(sd["agents"].values())) if "agents" in sd else None


def _set_weight(sd: dict[str, Any], f: Callable[[torch.Tensor], torch.Tensor]) -> None:
    m = _models(sd)[0]
    k = _weight(m)
    m[k] = f(m[k].clone())


def _poke(value: float) -> Callable[[torch.Tensor], torch.Tensor]:
    def f(t: torch.Tensor) -> torch.Tensor:
        t[0, 0] = value
        return t
    return f


def _space_mismatch(sd: dict[str, Any]) -> None:
    spec = sd.get("policy") or _first_agent(sd)["policy"]  # type: ignore[index]
    spec["observation_space"] = {"type": "box", "shape": [7], "low": torch.full((7,), -1.0), "high": torch.full((7,), 1.0),
                                 "dtype": "float32"}


def _at_learner(sd: dict[str, Any], value: Any) -> None:
    agent = _first_agent(sd)
    if agent is not None:
        agent["learner"] = value
    else:
        sd["learner"] = value


def _drop_learner(sd: dict[str, Any]) -> None:
    agent = _first_agent(sd)
    (agent if agent is not None else sd).pop("learner")


def _policy_type(sd: dict[str, Any]) -> None:
    agent = _first_agent(sd)
    (agent if agent is not None else sd)["policy"] = 5


MUTATIONS: dict[str, Callable[[dict[str, Any]], None]] = {
    "missing recipe": lambda sd: sd.pop("recipe"),
    "missing learner": _drop_learner,
    "missing weight": lambda sd: _models(sd)[0].pop(_weight(_models(sd)[0])),
    "int64 weights": lambda sd: _set_weight(sd, lambda t: t.round().long()),
    "float64 weights": lambda sd: _set_weight(sd, lambda t: t.double()),
    "wrong shape": lambda sd: _set_weight(sd, lambda t: torch.cat([t, t[:1]], 0)),
    "spec/weights shape mismatch": _space_mismatch,
    "NaN weight": lambda sd: _set_weight(sd, _poke(float("nan"))),
    "inf weight": lambda sd: _set_weight(sd, _poke(float("inf"))),
    "recipe is text": lambda sd: sd.__setitem__("recipe", "ppo"),
    "env_id is a number": lambda sd: sd.__setitem__("env_id", 123),
    "seed is text": lambda sd: sd.__setitem__("seed", "zero"),
    "policy spec is a number": _policy_type,
    "learner is a list": lambda sd: _at_learner(sd, [1, 2]),
    "runner is text": lambda sd: sd.__setitem__("runner", "none"),
    "extra weight": lambda sd: _models(sd)[0].__setitem__("actor_head.extra", torch.zeros(3)),
    "truncated file": lambda sd: None,  # the file itself is cut (see _craft)
    "recipe does not validate": lambda sd: sd["recipe"]["update"].__setitem__("epochs", -3),
}
assert len(MUTATIONS) == 18 and len(FAST_PATHS) == 10 and len(SLOW_PATHS) == 15


def _target(run: Path, loader: str, kind: str) -> Path:
    """The directory the loader is given: a self-play run's side for the policy loaders (its policy
    checkpoint is what they read), the run itself otherwise."""
    return run / "attacker" if kind == "sp" and loader in ("eval", "play", "export") else run


def _checkpoint(run: Path, loader: str, kind: str) -> Path:
    """The file the case crafts: what the loader reads (``reciperl.load`` of a self-play run reads its sides)."""
    side = kind == "sp" and loader != "resume"
    return (run / "attacker" if side else run) / "checkpoints" / "last.pt"


_ORIGINALS: dict[Path, dict[str, Any]] = {}


def _save(sd: dict[str, Any], path: Path) -> None:
    """:func:`save_checkpoint`'s envelope (a valid SHA-256 over the crafted contents), without its fsync:
    the corpus writes hundreds of files that only this test reads."""
    buf = io.BytesIO()
    torch.save(sd, buf)
    data = buf.getvalue()
    torch.save({"format": FORMAT, "format_version": FORMAT_VERSION, "sha256": hashlib.sha256(data).hexdigest(),
                "payload": torch.frombuffer(bytearray(data), dtype=torch.uint8)}, path)


def _craft(path: Path, mutation: str) -> None:
    if mutation == "truncated file":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
        return
    if path not in _ORIGINALS:
        sd = load_checkpoint(path)
        for k in ("format", "format_version"):
            sd.pop(k, None)
        _ORIGINALS[path] = sd
    sd = copy.deepcopy(_ORIGINALS[path])
    MUTATIONS[mutation](sd)
    _save(sd, path)


def _run_loader(loader: str, kind: str, run: Path, work: Path, capsys: pytest.CaptureFixture[str]) -> tuple[str, str]:
    """``(outcome, message)``: outcome ``accepted`` (exit 0 / a loaded policy) or ``refused`` (exit 2);
    a traceback propagates. ``message`` is everything written to stderr (the Python error's text)."""
    capsys.readouterr()
    target = _target(run, loader, kind)
    if loader == "load":
        import reciperl
        from reciperl.envs.gym_adapter import EnvError
        from reciperl.io.checkpoint import CheckpointError
        from reciperl.recipe.overrides import RecipeError

        try:
            reciperl.load(target)
        except (CheckpointError, RecipeError, EnvError, ValueError) as e:
            return "refused", f"error: {e}\n"
        return "accepted", ""
    side_env = ["--env", "reciperl/CombatAttacker-v0"] if kind == "sp" else []  # a side acts in its single-agent view
    argv = {"eval": ["eval", str(target), "--episodes", "1"] + side_env,
            "play": ["play", str(target), "--gif", str(work / "p.gif"), "--episodes", "1"] + side_env,
            "export": ["export", str(target), "--torchscript", "--out", str(work / "export")],
            "resume": ["resume", str(target), "--no-progress", "--runs-dir", str(work)]
            + ({"sp": ["--steps", "64"], "im": ["--eval-episodes", "1"], "ws": ["--eval-episodes", "1"]}.get(kind, ["--steps", "192", "--eval-episodes", "1"]))}[loader]
    rc = main(argv)
    return ("accepted" if rc == 0 else "refused"), capsys.readouterr().err


def _one_clear_line(err: str) -> bool:
    return err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err


@pytest.fixture(scope="module")
def workspace(crafted_runs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One copy of every run for this module's cases (each case restores the file it crafted)."""
    root = tmp_path_factory.mktemp("crafted-work")
    for kind, run in crafted_runs.items():
        shutil.copytree(run, root / kind)
    return root


def _case(loader: str, kind: str, mutation: str, workspace: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = workspace / kind
    path = _checkpoint(run, loader, kind)
    original = path.read_bytes()
    try:
        _craft(path, mutation)
        outcome, err = _run_loader(loader, kind, run, workspace / "out", capsys)
    finally:
        path.write_bytes(original)
    assert outcome == "refused", f"silent accept: {loader} of a {kind} run with {mutation}"
    assert _one_clear_line(err), f"not one clear line: {err!r}"


def _controls() -> list[Any]:
    """Every path; the resumes (which train on) and the slow pairs in the slow suite: each kind's own
    tests resume its untouched runs in the fast one."""
    return [pytest.param(ld, k, marks=pytest.mark.slow if (ld, k) in SLOW_PATHS or ld == "resume" else (), id=f"{ld}-{k}")
            for ld, k in FAST_PATHS + SLOW_PATHS]


@pytest.mark.parametrize("loader, kind", _controls())
def test_the_untouched_checkpoint_works(loader: str, kind: str, crafted_runs: dict[str, Path], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """The control: each loader path accepts its run as trained (on a copy: a resume goes on training),
    so every refusal below is the crafting's."""
    run = tmp_path / kind
    shutil.copytree(crafted_runs[kind], run)
    outcome, err = _run_loader(loader, kind, run, tmp_path, capsys)
    assert outcome == "accepted", err


def _corpus(paths: list[tuple[str, str]], slow: bool = False) -> list[Any]:
    """(loader, kind, mutation) cases; outside the fast selection they are marked slow."""
    out = []
    for loader, kind in paths:
        for m in MUTATIONS:
            fast = not slow and m in FAST_MUTATIONS
            out.append(pytest.param(loader, kind, m, marks=() if fast else pytest.mark.slow, id=f"{loader}-{kind}-{m}"))
    return out


#: the cases of the fast suite: one of each kind of damage on every path of the corpus (60 of its 180)
FAST_MUTATIONS = ("missing weight", "int64 weights", "wrong shape", "NaN weight", "recipe is text", "truncated file")


@pytest.mark.parametrize("loader, kind, mutation", _corpus(FAST_PATHS))
def test_a_crafted_checkpoint_is_one_clear_line(loader: str, kind: str, mutation: str, workspace: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """The corpus of 180: 10 paths x 18 cases (60 in the fast suite, the rest with -m slow: ~25 s here)."""
    _case(loader, kind, mutation, workspace, capsys)


@pytest.mark.parametrize("loader, kind, mutation", _corpus(SLOW_PATHS, slow=True))
def test_a_crafted_checkpoint_is_one_clear_line_everywhere(loader: str, kind: str, mutation: str, workspace: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """The 15 other loader x kind pairs: 270 more cases (slow: ~40 s on a 2-core shared CPU)."""
    _case(loader, kind, mutation, workspace, capsys)


def test_the_crafted_envelope_is_the_one_save_checkpoint_writes(tmp_path: Path) -> None:
    """The corpus's writer (no fsync) makes the same file as :func:`save_checkpoint`: its checksum is valid."""
    sd = {"recipe": {}, "seed": 1, "learner": {"model": {"w": torch.ones(2, 2)}}}
    _save(sd, tmp_path / "a.pt")
    save_checkpoint(sd, tmp_path / "b.pt")
    a, b = (load_checkpoint(tmp_path / f) for f in ("a.pt", "b.pt"))
    assert a["seed"] == b["seed"] == 1 and torch.equal(a["learner"]["model"]["w"], b["learner"]["model"]["w"])
