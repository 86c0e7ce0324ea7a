"""The short Python API: ``reciperl.train("ppo", env="CartPole-v1", steps=100_000)``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from reciperl.io.rundir import create_run_dir, default_name, write_eval
from reciperl.learn.callbacks import Callback
from reciperl.learn.runner import Trainer
from reciperl.recipe.config import Recipe
from reciperl.recipe.overrides import apply_overrides, save_yaml
from reciperl.recipe.registry import load_recipe


@dataclass
class RunResult:
    """What a finished training run hands back."""

    trainer: Trainer
    run_dir: Path | None
    eval: dict[str, Any]
    steps: int
    wall_time: float

    @property
    def sps(self) -> float:
        return self.steps / self.wall_time if self.wall_time > 0 else float("nan")

    @property
    def model(self):  # noqa: ANN201 - the ActorCritic
        return self.trainer.model


def train(
    recipe: str | Recipe = "ppo",
    env: str | Callable[..., Any] = "CartPole-v1",
    steps: int | None = None,
    seed: int = 0,
    name: str | None = None,
    overrides: dict[str, Any] | list[str] | None = None,
    runs_dir: str | Path | None = "runs",
    progress: bool = False,
    eval_episodes: int | None = None,
    callbacks: Iterable[Callback] = (),
) -> RunResult:
    """Train ``recipe`` on ``env`` and evaluate deterministically; ``runs_dir=None`` writes nothing.

    ``env``: a Gymnasium id, a ``gym.Env`` instance (no registration needed), a ``gym.Env`` factory,
    or a batched torch env factory (the :class:`~reciperl.envs.vector.VecEnv` protocol).
    ``callbacks``: :class:`~reciperl.learn.callbacks.Callback` objects called at every moment of
    training (after each env step, each optimiser step, each iteration, ...).
    """
    r = load_recipe(recipe, overrides)
    if steps is not None:
        r = apply_overrides(r, {"train.total_steps": steps})
    from reciperl.learn.runner import env_name

    env_id = env_name(env)
    run_dir = None
    if runs_dir is not None:
        run_dir = create_run_dir(name or default_name(r.name, env_id, seed), runs_dir)
        save_yaml(r, run_dir / "recipe.yaml")
    trainer = Trainer(r, env, seed=seed, run_dir=run_dir, progress=progress, env_id=env_id, callbacks=callbacks)
    return finish(trainer, eval_episodes)


def finish(trainer: Trainer, eval_episodes: int | None = None, steps: int | None = None) -> RunResult:
    """Run (or continue) training to its budget, evaluate, write eval.json and curve.png."""
    out = trainer.learn(steps)
    ev = trainer.evaluate(eval_episodes)
    if trainer.metric_logging is not None:
        trainer.metric_logging.log(trainer.global_step, {"eval/mean_return": ev["mean_return"], "eval/std_return": ev["std_return"]})
        trainer.close_logger()
    if trainer.run_dir is not None:
        write_eval(trainer.run_dir, ev)
        from reciperl.evaluate.plots import plot_curve

        plot_curve(trainer.run_dir / "metrics.csv", trainer.run_dir / "curve.png", title=f"{trainer.recipe.name} on {trainer.env_id}")
    trainer.env.close()
    return RunResult(trainer, trainer.run_dir, ev, out["global_step"], out["wall_time"])


def evaluate(run: str | Path, episodes: int = 10, seed: int | None = None, env: str | Callable[..., Any] | None = None,
             runs_dir: str | Path = "runs") -> dict[str, Any]:
    """Deterministic evaluation of a run's last checkpoint; writes ``eval.json``.

    ``env`` overrides the checkpoint's env id (a custom env factory or instance, or a module-imported id).
    """
    from reciperl.evaluate.evaluation import evaluate_policy
    from reciperl.io.checkpoint import load_checkpoint
    from reciperl.io.rundir import checkpoint_path, resolve_run
    from reciperl.learn.runner import env_factory, recipe_env_factory
    from reciperl.policies import policy_from_state

    run_dir = resolve_run(run, runs_dir)
    path = checkpoint_path(run_dir)
    sd = load_checkpoint(path)
    policy = policy_from_state(sd, path)
    seed = int(sd.get("seed", 0)) + 1_000_003 if seed is None else seed  # the seed training's evaluations used
    if env is None:
        vec = recipe_env_factory(sd["env_id"], policy.recipe, device="cpu")(min(episodes, 8))
    else:
        vec = env_factory(env)(min(episodes, 8))
    try:
        ev = evaluate_policy(policy.model, vec, episodes, seed)
    finally:
        vec.close()
    write_eval(run_dir, ev)
    return ev


__all__ = ["train", "evaluate", "load_recipe", "RunResult", "finish", "Callback"]
