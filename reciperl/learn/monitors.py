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

from reciperl.learn.callbacks import Callback

if TYPE_CHECKING:  # pragma: no cover
    from reciperl.learn.runner import Runner


class EpisodeStats(Callback):
    """Returns, lengths and env-reported metrics of the last 100 finished training episodes."""

    def __init__(self, window: int = 100) -> None:
        self.window = window
        self.episodes = 0
        self.returns: deque[float] = deque(maxlen=window)
        self.lengths: deque[float] = deque(maxlen=window)
        self.metrics: dict[str, deque[float]] = {}

    def record(self, info: dict) -> None:
        """The episodes that ended at this step (the runner calls it only on such steps)."""
        d = info["done"].cpu()
        rets = info["episode_return"].cpu()[d].tolist()
        self.returns.extend(rets)
        self.lengths.extend(info["episode_length"].cpu()[d].tolist())
        self.episodes += len(rets)
        for k, v in info.get("episode_metrics", {}).items():
            self.metrics.setdefault(k, deque(maxlen=self.window)).extend(v.cpu()[d].tolist())

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> None:
        if self.returns:
            stats["charts/episodic_return"] = float(np.mean(self.returns))
            stats["charts/episodic_length"] = float(np.mean(self.lengths))
        for k, v in self.metrics.items():
            if v:
                stats[k] = float(np.mean(v))

    def state_dict(self) -> dict[str, Any]:
        return {"episodes": self.episodes, "returns": list(self.returns), "lengths": list(self.lengths),
                "metrics": {k: list(v) for k, v in self.metrics.items()}}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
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
        stats.update({f"eval/{k}": v for k, v in ev["metrics"].items()})


#: keys a training run logs only after its first rows (the first finished episode, the first evaluation):
#: declared up front so that metrics.csv, whose header is written once, has their columns
LATE_KEYS = ("charts/episodic_return", "charts/episodic_length", "eval/mean_return", "eval/std_return")


class MetricLogging(Callback):
    """One ``metrics.csv`` row and TensorBoard scalars per iteration, under the run directory.

    The file is append-only (see :mod:`reciperl.io.logging`); it is fsynced whenever the runner
    writes a checkpoint, so every row the checkpoint counts is on disk with it.
    """

    def __init__(self, run_dir: str | Path) -> None:
        self.run_dir = Path(run_dir)
        self.logger: Any = None

    def on_training_start(self, runner: "Runner") -> None:
        if self.logger is None:
            from reciperl.io.logging import MetricLogger

            self.logger = MetricLogger(self.run_dir, columns=LATE_KEYS)
            self.logger.truncate_after(runner.global_step)  # a resumed run repeats nothing it logged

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
            runner.guarded(lambda: self.logger.log(runner.global_step, stats))

    def log(self, step: int, stats: dict[str, float]) -> None:
        if self.logger is not None:
            self.logger.log(step, stats)

    def close(self) -> None:
        if self.logger is not None:
            self.logger.close()
            self.logger = None


class AgentMetricLogging(MetricLogging):
    """A multi-agent run's metrics: ``<run>/metrics.csv`` with every key (``<agent>/...`` prefixed) and one
    sub-run per agent, ``<run>/<agent>/metrics.csv`` + TensorBoard events, holding that agent's keys
    without the prefix and the run's shared keys (so TensorBoard overlays the agents)."""

    def __init__(self, run_dir: str | Path, agents: tuple[str, ...]) -> None:
        super().__init__(run_dir)
        self.agents = agents
        self.loggers: dict[str, Any] = {}

    def on_training_start(self, runner: "Runner") -> None:
        if self.loggers:
            return
        from reciperl.io.logging import MetricLogger

        self.loggers[""] = MetricLogger(self.run_dir, tensorboard=False,
                                        columns=[f"{a}/{k}" for a in self.agents for k in LATE_KEYS])
        for a in self.agents:
            (self.run_dir / a).mkdir(parents=True, exist_ok=True)
            self.loggers[a] = MetricLogger(self.run_dir / a, columns=LATE_KEYS)
        for lg in self.loggers.values():
            lg.truncate_after(runner.global_step)  # a resumed run repeats nothing it logged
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
        runner.guarded(lambda: self.log(runner.global_step, stats))  # signals held, as in MetricLogging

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
    """A live bar on a terminal; outside one (logs, ``nohup``, CI) one line every ``interval`` seconds."""

    def __init__(self, interval: float = 5.0, stream: TextIO | None = None, tty: bool | None = None) -> None:
        self.interval = interval
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.bar: Any = None
        self._last = 0.0
        self._t0 = 0.0

    def on_training_start(self, runner: "Runner") -> None:
        self._t0 = self._last = time.perf_counter()
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=runner.num_iterations * runner.batch_size, initial=runner.global_step, unit="step",
                            dynamic_ncols=True, file=self.stream)

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> None:
        ret = stats.get("charts/episodic_return", float("nan"))
        rets = " | ".join(f"{a} {stats[f'{a}/charts/episodic_return']:.1f}" for a in runner.learners
                          if f"{a}/charts/episodic_return" in stats) if runner.multi else f"{ret:.1f}"
        if self.bar is not None:
            self.bar.update(runner.batch_size)
            self.bar.set_postfix(sps=f"{stats['charts/sps']:.0f}", ret=rets or "-")
            return
        now = time.perf_counter()
        if now - self._last >= self.interval or runner.iteration == runner.num_iterations:
            self._last = now
            total = runner.num_iterations * runner.batch_size
            line = (f"[{runner.env_id}] step {runner.global_step:,}/{total:,} ({100 * runner.global_step / max(1, total):.0f}%)"
                    f" | {stats['charts/sps']:,.0f} SPS | return {rets or '-'} | {now - self._t0:.0f} s")
            if "eval/mean_return" in stats:
                line += f" | eval {stats['eval/mean_return']:.1f}"
            print(line, file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


__all__ = ["AgentMetricLogging", "BestCheckpoint", "EpisodeStats", "MetricLogging", "PeriodicCheckpoint", "PeriodicEvaluation", "Progress"]
