"""The runner's own callbacks: episode statistics, periodic evaluation, metric logs, checkpoints, progress.

Each is an ordinary :class:`~reciperl.learn.callbacks.Callback`, so a user's callback sees the same
moments with the same data; :class:`~reciperl.learn.runner.Trainer` installs them in this order
before the user's.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np
import torch

from reciperl.io.progress import ProgressDisplay
from reciperl.learn.callbacks import Callback

if TYPE_CHECKING:  # pragma: no cover
    from reciperl.learn.runner import Runner


#: an env's per-episode info key -> the metric it is logged as: Stable-Baselines3's ``Monitor`` convention
#: (``info["is_success"]`` at an episode's end) gives ``rollout/success_rate`` over the last 100 episodes
#: in training and ``eval/success_rate`` in evaluations, SB3's own names
EPISODE_METRIC_NAMES = {"is_success": "rollout/success_rate"}
EVAL_METRIC_NAMES = {"is_success": "success_rate"}


class EpisodeStats(Callback):
    """Returns, lengths and env-reported metrics of the last 100 finished training episodes.

    An episode whose metric is NaN (an env reporting ``is_success`` on some episodes only) does not
    count toward that metric's mean, as SB3 counts only the episodes whose info holds the key.
    ``finished`` lists ``(env step, return, length)`` of the episodes that ended in the current
    rollout (emptied when the next one starts): what the loggers write per episode.

    The runner :meth:`push`-es each step's episode ends and :meth:`flush`-es them once per rollout:
    reading the tensors (``.cpu()``, a boolean mask) would make the step loop wait for the device on
    a GPU, so the step loop only keeps device copies and one flush reads them all.
    """

    def __init__(self, window: int = 100) -> None:
        self.window = window
        self.episodes = 0
        self.returns: deque[float] = deque(maxlen=window)
        self.lengths: deque[float] = deque(maxlen=window)
        self.metrics: dict[str, deque[float]] = {}
        self.finished: list[tuple[int, float, float]] = []
        self._pending: list[tuple[dict[str, Any], int | None]] = []

    def push(self, info: dict, step: int | None = None) -> None:
        """:meth:`record` later: device copies of this step's episode-end info (the env may reuse its buffers),
        recorded in order at the next :meth:`flush`; nothing here waits for the device."""
        keep = {k: info[k].clone() for k in ("done", "episode_return", "episode_length")}
        keep["episode_metrics"] = {k: v.clone() for k, v in info.get("episode_metrics", {}).items()}
        self._pending.append((keep, step))

    def flush(self) -> None:
        """Record every pushed step, in order: the steps stacked and read from the device once per field."""
        pending, self._pending = self._pending, []
        if not pending:
            return
        keys = list(pending[0][0]["episode_metrics"])  # in the env's order (the logged columns' order)
        if any(list(info["episode_metrics"]) != keys for info, _ in pending):  # an env whose metrics vary: step by step
            for info, step in pending:
                self.record(info, step)
            return
        read = {k: torch.stack([info[k] for info, _ in pending]).cpu() for k in ("done", "episode_return", "episode_length")}
        metrics = {k: torch.stack([info["episode_metrics"][k] for info, _ in pending]).cpu() for k in keys}
        for i, (_, step) in enumerate(pending):
            self.record({**{k: v[i] for k, v in read.items()}, "episode_metrics": {k: v[i] for k, v in metrics.items()}}, step)

    def record(self, info: dict, step: int | None = None) -> None:
        """The episodes that ended at this step (the runner calls it only on such steps); ``step``: the env
        steps counted once this step is (CleanRL's ``global_step`` at the step), kept in :attr:`finished`."""
        d = info["done"].cpu()
        rets = info["episode_return"].cpu()[d].tolist()
        lens = info["episode_length"].cpu()[d].tolist()
        self.returns.extend(rets)
        self.lengths.extend(lens)
        self.episodes += len(rets)
        if step is not None:
            self.finished.extend((step, float(r), float(n)) for r, n in zip(rets, lens))
        for k, v in info.get("episode_metrics", {}).items():
            vals = [x for x in v.cpu()[d].tolist() if x == x]  # NaN: this episode did not report it
            if vals or k in self.metrics:
                self.metrics.setdefault(k, deque(maxlen=self.window)).extend(vals)

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> None:
        self.flush()
        if self.returns:
            stats["charts/episodic_return"] = float(np.mean(self.returns))
            stats["charts/episodic_length"] = float(np.mean(self.lengths))
        for k, v in self.metrics.items():
            if v:
                stats[EPISODE_METRIC_NAMES.get(k, k)] = float(np.mean(v))

    def state_dict(self) -> dict[str, Any]:
        self.flush()
        return {"episodes": self.episodes, "returns": list(self.returns), "lengths": list(self.lengths),
                "metrics": {k: list(v) for k, v in self.metrics.items()}}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self._pending = []
        self.episodes = int(sd.get("episodes", 0))
        self.returns = deque(sd["returns"], maxlen=self.window)
        self.lengths = deque(sd["lengths"], maxlen=self.window)
        self.metrics = {k: deque(v, maxlen=self.window) for k, v in sd.get("metrics", {}).items()}


class BestCheckpoint:
    """``checkpoints/best.pt``: the training state at the evaluation with the highest mean return so far.

    :class:`PeriodicEvaluation` hands it every periodic evaluation (``train.eval_every``) and
    :func:`reciperl.api.finish` the final one; an evaluation whose mean return beats every earlier
    one (strictly, as Stable-Baselines3's ``EvalCallback`` keeps its ``best_model``) writes the
    runner's whole state there, through the same atomic, checksummed path as ``last.pt``, with
    ``best: {mean_return, std_return, episodes, global_step, iteration}`` added. The score to beat is
    read back from an existing ``best.pt`` the first time, so a resumed run keeps the best of its
    whole history (the final evaluation included, which no ``last.pt`` records). Nothing else of
    training changes: the file is written between iterations from a read-only state dict.
    """

    def __init__(self) -> None:
        self.best: float | None = None  # the mean return to beat (None: nothing evaluated yet)
        self._read = False

    def _score_on_disk(self, path: Path) -> float | None:
        from reciperl.io.checkpoint import CheckpointError, load_checkpoint

        if not path.is_file():
            return None
        try:
            return float(load_checkpoint(path, check_finite=False)["best"]["mean_return"])
        except (CheckpointError, KeyError, TypeError, ValueError):  # unreadable: the next evaluation replaces it
            return None

    def consider(self, runner: "Runner", ev: dict[str, Any]) -> bool:
        """Write ``best.pt`` if ``ev`` (an evaluation of the runner's current policy) is the best so far."""
        if runner.run_dir is None:
            return False
        from reciperl.io.checkpoint import save_checkpoint
        from reciperl.io.rundir import checkpoint_path

        path = checkpoint_path(runner.run_dir, "best")
        if not self._read:
            self._read = True
            self.best = self._score_on_disk(path)
        score = float(ev["mean_return"])
        if not np.isfinite(score) or (self.best is not None and score <= self.best):
            return False
        sd = runner.state_dict()
        sd["best"] = {"mean_return": score, "std_return": float(ev.get("std_return", float("nan"))),
                      "episodes": int(ev.get("episodes", 0)), "global_step": int(runner.global_step),
                      "iteration": int(runner.iteration)}
        runner.guarded(lambda: save_checkpoint(sd, path))
        self.best = score
        return True


class PeriodicEvaluation(Callback):
    """A deterministic evaluation every ``every`` iterations (not on the last: the caller evaluates then).

    ``best``: a :class:`BestCheckpoint` that sees each evaluation (``checkpoints/best.pt``).
    """

    def __init__(self, every: int, best: BestCheckpoint | None = None) -> None:
        self.every = every
        self.best = best

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> None:
        if not self.every or runner.iteration % self.every or runner.iteration == runner.num_iterations:
            return
        ev = runner.evaluate()
        if self.best is not None:
            self.best.consider(runner, ev)
        stats["eval/mean_return"] = ev["mean_return"]
        stats["eval/std_return"] = ev["std_return"]
        stats.update({f"eval/{EVAL_METRIC_NAMES.get(k, k)}": v for k, v in ev["metrics"].items()})


#: keys a training run logs only after its first rows (the first finished episode, the first evaluation):
#: declared up front so that metrics.csv, whose header is written once, has their columns
LATE_KEYS = ("charts/episodic_return", "charts/episodic_length", "eval/mean_return", "eval/std_return")


def log_recipe(logger: Any, recipe: Any) -> None:
    """The recipe to a logger's sinks as hyperparameters (flat keys) and as its YAML."""
    from reciperl.recipe.overrides import flatten, to_dict, to_yaml

    logger.hparams(flatten(to_dict(recipe)), to_yaml(recipe))


class MetricLogging(Callback):
    """One ``metrics.csv`` row per iteration under the run directory, and the same row to the sinks
    ``train.loggers`` names (TensorBoard events by default; W&B), with each finished episode and,
    once per run, the recipe as hyperparameters.

    The file is append-only (see :mod:`reciperl.io.logging`); it is fsynced whenever the runner
    writes a checkpoint, so every row the checkpoint counts is on disk with it. ``loggers`` None
    reads ``train.loggers`` from the runner's recipe at the start.
    """

    def __init__(self, run_dir: str | Path, loggers: tuple[str, ...] | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.loggers_names = loggers
        if loggers is not None:
            from reciperl.io.logging import check_loggers

            check_loggers(loggers)  # an unknown name or a missing package fails before training starts
        self.logger: Any = None

    def _names(self, runner: "Runner") -> tuple[str, ...]:
        if self.loggers_names is not None:
            return self.loggers_names
        recipe = getattr(runner, "recipe", None)
        return tuple(getattr(getattr(recipe, "train", None), "loggers", ("tensorboard",)))

    def on_training_start(self, runner: "Runner") -> None:
        if self.logger is None:
            from reciperl.io.logging import MetricLogger, make_sinks

            self.logger = MetricLogger(self.run_dir, columns=LATE_KEYS, sinks=make_sinks(self.run_dir, self._names(runner)))
            self.logger.truncate_after(runner.global_step)  # a resumed run repeats nothing it logged
            if self.logger.n_rows == 0:  # a fresh run: its recipe, once
                log_recipe(self.logger, runner.recipe)

    def on_checkpoint(self, runner: "Runner", path: Path) -> None:
        self.sync()

    def sync(self) -> None:
        """fsync the metrics files (before a periodic checkpoint, and after every checkpoint)."""
        for lg in self._loggers():
            lg.sync()

    def _loggers(self) -> list[Any]:
        return [self.logger] if self.logger is not None else []

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> None:
        if self.logger is not None:
            # signals held while the row and its TensorBoard events are written: a signal raised inside the
            # event writer's queue can leave its thread asleep for a whole flush interval at close
            def write() -> None:
                self.logger.episodes(finished_episodes(runner.episode_stats, runner.global_step))
                self.logger.log(runner.global_step, stats)

            runner.guarded(write)

    def log(self, step: int, stats: dict[str, float]) -> None:
        if self.logger is not None:
            self.logger.log(step, stats)

    def close(self) -> None:
        if self.logger is not None:
            self.logger.close()
            self.logger = None


def finished_episodes(stats: EpisodeStats, step: int) -> list[tuple[int, float, float]]:
    """The episodes of the iteration that just ended, their steps capped at the iteration's (an imitation
    round counts labels, not env steps)."""
    return [(min(s, step), r, n) for s, r, n in stats.finished]


class AgentMetricLogging(MetricLogging):
    """A multi-agent run's metrics: ``<run>/metrics.csv`` with every key (``<agent>/...`` prefixed) and one
    sub-run per agent, ``<run>/<agent>/metrics.csv`` + its sinks (TensorBoard events, W&B), holding that
    agent's keys without the prefix and the run's shared keys (so TensorBoard overlays the agents)."""

    def __init__(self, run_dir: str | Path, agents: tuple[str, ...], loggers: tuple[str, ...] | None = None) -> None:
        super().__init__(run_dir, loggers)
        self.agents = agents
        self.loggers: dict[str, Any] = {}

    def on_training_start(self, runner: "Runner") -> None:
        if self.loggers:
            return
        from reciperl.io.logging import MetricLogger, make_sinks

        self.loggers[""] = MetricLogger(self.run_dir, tensorboard=False,
                                        columns=[f"{a}/{k}" for a in self.agents for k in LATE_KEYS])
        names = self._names(runner)
        for a in self.agents:
            (self.run_dir / a).mkdir(parents=True, exist_ok=True)
            self.loggers[a] = MetricLogger(self.run_dir / a, columns=LATE_KEYS, sinks=make_sinks(self.run_dir / a, names))
        for lg in self.loggers.values():
            lg.truncate_after(runner.global_step)  # a resumed run repeats nothing it logged
        for a in self.agents:
            if self.loggers[a].n_rows == 0:
                lr = runner.learners.get(a) if hasattr(runner, "learners") else None
                log_recipe(self.loggers[a], lr.recipe if lr is not None else runner.recipe)
        self.logger = self.loggers[""]

    def log(self, step: int, stats: dict[str, float]) -> None:
        if not self.loggers:
            return
        self.loggers[""].log(step, stats)
        shared = {k: v for k, v in stats.items() if not any(k.startswith(f"{a}/") for a in self.agents)}
        for a in self.agents:
            p = f"{a}/"
            self.loggers[a].log(step, {**{k[len(p):]: v for k, v in stats.items() if k.startswith(p)}, **shared})

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> None:
        def write() -> None:
            for a in self.agents:
                if a in self.loggers and a in getattr(runner, "agent_stats", {}):
                    self.loggers[a].episodes(finished_episodes(runner.agent_stats[a], runner.global_step))
            self.log(runner.global_step, stats)

        runner.guarded(write)  # signals held, as in MetricLogging

    def _loggers(self) -> list[Any]:
        return list(self.loggers.values())

    def close(self) -> None:
        for lg in self.loggers.values():
            lg.close()
        self.loggers = {}
        self.logger = None


class PeriodicCheckpoint(Callback):
    """``checkpoints/last.pt`` every ``every`` iterations, and after ``minutes`` of wall time since the last one.

    Signals, divergence and the end of training write a checkpoint anyway; only a kill -9, an
    out-of-memory kill or a power cut skip that, and without a periodic checkpoint they would lose
    the whole run. The time rule (``train.checkpoint_minutes``, default 5; 0 = off) bounds that loss
    for every run, whatever its ``checkpoint_every``. Its cost is one checkpoint write (serialise,
    checksum, fsync, rename: milliseconds for the usual networks) per ``minutes``; the checkpoint is
    written between iterations and reads the training state only, so training is unchanged.
    ``minutes=None`` reads ``train.checkpoint_minutes`` from the runner's recipe at the start.
    """

    def __init__(self, every: int, minutes: float | None = None) -> None:
        self.every = every
        self.minutes = minutes
        self._last = 0.0

    def on_training_start(self, runner: "Runner") -> None:
        if self.minutes is None:
            recipe = getattr(runner, "recipe", None)
            self.minutes = float(getattr(getattr(recipe, "train", None), "checkpoint_minutes", 0.0) or 0.0)
        self._last = time.monotonic()

    def on_checkpoint(self, runner: "Runner", path: Any) -> None:
        self._last = time.monotonic()  # any checkpoint (periodic, signal, final) restarts the clock

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> None:
        if runner.run_dir is None:
            return
        due = bool(self.every) and runner.iteration % self.every == 0
        if not due and self.minutes and time.monotonic() - self._last >= 60.0 * self.minutes:
            due = runner.iteration < runner.num_iterations  # the last iteration is saved at the end anyway
        if due:
            for cb in getattr(runner, "own_callbacks", ()):  # the rows this checkpoint counts reach the disk first
                if isinstance(cb, MetricLogging):
                    cb.sync()
            runner.save()


class Progress(Callback):
    """The training runs' progress (:class:`~reciperl.io.progress.ProgressDisplay`): a live bar on a
    terminal; outside one (logs, ``nohup``, CI) one line every ``interval`` seconds, with the ETA and
    the latest evaluation."""

    def __init__(self, interval: float = 5.0, stream: TextIO | None = None, tty: bool | None = None) -> None:
        self.interval = interval
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.display: ProgressDisplay | None = None

    def on_training_start(self, runner: "Runner") -> None:
        self.display = ProgressDisplay(str(runner.env_id), runner.num_iterations * runner.batch_size, "step",
                                       initial=runner.global_step, interval=self.interval, stream=self.stream, tty=self.tty)

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> None:
        if self.display is None:
            self.on_training_start(runner)
        ret = stats.get("charts/episodic_return", float("nan"))
        rets = " | ".join(f"{a} {stats[f'{a}/charts/episodic_return']:.1f}" for a in runner.learners
                          if f"{a}/charts/episodic_return" in stats) if runner.multi else f"{ret:.1f}"
        ev = stats.get("eval/mean_return")
        assert self.display is not None
        self.display.update(runner.global_step, {"SPS": f"{stats['charts/sps']:,.0f}", "return": rets or "-"}, evaluation=ev)

    def close(self) -> None:
        if self.display is not None:
            self.display.close()
            self.display = None


__all__ = ["AgentMetricLogging", "BestCheckpoint", "EPISODE_METRIC_NAMES", "EVAL_METRIC_NAMES", "EpisodeStats", "MetricLogging", "PeriodicCheckpoint", "PeriodicEvaluation", "Progress"]
