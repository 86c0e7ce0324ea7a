"""The short Python API: ``reciperl.train("ppo", env="CartPole-v1", steps=100_000)``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from reciperl.io.rundir import create_run_dir, default_name, write_eval
from reciperl.learn import distributed
from reciperl.learn.callbacks import Callback
from reciperl.learn.runner import Trainer
from reciperl.recipe.config import Recipe
from reciperl.recipe.overrides import apply_overrides, save_yaml
from reciperl.recipe.registry import load_recipe


@dataclass
class RunResult:
    """What a finished run hands back (every kind: policy gradient, imitation, warm start, self-play)."""

    runner: Any  # the Runner that trained it (a Trainer, an ImitationRun or a SelfPlayRunner)
    run_dir: Path | None
    eval: dict[str, Any]  # the deterministic evaluation; self-play: {side: its yardstick against the scripted opponent}
    steps: int  # env steps (imitation: expert labels)
    wall_time: float
    kind: str = "policy_gradient"  # the recipe's train.learner, or "selfplay"
    info: dict[str, Any] = field(default_factory=dict)  # imitation / warm start: rounds, labels, best round

    @property
    def sps(self) -> float:
        return self.steps / self.wall_time if self.wall_time > 0 else float("nan")

    @property
    def trainer(self) -> Any:
        """The runner, under its older name."""
        return self.runner

    @property
    def model(self):  # noqa: ANN201 - the ActorCritic (single-learner runs)
        return self.runner.model


def check_count(option: str, value: int | None, minimum: int, fix: str = "") -> None:
    """Refuse an integer argument below ``minimum`` before any work starts, in one line naming the fix.

    Counts and seeds reach deep code (env seeding, evaluation loops, thread pools) whose own errors
    come late (``--eval-episodes -3`` used to fail after training had finished) or not at all
    (a 0 silently became the default), so each entry point checks its arguments first.
    ``value=None`` means "the default" and always passes.
    """
    if value is None:
        return
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Integral):  # numpy integers are fine
        raise ValueError(f"{option} must be an integer, not {value!r}")
    if value < minimum:
        raise ValueError(f"{option} must be >= {minimum} (got {value}){'; ' + fix if fix else ''}")


#: the one line an ``--eval-episodes`` below 1 gets: 0 is refused rather than meaning "no evaluation"
#: (train.eval_episodes is >= 1 too), so every run directory ends with an eval.json
EVAL_EPISODES_FIX = "leave the option out to use the recipe's train.eval_episodes (every run ends with an evaluation)"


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
    expert: Any = None,
    dataset: str | Path | Any = None,
) -> RunResult:
    """Train ``recipe`` on ``env`` and evaluate deterministically; ``runs_dir=None`` writes nothing.

    The one entry point for every kind of run, chosen by the recipe and the env:

    - a multi-agent env (``reciperl/Combat-v0``): self-play, one learner per side (``ippo``, ``mappo``,
      ``s-ippo``), as ``reciperl selfplay``;
    - ``train.learner=imitation`` (``bc``, ``dagger``, ``distill``): learning from ``expert``'s labels
      (a built-in name such as ``"lqr"``, a run, or a policy object; ``dataset=`` a recording for BC),
      as ``reciperl imitate``; ``steps`` is then not used (imitation counts rounds and labels);
    - ``train.learner=warm_start`` (``dagger-ppo``): imitation rounds from ``expert``, a value pre-fit,
      then policy gradient from the imitated actor (:mod:`reciperl.imitation.warm_start`);
    - otherwise policy gradient from rewards.

    ``seed`` must be >= 0 (Gymnasium seeds are) and ``eval_episodes`` >= 1 or ``None`` (the recipe's
    ``train.eval_episodes``): both are checked before the run directory is created, so a refused call
    leaves nothing behind. ``eval_episodes=0`` is refused, not read as "no final evaluation".

    ``env``: a Gymnasium id, a ``gym.Env`` instance (no registration needed), a ``gym.Env`` factory,
    a Gymnasium vector env (``gym.make_vec``; ``rollout.num_envs`` must be its ``num_envs``), or a
    batched torch env factory (the :class:`~reciperl.envs.vector.VecEnv` protocol).
    ``callbacks``: :class:`~reciperl.learn.callbacks.Callback` objects called at every moment of
    training (after each env step, each optimiser step, each iteration, ...), per learner in
    multi-agent runs (``event.agent``).
    """
    from reciperl.envs.multiagent import MULTIAGENT_ENVS
    from reciperl.learn.runner import env_name

    check_count("--seed (seed=)", seed, 0, "Gymnasium seeds are non-negative")
    if isinstance(env, str) and env in MULTIAGENT_ENVS:  # self-play: 0 = no scripted-opponent yardstick (multiagent.eval_episodes)
        check_count("--eval-episodes (eval_episodes=)", eval_episodes, 0, "0 skips the scripted-opponent yardstick")
    else:
        check_count("--eval-episodes (eval_episodes=)", eval_episodes, 1, EVAL_EPISODES_FIX)
    r = load_recipe(recipe, overrides)
    if steps is not None:
        r = apply_overrides(r, {"train.total_steps": steps})
    kind = r.train.learner
    ctx = distributed.context(r.train.device)  # under torchrun: this process's rank (the process group starts here)
    selfplay_env = isinstance(env, str) and env in MULTIAGENT_ENVS
    if ctx.active and kind != "policy_gradient" and not (selfplay_env and kind == "warm_start"):
        raise distributed.DistributedError(f"train.learner={kind} does not run data-parallel yet; train it in one process "
                                           "(without torchrun)")
    if isinstance(env, str) and env in MULTIAGENT_ENVS:
        if kind == "imitation" or expert is not None or dataset is not None:
            raise ValueError(f"{env} is a multi-agent env: it trains self-play recipes from rewards (ippo, mappo, s-ippo), "
                             f"or from one expert per side first (train.learner=warm_start with multiagent.experts, as "
                             f"ippo-engage-warm does); train.learner=imitation, expert= and dataset= are for single-agent envs")
        from reciperl.selfplay.runner import selfplay

        res = selfplay(r, env, seed=seed, name=name, runs_dir=runs_dir, progress=progress, eval_episodes=eval_episodes,
                       callbacks=callbacks)
        return RunResult(res.runner, res.run_dir, res.eval, res.steps, res.wall_time, kind="selfplay")
    if kind == "policy_gradient" and (expert is not None or dataset is not None):
        raise ValueError(f"{r.name} learns from rewards (train.learner=policy_gradient); expert= and dataset= are for "
                         "imitation recipes (bc, dagger, distill) and warm starts (dagger-ppo)")
    if isinstance(expert, (str, Path)):
        from reciperl.experts import make_expert

        expert = make_expert(str(expert), runs_dir=runs_dir or "runs")
    env_id = env_name(env)
    run_dir = None
    if runs_dir is not None and ctx.is_main:  # rank 0 alone writes the run directory
        run_dir = create_run_dir(name or default_name(r.name, env_id, seed), runs_dir)
        save_yaml(r, run_dir / "recipe.yaml")
    try:
        if kind == "imitation":
            from reciperl.imitation.run import ImitationRun, finish_imitation

            run = ImitationRun(r, env, expert, seed=seed, run_dir=run_dir, env_id=env_id, dataset=dataset,
                               progress=progress, callbacks=list(callbacks))
        elif kind == "warm_start":
            from reciperl.imitation.warm_start import warm_start_trainer

            trainer, info = warm_start_trainer(r, env, expert, seed=seed, run_dir=run_dir, progress=progress,
                                               env_id=env_id, callbacks=callbacks, dataset=dataset)
        else:
            trainer = Trainer(r, env, seed=seed, run_dir=run_dir, progress=progress, env_id=env_id, callbacks=callbacks)
    except Exception:
        if run_dir is not None:  # refused before anything was learned: leave no empty run behind
            import shutil

            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    if kind == "imitation":
        out = finish_imitation(run, eval_episodes)
        return RunResult(run, run_dir, out["eval"], out["labels"], out["wall_time"], kind="imitation",
                         info={k: v for k, v in out.items() if k != "eval"})
    res = finish(trainer, eval_episodes)
    if kind == "warm_start":
        res.kind, res.info = kind, info
    return res


def finish(trainer: Trainer, eval_episodes: int | None = None, steps: int | None = None) -> RunResult:
    """Run (or continue) training to its budget, evaluate, write eval.json and curve.png.

    ``eval_episodes`` is checked before training (``reciperl resume --eval-episodes 0`` would otherwise
    fail, or fall back to the default, only after the whole budget was trained).
    """
    check_count("--eval-episodes (eval_episodes=)", eval_episodes, 1, EVAL_EPISODES_FIX)
    out = trainer.learn(steps)
    dist = getattr(trainer.learner, "parallel", None)
    if dist is None:
        ev = trainer.evaluate(eval_episodes)
    else:  # the ranks hold the same weights: rank 0 evaluates, the others receive its result
        ev = dist.broadcast_object(trainer.evaluate(eval_episodes) if dist.is_main else None)
    best = getattr(trainer, "best_checkpoint", None)
    if best is not None and (dist is None or dist.is_main):  # the final evaluation competes for checkpoints/best.pt too
        best.consider(trainer, ev)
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
             runs_dir: str | Path = "runs", which: str = "last") -> dict[str, Any]:
    """Deterministic evaluation of a run's last checkpoint (``which="best"``: its ``best.pt``); writes
    ``eval.json`` (``eval_best.json`` for the best one).

    ``env`` overrides the checkpoint's env id (a custom env factory or instance, or a module-imported id).
    The checkpoint's own id is never a ``module:Env`` import (that would run code found beside the run):
    such a run is evaluated only with ``env=`` given by the caller. An env whose observation or action
    space differs from the policy's is refused in one line naming both.
    """
    import gymnasium as gym

    from reciperl.envs.registry import check_env_id_from_checkpoint, check_spaces_match
    from reciperl.evaluate.evaluation import evaluate_policy
    from reciperl.io.checkpoint import load_checkpoint
    from reciperl.io.rundir import resolve_run, run_checkpoint
    from reciperl.learn.runner import env_factory, recipe_env_factory
    from reciperl.policies import policy_from_state

    check_count("--episodes (episodes=)", episodes, 1, "evaluate at least one episode")
    check_count("--seed (seed=)", seed, 0, "Gymnasium seeds are non-negative")
    run_dir = resolve_run(run, runs_dir)
    path = run_checkpoint(run_dir, which)
    sd = load_checkpoint(path)
    if env is None:
        check_env_id_from_checkpoint(sd.get("env_id"), path)
    policy = policy_from_state(sd, path)
    seed = int(sd.get("seed", 0)) + 1_000_003 if seed is None else seed  # the seed training's evaluations used
    if env is None:
        vec = recipe_env_factory(sd["env_id"], policy.recipe, device="cpu")(min(episodes, 8))
    elif isinstance(env, gym.vector.VectorEnv):  # its fixed size is a training env's: evaluate fresh copies of a sub-env
        from reciperl.envs.vector_adapter import copy_factory

        vec = copy_factory(env)(min(episodes, 8))
    else:
        vec = env_factory(env)(min(episodes, 8))
    try:
        check_spaces_match(policy, vec, path, env if isinstance(env, str) else None)
        ev = evaluate_policy(policy.model, vec, episodes, seed)
    finally:
        vec.close()
    write_eval(run_dir, ev, which)
    return ev


__all__ = ["train", "evaluate", "load_recipe", "RunResult", "finish", "Callback", "check_count"]
