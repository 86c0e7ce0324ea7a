"""An imitation run: behaviour cloning or DAgger on a recipe's network, with a normal run directory.

One run, in rounds (``imitation.algorithm=bc`` has round 0 only)::

    D ← ∅ (or a recorded dataset for BC)
    for i = 0, 1, ..., imitation.rounds:
        β_i ← 1 for round 0 (the expert alone), else the β schedule      (reciperl.imitation.beta)
        D_i ← visit states with π_i = β_i·π* + (1 − β_i)·π̂_i, label each with π*(s)  (collect)
        D ← D ∪ D_i;  π̂_{i+1} ← fit on all of D (warm start or from scratch)        (fit)
        validation return of π̂_{i+1} (deterministic, the same episodes every round)
    return the round with the best validation return (a tie: the later round, trained on more data)

:class:`ImitationRun` is the :class:`~reciperl.learn.runner.Runner` over an
:class:`~reciperl.imitation.learner.ImitationLearner` (one iteration = one round; the Learner's
network, normaliser, optimiser and generator) plus the round callback (validation, the best round,
the dataset file, one progress line per round): every callback moment fires, the supervised steps
included. Its checkpoint is an ordinary one, so the student is evaluated, played, exported and
loaded (``reciperl.load``) like any trained run, and could be fine-tuned with RL from it. The run
directory holds ``recipe.yaml``, ``metrics.csv`` (+ TensorBoard; x-axis = expert labels used),
``dataset.npz`` / ``dataset.json`` (everything labelled so far), ``checkpoints/last.pt``,
``eval.json`` and ``curve.png``. A checkpoint is written after every round; Ctrl-C, SIGTERM or
SIGHUP mid-round keep the last completed round, and ``reciperl resume RUN`` continues from it bit
for bit (the env is reset with a per-round seed, so no env state needs saving).

Labels: every visited state costs one expert query; ``imitation.label_budget`` bounds their total
(the round that reaches it is cut there, and no further round starts).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import torch
from torch import Tensor

from reciperl.evaluate.evaluation import evaluate_policy
from reciperl.experts import check_expert
from reciperl.imitation.dataset import Dataset, load_dataset
from reciperl.imitation.learner import ImitationLearner
from reciperl.io.checkpoint import CheckpointError, load_checkpoint
from reciperl.io.rundir import checkpoint_path
from reciperl.learn.callbacks import Callback
from reciperl.learn.learner import Learner
from reciperl.learn.monitors import MetricLogging, PeriodicCheckpoint
from reciperl.learn.rng import seed_everything
from reciperl.learn.runner import Runner, env_name, recipe_env_factory
from reciperl.nn.encoders import image_block
from reciperl.optim.schedules import set_lr
from reciperl.recipe.config import Recipe
from reciperl.recipe.overrides import from_saved_dict

DATASET_FILE = "dataset.npz"


class RoundEnd(Callback):
    """After each round: validation (deterministic, the same episodes every round), the best round, the
    round's metrics row, the aggregated dataset file (written before the round's checkpoint), a progress line."""

    def __init__(self, progress: bool = False) -> None:
        self.progress = progress
        self.display: Any = None  # the ProgressDisplay of the rounds (progress=True)

    def on_training_start(self, runner: Any) -> None:
        if self.progress:  # one line per round (rounds are long), with the run's ETA and the round's validation
            from reciperl.io.progress import ProgressDisplay

            self.display = ProgressDisplay(f"{runner.env_id} imitation", runner.learner.num_rounds, "round",
                                           initial=runner.learner.round, interval=0.0)

    def on_iteration_end(self, runner: Any, stats: dict[str, float]) -> None:
        learner: ImitationLearner = runner.learner
        i = learner.round
        t0 = time.perf_counter()
        ev = runner.evaluate(learner.cfg.eval_episodes)
        stats["eval/mean_return"] = ev["mean_return"]
        stats["eval/std_return"] = ev["std_return"]
        stats["time/validate_s"] = time.perf_counter() - t0
        learner.end_round(dict(stats), ev["mean_return"])
        if runner.run_dir is not None:  # before the checkpoint: a resume cuts a longer file back to it
            runner.guarded(lambda: learner.dataset.save(runner.run_dir / DATASET_FILE))
        if self.display is not None:
            res = learner.last_fit
            self.display.update(i + 1, {"β": f"{learner.beta:.2f}", "labels": f"{learner.labels:,}",
                                        "data": f"{len(learner.dataset):,}",
                                        "val loss": f"{res.val_loss if res else float('nan'):.4f}"},
                                evaluation=ev["mean_return"])

    def close(self) -> None:
        if self.display is not None:
            self.display.close()
            self.display = None


class ImitationRun(Runner):
    """BC / DAgger of ``recipe`` on ``env`` from ``expert``: the Runner over an
    :class:`~reciperl.imitation.learner.ImitationLearner` (see the module docstring).

    Args:
        recipe: a recipe with an ``imitation`` section (presets ``bc``, ``dagger``, ``distill``).
        env: an env id (or any env spec :class:`~reciperl.learn.runner.Trainer` takes).
        expert: a policy (obs -> actions) of this env: a built-in expert, a loaded run, a callable.
        seed: seeds the learner, the env resets (round i resets with ``seed + 7919·i``) and validation.
        run_dir: where everything is written (None: nothing is).
        dataset: BC from a recorded dataset (a :class:`Dataset` or a path) instead of collecting round 0.
        progress: print one line per round.
        callbacks: :class:`~reciperl.learn.callbacks.Callback` objects; every moment fires
            (``on_optimizer_step`` after each supervised step, ``which="supervised"``).
    """

    def __init__(self, recipe: Recipe, env: str | Callable[..., Any], expert: Any, seed: int = 0,
                 run_dir: str | Path | None = None, env_id: str | None = None, dataset: Dataset | str | Path | None = None,
                 progress: bool = False, callbacks: tuple[Callback, ...] | list[Callback] = ()) -> None:
        r = recipe
        cfg = r.imitation
        torch.set_num_threads(r.train.torch_threads)
        seed_everything(seed)
        env_id = env_id or env_name(env)
        make_env = recipe_env_factory(env, r)
        vec = make_env(r.rollout.num_envs)
        obs_space, act_space = vec.single_observation_space, vec.single_action_space
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"{env_id}: observations of shape {obs_space.shape} need a flat (1-D) Box for the MLP policy")
        layout = getattr(vec, "obs_layout", None)
        image = image_block(vec, r.network.cnn_block) if r.network.encoder == "cnn" else None
        inner = Learner(r, obs_space, act_space, r.rollout.num_envs, device=r.train.device, seed=seed,
                        image=image, layout=layout, name=env_id)
        if inner.state.optimizer is None:
            raise ValueError(f"an imitation run fits with a gradient optimiser; trust_region.kind={r.trust_region.kind} has none")
        if cfg.lr > 0:  # the fit's own rate; a warm start's policy-gradient phase builds its optimiser at lr.lr
            set_lr(inner.state.optimizer, cfg.lr)
        if expert is None and (dataset is None or cfg.algorithm != "bc"):
            raise ValueError("an imitation run needs an expert (only BC from a recorded dataset can do without one)")
        expert_index: Tensor | None = None
        expert_dim = int(obs_space.shape[0])
        if cfg.expert_obs:
            groups = layout or {}
            if cfg.expert_obs not in groups:
                have = ", ".join(groups) if groups else "none"
                raise ValueError(f"imitation.expert_obs={cfg.expert_obs} is not an observation group of {env_id} "
                                 f"(its groups: {have})")
            idx = list(range(*groups[cfg.expert_obs].indices(expert_dim)))
            expert_index = torch.tensor(idx, device=inner.device)
            expert_dim = len(idx)
        if expert is not None:
            check_expert(expert, expert_dim, act_space, env_id)
        initial: Dataset | None = None
        if dataset is not None:
            initial = dataset if isinstance(dataset, Dataset) else load_dataset(
                dataset, env_id=env_id, observation_dim=int(obs_space.shape[0]))
            _check_actions(initial, inner.dist, env_id)
        self.expert = expert
        self.expert_name = _expert_name(expert, initial)
        from reciperl.recipe.config import env_options

        self._provenance = {"expert": self.expert_name, "env_id": env_id, "env_options": env_options(r), "seed": seed,
                            "observation_dim": int(obs_space.shape[0]), "action_space": str(act_space),
                            "expert_obs": cfg.expert_obs, "recipe": r.name}
        learner = ImitationLearner(inner, expert, seed, expert_index, initial, self._provenance)
        if hasattr(vec, "evaluation"):
            vec.evaluation = True  # rounds collect whole episodes: no random episode starts
        own: list[Callback] = [RoundEnd(progress)]
        self.metric_logging = MetricLogging(run_dir) if run_dir is not None else None
        if self.metric_logging is not None:
            own.append(self.metric_logging)
        own.append(PeriodicCheckpoint(1))  # a checkpoint after every round
        super().__init__(vec, learner, make_env=make_env, callbacks=callbacks, total_steps=0, seed=seed, run_dir=run_dir,
                         env_id=env_id, eval_episodes=cfg.eval_episodes, own_callbacks=own)

    # ------------------------------------------------------------------ the learner's round state
    @property
    def cfg(self):  # noqa: ANN201 - the recipe's imitation section
        return self.learner.cfg

    @property
    def recipe(self) -> Recipe:
        return self.learner.recipe

    def __getattr__(self, name: str) -> Any:
        if name in ("dataset", "round", "labels", "history", "best", "finished", "num_rounds", "last_fit",
                    "labels_left", "reinitialise"):
            return getattr(self.__dict__["learners"]["agent"], name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def run_round(self) -> dict[str, float]:
        """One round (collect, aggregate, refit, validate); returns its metrics row."""
        self.learn(stop_after_iterations=1)
        return self.learner.history[-1]

    def extend(self, rounds: int) -> None:
        """Raise the run's total to ``rounds`` DAgger rounds after round 0 (``reciperl resume RUN --rounds N``).

        A finished run holds its best round's weights (the returned policy), so its new rounds refit from
        those; an unfinished one goes on from its last round, as a plain resume does. The recipe saved with
        the next checkpoint carries the new count.
        """
        L = self.learner
        if L.cfg.algorithm == "bc":
            raise ValueError("a bc run has round 0 only; --rounds extends DAgger and distillation runs")
        if rounds <= L.cfg.rounds:
            raise ValueError(f"--rounds {rounds} does not extend the run: it already has imitation.rounds={L.cfg.rounds}")
        L.cfg = dataclasses.replace(L.cfg, rounds=rounds)
        L.recipe = dataclasses.replace(L.recipe, imitation=L.cfg)
        L.inner.recipe = L.recipe
        L.finished = False

    def learn(self, total_steps: int | None = None, stop_after_iterations: int | None = None) -> dict[str, Any]:
        """Run the remaining rounds; the model ends as the best round's. Interruptions keep the last round."""
        super().learn(stop_after_iterations=stop_after_iterations)
        L = self.learner
        return {"rounds": L.round, "labels": L.labels, "best_round": L.best["round"] if L.best else None,
                "best_return": L.best["return"] if L.best else float("nan"), "wall_time": self.wall_time}

    def close_logger(self) -> None:
        if self.metric_logging is not None:
            self.metric_logging.close()

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Checkpoint format 2 (the policy loads like any run's) plus the ``imitation`` block to resume."""
        sd = super().state_dict()
        sd["imitation"] = self.learner.imitation_state_dict(self.expert_name)
        return sd

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        super().load_state_dict(sd)
        im = sd["imitation"]
        L = self.learner
        L.load_imitation_state_dict(im)
        if self.run_dir is not None and im["dataset_size"]:
            d = load_dataset(self.run_dir / DATASET_FILE, env_id=self.env_id)
            if len(d) < im["dataset_size"]:
                raise ValueError(f"{self.run_dir / DATASET_FILE} holds {len(d)} samples but the checkpoint counts "
                                 f"{im['dataset_size']}; the run directory was changed by hand")
            d = d.head(int(im["dataset_size"]))  # a dataset written after the checkpoint's round is cut back to it
            L.dataset = Dataset(**d.arrays(), provenance=dict(self._provenance))

    @classmethod
    def from_checkpoint(cls, run_dir: str | Path, expert: Any = None, progress: bool = False,
                        runs_dir: str | Path = "runs", recipe: Recipe | None = None, env: str | Callable[..., Any] | None = None,
                        callbacks: tuple[Callback, ...] | list[Callback] = ()) -> "ImitationRun":
        """Resume the imitation run in ``run_dir`` (its expert is found again by the name it was saved under).

        ``recipe`` replaces the saved one (``reciperl resume --set``); it may differ only in
        :data:`reciperl.io.history.IMITATION_RESUMABLE_KEYS`, else a ValueError names the keys.
        ``env`` continues on the caller's env (the checkpoint's id is never a ``module:Env`` import),
        whose spaces must be the run's.
        """
        from reciperl.experts import BUILTIN_EXPERTS, BUILTIN_PREFIX, make_expert
        from reciperl.io.history import check_resume_recipe, set_resumed_lr

        run_dir = Path(run_dir)
        path = checkpoint_path(run_dir)
        sd = migrate_imitation_checkpoint(load_checkpoint(path))
        if "imitation" not in sd:
            raise CheckpointError(f"{run_dir} is not an imitation run; continue it with `reciperl resume {run_dir}`")
        if env is None:
            from reciperl.envs.registry import check_env_id_from_checkpoint

            check_env_id_from_checkpoint(sd["env_id"], path)  # never import code a run's file names
        try:
            saved = from_saved_dict(sd["recipe"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"checkpoint {path} holds a recipe this reciperl cannot read ({e})") from None
        changed = check_resume_recipe(saved, recipe, "imitation")
        if expert is None:
            name = sd["imitation"]["expert"]
            expert = make_expert(BUILTIN_PREFIX + name if name in BUILTIN_EXPERTS else name, runs_dir=runs_dir)
        run = cls(recipe if recipe is not None else saved, env or sd["env_id"], expert, seed=int(sd["seed"]), run_dir=run_dir,
                  env_id=sd["env_id"], progress=progress, callbacks=callbacks)
        from reciperl.envs.registry import check_resume_spaces
        from reciperl.io.checkpoint import WeightsError, one_line

        try:  # the env's spaces must be the checkpoint's (the caller's env, or a crafted spec)
            check_resume_spaces(sd, run, path, env_name(env) if env is not None else str(sd["env_id"]))
        except Exception:
            run.env.close()
            raise
        try:
            run.load_state_dict(sd)
        except (KeyError, TypeError, RuntimeError, AttributeError, IndexError, WeightsError) as e:
            raise CheckpointError(f"checkpoint {path} does not match this reciperl's imitation state ({one_line(e)})") from None
        set_resumed_lr(run, changed)
        return run


def migrate_imitation_checkpoint(sd: dict[str, Any]) -> dict[str, Any]:
    """An imitation checkpoint of the layout before the one Runner (its own optimiser and RNG in ``imitation``)."""
    im = sd.get("imitation")
    if im is None or "runner" in sd:
        return sd
    learner = {**sd["learner"], "optimizer": im["optimizer"]}
    runner = {"rng": im["rng"], "env": None, "obs": None,
              "counters": {"global_step": int(im["labels"]), "iteration": int(im["round"]), "total_steps": 0,
                           "wall_time": float(im["wall_time"])},
              "episode_stats": {"episodes": 0, "returns": [], "lengths": [], "metrics": {}}}
    keep = {k: v for k, v in im.items() if k not in ("optimizer", "rng", "wall_time")}
    return {**sd, "learner": learner, "runner": runner, "imitation": keep}


def _expert_name(expert: Any, dataset: Any) -> str:
    if expert is None:
        prov = dataset.provenance if isinstance(dataset, Dataset) else {}
        return str(prov.get("expert") or "a recorded dataset")
    return str(getattr(expert, "name", "") or getattr(expert, "path", "") or repr(expert))


def _check_actions(data: Dataset, dist: Any, env_id: str) -> None:
    """A recorded dataset's labels must be actions of this env's action space."""
    a = data.expert_actions
    nvec = getattr(dist, "nvec", None)
    if isinstance(nvec, tuple):  # MultiDiscrete: [B, k] indices, component i in [0, nvec[i])
        ok = a.dim() == 2 and a.shape[1] == len(nvec) and not a.is_floating_point() and (
            len(data) == 0 or bool(((a >= 0) & (a < torch.as_tensor(nvec))).all()))
        want = f"integer actions [B, {len(nvec)}] below {list(nvec)}"
    elif dist.discrete and dist.action_shape:  # MultiBinary: [B, n] of 0 / 1
        ok = a.dim() == 2 and a.shape[1] == dist.action_shape[0] and not a.is_floating_point() and (
            len(data) == 0 or bool(((a == 0) | (a == 1)).all()))
        want = f"0 / 1 actions [B, {dist.action_shape[0]}]"
    elif dist.discrete:
        ok = a.dim() == 1 and not a.is_floating_point() and (len(data) == 0 or (int(a.min()) >= 0 and int(a.max()) < dist.n))
        want = f"integer actions in [0, {dist.n})"
    else:
        ok = a.dim() == 2 and a.shape[1] == dist.action_shape[0] and a.is_floating_point()
        want = f"{dist.action_shape[0]}-dimensional float actions"
    if not ok:
        from reciperl.imitation.dataset import DatasetError

        raise DatasetError(f"the dataset's expert actions ({a.dtype}, shape {tuple(a.shape)}) are not {want} of {env_id}; "
                           "record a dataset on this env")


def finish_imitation(run: ImitationRun, eval_episodes: int | None = None) -> dict[str, Any]:
    """Run to the end, evaluate the returned policy on fresh episodes, write eval.json and curve.png."""
    out = run.learn()
    n = eval_episodes or run.recipe.train.eval_episodes
    env = run.make_env(min(n, 8))
    try:
        ev = evaluate_policy(run.model, env, n, run.seed + 2_000_003)  # not the validation episodes that chose the round
    finally:
        env.close()
    if run.run_dir is not None:
        from reciperl.evaluate.plots import plot_curve
        from reciperl.io.rundir import write_eval

        write_eval(run.run_dir, ev)
        run.close_logger()
        plot_curve(run.run_dir / "metrics.csv", run.run_dir / "curve.png",
                   title=f"{run.recipe.name} from {run.expert_name} on {run.env_id}", xlabel="expert labels")
    return {**out, "eval": ev}


__all__ = ["DATASET_FILE", "ImitationRun", "RoundEnd", "finish_imitation", "migrate_imitation_checkpoint"]


