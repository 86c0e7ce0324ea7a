"""One loop steps environments: outside ``reciperl/envs`` and ``reciperl/evaluate`` only the Runner and
the batched tournament call an env's ``step``.

Training (single-agent, self-play, imitation, its collection rounds) runs on
:class:`~reciperl.learn.runner.Runner`; every score (periodic evaluation, the Information Plane's
test stage, the random score J_random) comes from
:func:`~reciperl.evaluate.evaluation.evaluate_policy`; the tournament plays its batched matches in
:mod:`reciperl.selfplay.tournament`. A second stepping loop elsewhere would re-implement the episode
bookkeeping (auto-reset, final observations, episode statistics) and drift from it. This test wraps
the ``step`` of every env class (the native ones under ``reciperl/envs``, the Gymnasium adapter,
Gymnasium's own wrappers, base envs and vector envs), runs tiny versions of the commands, and checks
the module that called each ``step``.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import sys
from collections import Counter
from collections.abc import Callable
from types import FrameType
from typing import Any

import gymnasium as gym
import pytest

import reciperl.envs
from reciperl.cli import main

#: the modules that may step an env, besides every module under these packages
ALLOWED_MODULES = {"reciperl.learn.runner", "reciperl.selfplay.tournament"}
ALLOWED_PACKAGES = ("reciperl.envs", "reciperl.evaluate")


def _allowed(module: str) -> bool:
    return module in ALLOWED_MODULES or any(module == p or module.startswith(p + ".") for p in ALLOWED_PACKAGES)


def _env_classes() -> list[type]:
    """Every class under ``reciperl/envs`` that defines its own ``step`` and ``reset`` (an env), plus
    Gymnasium's: wrappers, vector envs and the base envs the commands below make."""
    found: list[type] = []
    for info in pkgutil.walk_packages(reciperl.envs.__path__, "reciperl.envs."):
        try:
            mod = importlib.import_module(info.name)
        except ImportError:  # an optional dependency (pettingzoo) that is not installed
            continue
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if cls.__module__ == mod.__name__ and "step" in cls.__dict__ and hasattr(cls, "reset") \
                    and not getattr(cls, "_is_protocol", False):
                found.append(cls)
    from gymnasium.envs.classic_control.cartpole import CartPoleEnv

    found += [gym.Wrapper, gym.vector.SyncVectorEnv, gym.vector.VectorWrapper, CartPoleEnv]
    return list(dict.fromkeys(found))


def _stepping_module(frame: FrameType | None) -> str:
    """The module of the first caller outside Gymnasium (its wrappers step what they wrap) and outside
    this test's own recording wrappers (a wrapped Gymnasium wrapper stepping a wrapped env)."""
    while frame is not None and (frame.f_globals.get("__name__", "").split(".")[0] == "gymnasium"
                                 or frame.f_code.co_name == "recorded" and frame.f_globals.get("__name__") == __name__):
        frame = frame.f_back
    return frame.f_globals.get("__name__", "?") if frame is not None else "?"


@pytest.fixture
def callers(monkeypatch: pytest.MonkeyPatch) -> Counter:
    """``Counter`` of (calling module, env class) for every ``step`` of a wrapped env class."""
    seen: Counter = Counter()

    def wrap(cls: type, step: Callable[..., Any]) -> Callable[..., Any]:
        def recorded(self: Any, *args: Any, **kwargs: Any) -> Any:
            seen[(_stepping_module(sys._getframe(1)), cls.__qualname__)] += 1
            return step(self, *args, **kwargs)

        return recorded

    classes = _env_classes()
    assert {"GymVecEnv", "BatchedCartPole", "Wrapper"} <= {c.__name__ for c in classes}
    for cls in classes:
        monkeypatch.setattr(cls, "step", wrap(cls, cls.__dict__["step"]))
    # the CartPole twin's physics: a stepping loop that re-implements the twin (its dynamics and
    # termination, called from outside the env) is a second env, and is caught here
    from reciperl.envs.native import cartpole

    dynamics = cartpole.dynamics

    def recorded(*args: Any, **kwargs: Any) -> Any:
        seen[(_stepping_module(sys._getframe(1)), "cartpole.dynamics")] += 1
        return dynamics(*args, **kwargs)

    monkeypatch.setattr(cartpole, "dynamics", recorded)
    return seen


def test_only_the_runner_and_the_tournament_step_environments(tmp_path, callers, capsys):
    runs = str(tmp_path / "runs")
    tiny = ["--runs-dir", runs, "--no-progress", "--set", "rollout.num_envs=2", "--set", "rollout.steps_per_env=32",
            "--set", "update.epochs=1"]
    assert main(["train", "ppo", "--env", "CartPole-v1", "--steps", "64", "--name", "t", "--eval-episodes", "1", *tiny]) == 0
    assert main(["eval", str(tmp_path / "runs" / "t"), "--episodes", "1"]) == 0
    assert main(["selfplay", "s-ippo", "--env", "reciperl/Combat-v0", "--steps", "64", "--name", "sp", "--eval-episodes", "1",
                 "--runs-dir", runs, "--no-progress", "--set", "rollout.num_envs=4", "--set", "rollout.steps_per_env=8",
                 "--set", "multiagent.chunk_steps=32", "--set", "network.hidden=16,16", "--set", "update.epochs=1",
                 "--set", "multiagent.eval_episodes=0"]) == 0
    assert main(["tournament", str(tmp_path / "runs" / "sp"), str(tmp_path / "runs" / "sp"), "--matches", "1", "--envs", "2",
                 "--out", str(tmp_path / "tournament.json"), "--runs-dir", runs, "--no-progress"]) == 0
    assert main(["imitate", "dagger", "--expert", "lqr", "--env", "CartPole-v1", "--name", "d", "--runs-dir", runs,
                 "--no-progress", "--eval-episodes", "1", "--set", "rollout.num_envs=1", "--set", "imitation.rounds=1",
                 "--set", "imitation.epochs=1", "--set", "imitation.eval_episodes=1"]) == 0
    assert main(["collect", "--expert", "lqr", "--env", "CartPole-v1", "--episodes", "1", "--out", str(tmp_path / "d.npz")]) == 0
    assert main(["infoplane", "--runs-dir", runs, "--name", "ip", "--steps", "128", "--set", "rollout.steps_per_env=128",
                 "--set", "update.epochs=1", "--probe", "16", "--no-figures", "--no-progress"]) == 0
    assert main(["random-score", "CartPole-v1", "--episodes", "2", "--cache", str(tmp_path / "random.json")]) == 0
    capsys.readouterr()
    modules = {m for m, _ in callers}
    # every command stepped something, and through the expected loops
    assert {"reciperl.learn.runner", "reciperl.selfplay.tournament", "reciperl.evaluate.evaluation",
            "reciperl.envs.gym_adapter"} <= modules, callers
    stray = {k: n for k, n in callers.items() if not _allowed(k[0])}
    assert not stray, f"env steps outside the Runner, the tournament, envs/ and evaluate/: {stray}"
