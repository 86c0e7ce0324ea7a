"""The Information Plane protocol as one call (what ``reciperl infoplane`` runs).

"Analysis of the Information Plane for Deep Reinforcement Learning Using Proximal Policy
Optimization": train the ``infoplane-ppo`` recipe (the paper's Table II: SB3's PPO defaults, 32-32
tanh, 2048 steps, 10 epochs of 64-sample minibatches) on CartPole-v1, measure the Information Plane
after every optimiser step (:class:`~reciperl.analysis.recorder.InformationPlaneRecorder`), run the
Fibonacci-seed test stage before every collection
(:class:`~reciperl.analysis.test_stage.TestStageRecorder`), and draw the figures
(:func:`~reciperl.analysis.figures.make_figures`).

Training runs on the env given: Gymnasium's ``CartPole-v1`` by default. With Table II's single env
it is faster than the batched twin ``reciperl/CartPole-v1`` (measured here, one env: a 2048-step
collection 0.14 s of CPU against 0.37 s for the twin, whose ~30 tensor operations per step only pay
off across many envs; four whole iterations 1.9–2.4 s against 2.3–2.8 s), and it is the env the
paper trained on. ``twin=True`` trains on the twin instead (the same equations step for step, but
resets from the twin's own generator, so a different run). The test stage runs batched on the twin
either way: 100 episodes at once, each reset exactly as Gymnasium's ``env.reset(seed=s)``.

The run directory holds what ``reciperl train`` writes (recipe.yaml, metrics.csv, the checkpoint)
and ``infoplane.csv`` (one row per epoch), ``infoplane.json`` (what the columns mean: pairs,
estimators, N, k, ceilings, cost), ``test_stage.npz`` and ``figures/*.png``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from reciperl.io.checkpoint import write_atomic
from reciperl.analysis.recorder import ESTIMATOR_SPECS, ESTIMATORS, InformationPlaneRecorder, estimator_label
from reciperl.analysis.test_stage import CARTPOLE_IDS, TestStage, TestStageRecorder
from reciperl.learn.callbacks import Callback

#: the preset of the paper's Table II
DEFAULT_RECIPE = "infoplane-ppo"


class InfoPlaneRun(Callback):
    """The options of an Information Plane run that are no recorder's (the env asked for, whether to
    draw the figures), kept in its checkpoints so ``reciperl resume`` finishes the run as it began."""

    state_key = "infoplane_run"

    def __init__(self, env: str, figures: bool = True) -> None:
        self.env, self.figures = env, figures

    def state_dict(self) -> dict[str, Any]:
        return {"env": self.env, "figures": self.figures}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.env, self.figures = str(state["env"]), bool(state["figures"])


@dataclass
class InfoPlaneResult:
    """What :func:`run_infoplane` hands back."""

    run_dir: Path | None
    steps: int
    wall_time: float  # seconds of the whole training loop (recorder and test stage included)
    train_env: str
    recorder: InformationPlaneRecorder | None
    test_stage: TestStageRecorder | None
    figures: list[Path] = field(default_factory=list)
    trainer: Any = None

    @property
    def rows(self) -> list[dict[str, Any]]:
        return self.recorder.rows if self.recorder is not None else []


def train_env_for(env: str, twin: bool = True) -> str:
    """The env id training runs on: the batched twin for CartPole-v1 when ``twin`` (see the module doc)."""
    return "reciperl/CartPole-v1" if twin and env in CARTPOLE_IDS else env


def run_infoplane(steps: int | None = 100_000, seed: int = 0, recipe: str = DEFAULT_RECIPE, env: str = "CartPole-v1",
                  runs_dir: str | Path | None = "runs", name: str | None = None, overrides: list[str] | None = None,
                  test_stage: bool = True, probe: int = 512, estimator: str = "ksg", zscore: bool = False,
                  critic: bool = False, k: int = 3, null: int = 16, reference: str | None = "auto",
                  record: bool = True, figures: bool = True, twin: bool = False, progress: bool = False,
                  trajectory_stages: int | None = 20, test_every: int = 1, compare: list[str] | tuple[str, ...] = ()
                  ) -> InfoPlaneResult:
    """Train with the Information Plane recorder and the test stage; write the run directory.

    Args:
        steps: environment steps (None: the recipe's ``train.total_steps``); 1e5 = 49 updates,
            490 epochs, 15,680 optimiser steps with ``infoplane-ppo``.
        recipe, env, seed, overrides: as ``reciperl train``.
        runs_dir, name: where the run directory goes (``runs_dir=None``: nothing written).
        test_stage: run the 100 Fibonacci-seed episodes before every collection.
        probe: probe-set size (test-stage states; 0: no probe).
        estimator, zscore, k, null, critic, reference, compare: the recorder's options
            (:class:`~reciperl.analysis.recorder.InformationPlaneRecorder`); the default estimator is
            the paper's, NPEET's KSG on raw values; ``reference``: "auto" (LQR on CartPole), an expert
            name (``reciperl imitate --expert``), or None; ``compare``: more estimator settings
            ("ksg-z", "mixed", "mixed-z", "binning") measured on the same minibatches.
        record: False trains the same run without the recorder (the overhead baseline).
        twin: train CartPole-v1 on the batched twin ``reciperl/CartPole-v1`` (see the module doc).
        trajectory_stages: test stages whose full trajectories are kept (None: all).
        test_every: run the test stage before every ``test_every``-th collection (1: every one, the
            paper's protocol; 2 halves its cost, which dominates the recorder's overhead at 1e6 steps).
    """
    from reciperl.io.rundir import create_run_dir, default_name
    from reciperl.learn.runner import Trainer
    from reciperl.recipe.overrides import apply_overrides, save_yaml
    from reciperl.recipe.registry import load_recipe

    if estimator not in ESTIMATORS:
        raise ValueError(f"--estimator must be one of {', '.join(ESTIMATORS)}, got {estimator!r}")
    for c in compare:
        if c not in ESTIMATOR_SPECS:
            raise ValueError(f"--compare must be one of {', '.join(ESTIMATOR_SPECS)}, got {c!r}")
    if probe < 0:
        raise ValueError(f"--probe must be >= 0, got {probe}")
    r = load_recipe(recipe, overrides or [])
    if steps is not None:
        r = apply_overrides(r, {"train.total_steps": int(steps)})
    train_env = train_env_for(env, twin)
    run_dir = None
    if runs_dir is not None:
        run_dir = create_run_dir(name or default_name(f"infoplane_{r.name}", env, seed), runs_dir)
        save_yaml(r, run_dir / "recipe.yaml")
    callbacks: list[Any] = [InfoPlaneRun(env, figures)]
    ts = rec = None
    if test_stage:
        ts = TestStageRecorder(TestStage(env if env in CARTPOLE_IDS else train_env, seed=seed), trajectory_stages=trajectory_stages,
                               every=test_every)
        callbacks.append(ts)
    if record:
        ref: Any = reference
        rec = InformationPlaneRecorder(reference=ref, estimator=estimator, k=k, zscore=zscore, critic=critic, null=null,
                                       probe=probe or None, test_stage=ts, seed=seed, compare=list(compare),
                                       path=run_dir / "infoplane.csv" if run_dir is not None else None)
        callbacks.append(rec)
    try:
        trainer = Trainer(r, train_env, seed=seed, run_dir=run_dir, progress=progress, env_id=train_env, callbacks=callbacks)
    except Exception:
        if run_dir is not None:
            import shutil

            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    t0 = time.perf_counter()
    out = trainer.learn()
    wall = time.perf_counter() - t0
    return finish_infoplane(trainer, out, wall, env, rec, ts, figures=figures)


def finish_infoplane(trainer: Any, out: dict[str, Any], wall: float, env: str, rec: InformationPlaneRecorder | None,
                     ts: TestStageRecorder | None, figures: bool = True) -> InfoPlaneResult:
    """After training (a new run or a resumed one): close the trainer, write ``test_stage.npz``,
    ``infoplane.json`` and the figures."""
    trainer.close_logger()
    trainer.env.close()
    run_dir, r, seed, train_env = trainer.run_dir, trainer.recipe, trainer.seed, trainer.env_id
    res = InfoPlaneResult(run_dir, out["global_step"], wall, train_env, rec, ts, trainer=trainer)
    if run_dir is not None:
        if ts is not None:
            ts.save(run_dir / "test_stage.npz")
        info = {"recipe": r.name, "env": env, "train_env": train_env, "seed": seed, "steps": res.steps,
                "wall_time_s": wall, "test_stage_s": ts.seconds if ts is not None else 0.0,
                "test_stage_episodes": ts.stage.episodes if ts is not None and ts.stage is not None else 0}
        if rec is not None:
            meta = rec.meta()
            meta.update(info)
            write_atomic(run_dir / "infoplane.json", json.dumps(meta, indent=2).encode(), what="Information Plane metadata")
            if figures and rec.rows:
                from reciperl.analysis.figures import make_figures

                res.figures = make_figures(run_dir, title=f"{r.name}, {env}, seed {seed}, {res.steps:,} steps, "
                                                          f"estimator {estimator_label(rec.estimator, rec.zscore)}")
        else:
            write_atomic(run_dir / "infoplane.json", json.dumps(info, indent=2).encode(), what="Information Plane metadata")
    return res


#: the callback states of an Information Plane run's checkpoint (what :func:`resume_infoplane` rebuilds)
INFOPLANE_STATE_KEYS = (InfoPlaneRun.state_key, InformationPlaneRecorder.state_key, TestStageRecorder.state_key)


def is_infoplane_checkpoint(sd: dict[str, Any]) -> bool:
    """Whether a checkpoint holds the state of an Information Plane recorder or a test stage."""
    states = sd.get("callbacks")
    return isinstance(states, dict) and any(k in states for k in INFOPLANE_STATE_KEYS)


def infoplane_callbacks(states: dict[str, Any], run_dir: Path, where: Any) -> tuple[InformationPlaneRecorder | None, TestStageRecorder | None, InfoPlaneRun]:
    """The recorder, the test stage and the options an Information Plane run was started with, rebuilt
    from what their checkpointed states hold (the states themselves are loaded by the runner)."""
    from reciperl.io.checkpoint import CheckpointError

    ts = rec = None
    try:
        o = states.get(InfoPlaneRun.state_key)
        run = InfoPlaneRun(str(o["env"]), bool(o["figures"])) if o is not None else InfoPlaneRun("", True)
        if TestStageRecorder.state_key in states:
            c = states[TestStageRecorder.state_key]["config"]
            st = c["stage"]
            stage = None if st is None else TestStage(str(st["env"]), seeds=[int(x) for x in st["seeds"]],
                                                      deterministic=bool(st["deterministic"]), seed=int(st["seed"]),
                                                      max_steps=st["max_steps"], options=dict(st["options"]))
            ts = TestStageRecorder(stage, trajectory_stages=c["trajectory_stages"], final=bool(c["final"]), every=int(c["every"]))
        if InformationPlaneRecorder.state_key in states:
            c = states[InformationPlaneRecorder.state_key]["config"]
            if c["reference_object"]:
                raise ValueError(f"the Information Plane recorder of {run_dir} was given a Python policy as its reference, "
                                 "which a checkpoint cannot hold; resume it from Python: Trainer.from_checkpoint(path, "
                                 "run_dir=..., callbacks=[TestStageRecorder(...), InformationPlaneRecorder(reference=<it>, ...)])")
            rec = InformationPlaneRecorder(reference=c["reference"], estimator=c["estimator"], k=int(c["k"]), zscore=bool(c["zscore"]),
                                           critic=bool(c["critic"]), null=int(c["null"]), probe=c["probe"],
                                           probe_every=c["probe_every"], test_stage=ts, seed=int(c["seed"]), noise=float(c["noise"]),
                                           path=run_dir / c["path"] if c["path"] else None, env_id=c["env_id"], agent=c["agent"])
    except (KeyError, TypeError, AttributeError) as e:
        raise CheckpointError(f"checkpoint {where} holds Information Plane recorder options this reciperl cannot read ({e!r})") from None
    return rec, ts, run


def resume_infoplane(run_dir: str | Path, steps: int | None = None, progress: bool = False, recipe: Any = None,
                     env: Any = None, callbacks: list[Any] | None = None, figures: bool | None = None,
                     on_ready: Any = None) -> InfoPlaneResult:
    """Continue an interrupted Information Plane run with the recorder and test stage it was started
    with (what ``reciperl resume RUN`` does for one): their states come back from the checkpoint, so
    the table, the test stages and the probe go on as in an uninterrupted run.

    ``recipe``/``env``/``callbacks`` as :meth:`~reciperl.learn.runner.Trainer.from_checkpoint`;
    ``steps``: a new total budget; ``figures``: None draws them when the run was started to;
    ``on_ready(trainer)`` runs once the checkpoint is loaded, before training goes on.
    """
    from reciperl.io.checkpoint import load_checkpoint
    from reciperl.io.rundir import checkpoint_path
    from reciperl.learn.runner import Trainer

    run_dir = Path(run_dir)
    path = checkpoint_path(run_dir)
    sd = load_checkpoint(path)
    rec, ts, opts = infoplane_callbacks(sd.get("callbacks") or {}, run_dir, path)
    mine = [opts] + [c for c in (ts, rec) if c is not None]
    trainer = Trainer.from_checkpoint(path, run_dir=run_dir, progress=progress, env=env, recipe=recipe,
                                      callbacks=mine + list(callbacks or []))
    if steps is not None and steps < trainer.global_step:
        trainer.env.close()
        raise ValueError(f"--steps {steps} is below the {trainer.global_step} steps already done")
    if on_ready is not None:
        on_ready(trainer)
    t0 = time.perf_counter()
    out = trainer.learn(steps)
    wall = time.perf_counter() - t0
    return finish_infoplane(trainer, out, wall, opts.env or trainer.env_id, rec, ts,
                            figures=opts.figures if figures is None else figures)


__all__ = ["DEFAULT_RECIPE", "INFOPLANE_STATE_KEYS", "InfoPlaneResult", "InfoPlaneRun", "finish_infoplane", "infoplane_callbacks",
           "is_infoplane_checkpoint", "resume_infoplane", "run_infoplane", "train_env_for"]
