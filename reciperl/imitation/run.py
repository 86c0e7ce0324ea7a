"""An imitation run: behaviour cloning or DAgger on a recipe's network, with a normal run directory.

One run, in rounds (``imitation.algorithm=bc`` has round 0 only)::

    D ← ∅ (or a recorded dataset for BC)
    for i = 0, 1, ..., imitation.rounds:
        β_i ← 1 for round 0 (the expert alone), else the β schedule      (reciperl.imitation.beta)
        D_i ← visit states with π_i = β_i·π* + (1 − β_i)·π̂_i, label each with π*(s)  (collect)
        D ← D ∪ D_i;  π̂_{i+1} ← fit on all of D (warm start or from scratch)        (fit)
        validation return of π̂_{i+1} (deterministic, the same episodes every round)
    return the round with the best validation return (a tie: the later round, trained on more data)

The learner is a :class:`~reciperl.learn.learner.Learner` of the recipe (its network, normaliser,
generator): its checkpoint is an ordinary one, so the student is evaluated, played, exported and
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

import copy
import dataclasses
import time
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import torch
from torch import Tensor

from reciperl.evaluate.evaluation import evaluate_policy
from reciperl.experts import check_expert
from reciperl.imitation.beta import round_beta
from reciperl.imitation.collect import RoundStats, collect_round
from reciperl.imitation.dataset import Dataset, load_dataset
from reciperl.imitation.fit import FitResult, fit
from reciperl.io.checkpoint import load_checkpoint, save_checkpoint
from reciperl.io.rundir import RunLock, checkpoint_path
from reciperl.learn.interrupts import SignalGuard
from reciperl.learn.learner import Learner, build_model
from reciperl.learn.rng import global_rng_state, restore_global_rng_state, seed_everything
from reciperl.learn.runner import env_name, recipe_env_factory
from reciperl.nn.encoders import image_block
from reciperl.optim.factory import make_optimizer
from reciperl.recipe.config import Recipe
from reciperl.recipe.overrides import from_dict, to_dict

DATASET_FILE = "dataset.npz"


class ImitationRun(SignalGuard):
    """BC / DAgger of ``recipe`` on ``env`` from ``expert`` (see the module docstring).

    Args:
        recipe: a recipe with an ``imitation`` section (presets ``bc``, ``dagger``, ``distill``).
        env: an env id (or any env spec :class:`~reciperl.learn.runner.Trainer` takes).
        expert: a policy (obs -> actions) of this env: a built-in expert, a loaded run, a callable.
        seed: seeds the learner, the env resets (round i resets with ``seed + 7919·i``) and validation.
        run_dir: where everything is written (None: nothing is).
        dataset: BC from a recorded dataset (a :class:`Dataset` or a path) instead of collecting round 0.
        progress: print one line per round.
    """

    def __init__(self, recipe: Recipe, env: str | Callable[..., Any], expert: Any, seed: int = 0,
                 run_dir: str | Path | None = None, env_id: str | None = None, dataset: Dataset | str | Path | None = None,
                 progress: bool = False) -> None:
        SignalGuard.__init__(self)
        r = self.recipe = recipe
        self.cfg = r.imitation
        torch.set_num_threads(r.train.torch_threads)
        seed_everything(seed)
        self.seed, self.progress = seed, progress
        self.env_id = env_id or env_name(env)
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.make_env = recipe_env_factory(env, r)
        self.env = self.make_env(r.rollout.num_envs)
        obs_space, act_space = self.env.single_observation_space, self.env.single_action_space
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"{self.env_id}: observations of shape {obs_space.shape} need a flat (1-D) Box for the MLP policy")
        layout = getattr(self.env, "obs_layout", None)
        image = image_block(self.env, r.network.cnn_block) if r.network.encoder == "cnn" else None
        self.learner = Learner(r, obs_space, act_space, r.rollout.num_envs, device=r.train.device, seed=seed,
                               image=image, layout=layout, name=self.env_id)
        self.device = self.learner.device
        if expert is None and (dataset is None or self.cfg.algorithm != "bc"):
            raise ValueError("an imitation run needs an expert (only BC from a recorded dataset can do without one)")
        self.expert = expert
        self.expert_index: Tensor | None = None
        dist = self.learner.dist
        expert_dim = int(obs_space.shape[0])
        if self.cfg.expert_obs:
            groups = layout or {}
            if self.cfg.expert_obs not in groups:
                have = ", ".join(groups) if groups else "none"
                raise ValueError(f"imitation.expert_obs={self.cfg.expert_obs} is not an observation group of {self.env_id} "
                                 f"(its groups: {have})")
            idx = list(range(*groups[self.cfg.expert_obs].indices(expert_dim)))
            self.expert_index = torch.tensor(idx, device=self.device)
            expert_dim = len(idx)
        if expert is not None:
            check_expert(expert, expert_dim, act_space, self.env_id)
        self.optimizer = self._new_optimizer()
        self.initial_dataset: Dataset | None = None
        if dataset is not None:
            self.initial_dataset = dataset if isinstance(dataset, Dataset) else load_dataset(
                dataset, env_id=self.env_id, observation_dim=int(obs_space.shape[0]))
            _check_actions(self.initial_dataset, dist, self.env_id)
        self.expert_name = _expert_name(expert, self.initial_dataset if dataset is not None else None)
        self.dataset = Dataset.empty(int(obs_space.shape[0]), dist.action_shape, dist.discrete, self._provenance())
        self.round = 0  # the next round to run
        self.labels = 0
        self.history: list[dict[str, float]] = []
        self.best: dict[str, Any] | None = None  # {"round", "return", "model"}
        self.finished = False
        self.wall_time = 0.0
        self.last_fit: FitResult | None = None
        self.logger = None
        if self.run_dir is not None:
            from reciperl.io.logging import MetricLogger

            self.logger = MetricLogger(self.run_dir)

    # ------------------------------------------------------------------ pieces
    @property
    def model(self):  # noqa: ANN201 - the learner's ActorCritic
        return self.learner.model

    @property
    def num_rounds(self) -> int:
        return 1 if self.cfg.algorithm == "bc" else self.cfg.rounds + 1

    def _new_optimizer(self) -> torch.optim.Optimizer:
        o = self.recipe.optimizer
        return make_optimizer(o.kind, [self.learner.state.policy_flat.param], self.recipe.lr.lr, o.eps, o.momentum, o.alpha)

    def _provenance(self) -> dict[str, Any]:
        from reciperl.recipe.config import env_options

        return {"expert": self.expert_name, "env_id": self.env_id, "env_options": env_options(self.recipe),
                "seed": self.seed, "observation_dim": int(self.learner.observation_space.shape[0]),
                "action_space": str(self.learner.action_space), "expert_obs": self.cfg.expert_obs,
                "recipe": self.recipe.name}

    def _learner_policy(self) -> Callable[[Tensor], Tensor]:
        m, g = self.model, self.learner.generator
        if self.cfg.learner_actions == "deterministic":
            return m.act_deterministic
        return lambda obs: m.dist.sample(m.dist_params(obs), g)

    def _reinitialise(self, i: int) -> None:
        """Fresh weights for round ``i`` (warm_start off): drawn from their own seed, the run's RNGs untouched."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed * 1_000_003 + i)
            fresh = build_model(self.recipe, self.learner.observation_space, self.learner.action_space,
                                self.learner.image, self.learner.layout)
        with torch.no_grad():
            for p, q in zip(self.model.parameters(), fresh.parameters()):
                p.copy_(q.to(p.device))
        self.optimizer = self._new_optimizer()

    def labels_left(self) -> int | None:
        return None if not self.cfg.label_budget else max(0, self.cfg.label_budget - self.labels)

    # ------------------------------------------------------------------ one round
    def run_round(self) -> dict[str, float]:
        """Collect (or take the recorded dataset), aggregate, refit, validate; returns the round's row."""
        cfg, i = self.cfg, self.round
        t0 = time.perf_counter()
        beta = 1.0 if cfg.algorithm == "bc" else round_beta(cfg, i)
        if i == 0 and self.initial_dataset is not None:
            data = self.initial_dataset
            left = self.labels_left()
            if left is not None:
                data = data.head(left)
            stats = RoundStats(len(data), 0, data.num_episodes, 1.0, float("nan"), 0.0, left is not None and left < len(self.initial_dataset))
        else:
            learner = None if beta >= 1 else self._learner_policy()
            data, stats = collect_round(self.env, self.expert, learner, beta, cfg.episodes_per_round, self.learner.generator,
                                        round_index=i, seed=self.seed + 7919 * i, expert_index=self.expert_index,
                                        label_budget=self.labels_left())
        self.dataset = self.dataset.extend(data)
        self.labels += stats.labels
        t1 = time.perf_counter()
        if i > 0 and not cfg.warm_start:
            self._reinitialise(i)
        d = self.dataset
        res = fit(self.model, self.learner.state.policy_flat, self.optimizer, d.obs.to(self.device),
                  d.expert_actions.to(self.device), d.episode.to(self.device), cfg, self.learner.generator)
        self.last_fit = res
        t2 = time.perf_counter()
        ev = self.validate()
        t3 = time.perf_counter()
        if self.best is None or ev["mean_return"] >= self.best["return"]:  # a tie goes to the later round: more data
            self.best = {"round": i, "return": ev["mean_return"],
                         "model": {k: v.detach().clone() for k, v in self.model.state_dict().items()}}
        row = {"imitation/round": i, "imitation/beta": beta, "imitation/labels": self.labels, "imitation/dataset_size": len(d),
               "imitation/round_labels": stats.labels, "imitation/expert_fraction": stats.expert_fraction,
               "imitation/round_episodes": stats.episodes, "imitation/collect_return": stats.mean_return,
               "fit/epochs": res.epochs, "fit/best_epoch": res.best_epoch, "fit/train_loss": res.train_loss,
               "fit/val_loss": res.val_loss, "fit/samples_per_s": res.samples_per_s,
               "eval/mean_return": ev["mean_return"], "eval/std_return": ev["std_return"],
               "time/collect_s": t1 - t0, "time/fit_s": t2 - t1, "time/validate_s": t3 - t2}
        if res.history and "val_accuracy" in res.history[-1]:
            row["fit/val_accuracy"] = max(h.get("val_accuracy", 0.0) for h in res.history)
        self.history.append(row)
        self.round += 1
        self.wall_time += t3 - t0
        if self.logger is not None:
            self.logger.log(self.labels, row)
        if self.progress:
            print(f"round {i:3d}  β={beta:.2f}  labels {self.labels:>8,}  data {len(d):>8,}  val loss {res.val_loss:8.4f}  "
                  f"return {ev['mean_return']:8.1f}  ({t3 - t0:.1f} s)", flush=True)
        return row

    def validate(self, episodes: int | None = None) -> dict[str, Any]:
        """Deterministic return of the current learner on the validation episodes (the same every round)."""
        n = episodes or self.cfg.eval_episodes
        env = self.make_env(min(n, 8))
        try:
            return evaluate_policy(self.model, env, n, self.seed + 1_000_003)
        finally:
            env.close()

    def extend(self, rounds: int) -> None:
        """Raise the run's total to ``rounds`` DAgger rounds after round 0 (``reciperl resume RUN --rounds N``).

        A finished run holds its best round's weights (the returned policy), so its new rounds refit from
        those; an unfinished one goes on from its last round, as a plain resume does. The recipe saved with
        the next checkpoint carries the new count.
        """
        if self.cfg.algorithm == "bc":
            raise ValueError("a bc run has round 0 only; --rounds extends DAgger and distillation runs")
        if rounds <= self.cfg.rounds:
            raise ValueError(f"--rounds {rounds} does not extend the run: it already has imitation.rounds={self.cfg.rounds}")
        self.cfg = dataclasses.replace(self.cfg, rounds=rounds)
        self.recipe = dataclasses.replace(self.recipe, imitation=self.cfg)
        self.finished = False

    # ------------------------------------------------------------------ the loop
    def learn(self) -> dict[str, Any]:
        """Run the remaining rounds; the model ends as the best round's. Interruptions keep the last round."""
        keep = self.run_dir is not None
        lock = RunLock(self.run_dir).acquire() if keep else None
        restore = self._install_signal_handlers()
        try:
            while self.round < self.num_rounds and not self.finished:
                if self.labels_left() == 0:
                    break
                self.run_round()
                if keep:
                    self.save()
            self.finished = True
            if self.best is not None:
                self.model.load_state_dict(self.best["model"])
            if keep:
                self.save()
        except KeyboardInterrupt as e:
            if keep:
                e.run_dir = self.run_dir  # type: ignore[attr-defined]  # the CLI names the run to resume
            raise
        finally:
            restore()
            if lock is not None:
                lock.release()
            self.env.close()
        return {"rounds": self.round, "labels": self.labels, "best_round": self.best["round"] if self.best else None,
                "best_return": self.best["return"] if self.best else float("nan"), "wall_time": self.wall_time}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Checkpoint format 2 (the policy loads like any run's) plus the ``imitation`` block to resume."""
        from reciperl import __version__
        from reciperl.policies import policy_spec

        L = self.learner
        return {
            "recipe": to_dict(self.recipe),
            "env_id": self.env_id,
            "seed": self.seed,
            "policy": policy_spec(L.observation_space, L.action_space, L.image, L.layout),
            "learner": L.state_dict(),
            "imitation": {
                "expert": self.expert_name,
                "round": self.round,
                "labels": self.labels,
                "dataset_size": len(self.dataset),
                "history": [dict(h) for h in self.history],
                "best": copy.deepcopy(self.best),
                "optimizer": self.optimizer.state_dict(),
                "finished": self.finished,
                "wall_time": self.wall_time,
                "rng": global_rng_state(),
            },
            "version": __version__,
        }

    def save(self) -> Path:
        """Write the dataset, then the checkpoint (a resume trusts the checkpoint's round count)."""
        assert self.run_dir is not None
        def write() -> Path:
            self.dataset.save(self.run_dir / DATASET_FILE)
            return save_checkpoint(self.state_dict(), checkpoint_path(self.run_dir))

        out = self._guarded(write)
        self._raise_pending()
        return out

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        im = sd["imitation"]
        self.learner.load_state_dict(sd["learner"])
        self.optimizer.load_state_dict(im["optimizer"])
        self.round, self.labels = int(im["round"]), int(im["labels"])
        self.history = [dict(h) for h in im["history"]]
        self.best = im["best"]
        self.finished = bool(im["finished"])
        self.wall_time = float(im["wall_time"])
        restore_global_rng_state(im["rng"])
        if self.run_dir is not None and im["dataset_size"]:
            d = load_dataset(self.run_dir / DATASET_FILE, env_id=self.env_id)
            if len(d) < im["dataset_size"]:
                raise ValueError(f"{self.run_dir / DATASET_FILE} holds {len(d)} samples but the checkpoint counts "
                                 f"{im['dataset_size']}; the run directory was changed by hand")
            d = d.head(int(im["dataset_size"]))  # a dataset written after the checkpoint's round is cut back to it
            self.dataset = Dataset(**d.arrays(), provenance=self._provenance())
        if self.logger is not None:
            self.logger.truncate_after(self.labels)

    @classmethod
    def from_checkpoint(cls, run_dir: str | Path, expert: Any = None, progress: bool = False,
                        runs_dir: str | Path = "runs") -> "ImitationRun":
        """Resume the imitation run in ``run_dir`` (its expert is found again by the name it was saved under)."""
        from reciperl.experts import make_expert
        from reciperl.io.checkpoint import CheckpointError

        run_dir = Path(run_dir)
        sd = load_checkpoint(checkpoint_path(run_dir))
        if "imitation" not in sd:
            raise CheckpointError(f"{run_dir} is not an imitation run; continue it with `reciperl resume {run_dir}`")
        recipe = from_dict(sd["recipe"])
        if expert is None:
            name = sd["imitation"]["expert"]
            from reciperl.experts import BUILTIN_EXPERTS, BUILTIN_PREFIX

            expert = make_expert(BUILTIN_PREFIX + name if name in BUILTIN_EXPERTS else name, runs_dir=runs_dir)
        run = cls(recipe, sd["env_id"], expert, seed=int(sd["seed"]), run_dir=run_dir, progress=progress)
        run.load_state_dict(sd)
        return run


def _expert_name(expert: Any, dataset: Any) -> str:
    if expert is None:
        prov = dataset.provenance if isinstance(dataset, Dataset) else {}
        return str(prov.get("expert") or "a recorded dataset")
    return str(getattr(expert, "name", "") or getattr(expert, "path", "") or repr(expert))


def _check_actions(data: Dataset, dist: Any, env_id: str) -> None:
    """A recorded dataset's labels must be actions of this env's action space."""
    a = data.expert_actions
    if dist.discrete:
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
        from reciperl.api import write_eval
        from reciperl.evaluate.plots import plot_curve

        write_eval(run.run_dir, ev)
        if run.logger is not None:
            run.logger.close()
        plot_curve(run.run_dir / "metrics.csv", run.run_dir / "curve.png",
                   title=f"{run.recipe.name} from {run.expert_name} on {run.env_id} (x: expert labels)")
    return {**out, "eval": ev}


__all__ = ["DATASET_FILE", "ImitationRun", "finish_imitation"]


