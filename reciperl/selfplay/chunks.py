"""Self-play chunks: population snapshots, pool draws and yardstick games at every chunk end.

Training runs in chunks of ``multiagent.chunk_steps`` env steps (rounded up to whole iterations).
:class:`ChunkSchedule` is the callback that ends them, on the iteration that completes a chunk:

1. each side's current policy joins its population (``<run>/<side>/population``) as member
   ``<side>@<env steps of the run>`` (both sides' members of one chunk share the step, so the
   population index is the training stage), and becomes ``<run>/<side>/checkpoints/last.pt``;
2. each side plays a deterministic evaluation against its scripted opponent in a separate env (the
   yardstick, logged as ``<side>/eval/...``; the runner's ``yardstick``);
3. the chunk is logged in ``<run>/chunks.json``;
4. the next chunk's pool decision is drawn (S-IPPO: with probability ``pool_prob`` the pooled side
   plays it against a member drawn uniformly from the opponent's pool: its whole population by
   default, or its ``pool_size`` newest members and/or all but the one added at this chunk end with
   ``pool_exclude_latest``, :func:`~reciperl.selfplay.opponents.pool_members`; an empty pool, the
   first chunk end with ``pool_exclude_latest``, leaves the next chunk live against live) and the
   per-env mixing stacks are rebuilt (each env keeps its member while it stays in the pool; the
   chunk's mixing scores are logged and the run's halved).

All of it happens before the runner's iteration-end snapshot, so an interruption keeps the chunk
end whole; its state (counters, the chunk log, population sizes, the opponents' pool state) is
saved in every checkpoint under ``callbacks["selfplay"]``, and a resume cuts populations written
after the checkpoint back to it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from reciperl.io.checkpoint import CheckpointError, save_checkpoint, write_atomic
from reciperl.io.rundir import checkpoint_path
from reciperl.learn.callbacks import Callback
from reciperl.learn.distributed import DistContext
from reciperl.selfplay.opponents import SelfPlayOpponents
from reciperl.selfplay.population import POPULATION_FILE, Population

if TYPE_CHECKING:  # pragma: no cover
    from reciperl.selfplay.runner import SelfPlayRunner

CHUNKS_FILE = "chunks.json"


def draw_pool_side(generator: torch.Generator, prob: float, pool_sides: str, sides: tuple[str, str]) -> str | None:
    """The side that plays the next chunk against a frozen opponent, or None (live against live).

    One uniform draw ``u`` per chunk end (drawn whatever ``prob`` is, so the stream does not depend on
    it). ``pool_sides`` a side: that side when ``u < prob``. ``both``: ``sides[1]`` (the defender) when
    ``u < prob``, ``sides[0]`` when ``prob <= u < 2 prob``: each side with probability ``prob``, never both.
    """
    u = float(torch.rand((), generator=generator, dtype=torch.float64))
    if pool_sides == "both":
        return sides[1] if u < prob else sides[0] if u < 2 * prob else None
    return pool_sides if u < prob else None


def draw_member(generator: torch.Generator, n: int) -> int:
    """A uniform index into a population of ``n`` members."""
    return int(torch.randint(n, (), generator=generator))


class ChunkSchedule(Callback):
    """Ends a chunk every ``chunk_iters`` iterations (see the module docstring); the self-play run's state."""

    state_key = "selfplay"

    def __init__(self, runner: "SelfPlayRunner", opponents: SelfPlayOpponents, chunk_iters: int) -> None:
        self.runner, self.opponents, self.chunk_iters = runner, opponents, chunk_iters
        self.chunk = self.chunk_iteration = self.chunk_start_step = 0
        self.chunks: list[dict[str, Any]] = []

    def on_iteration_end(self, runner: Any, stats: dict[str, float]) -> None:
        self.chunk_iteration += 1
        stats["chunk/index"] = float(self.chunk)
        stats["chunk/pooled"] = float(self.opponents.pooled_side is not None)
        if self.chunk_iteration >= self.chunk_iters:
            self.end_chunk(stats)

    def on_training_end(self, runner: Any) -> None:
        if runner.run_dir is not None:  # every side's latest policy, whether or not a chunk just ended
            for s in runner.sides:
                save_checkpoint(runner.policy_state(s), checkpoint_path(runner.side_dir(s)))

    def end_chunk(self, stats: dict[str, float]) -> None:
        run, opp = self.runner, self.opponents
        entry: dict[str, Any] = {
            "chunk": self.chunk, "start_step": self.chunk_start_step, "end_step": run.global_step,
            "iterations": self.chunk_iteration, "pooled_side": opp.pooled_side, "opponent": opp.pooled_member,
            "paused": opp.opponent[opp.pooled_side] if opp.pooled_side is not None else None, "members": {},
        }
        if any(opp.mix.values()):
            entry["mixed_opponents"] = {s: dict(c) for s, c in opp.mixed_counts.items() if c}
            entry["mixed_scores"] = opp.end_chunk_scores()  # {frozen side: {member: [games, the learner's score]}}
        if run.run_dir is not None:
            for s in run.sides:
                entry["members"][s] = run.populations[s].add_checkpoint(run.policy_state(s), run.global_step).name
                save_checkpoint(run.policy_state(s), checkpoint_path(run.side_dir(s)))
        dist, root = _parallel(run), _population_root(run)
        if dist.active and root is not None:  # rank 0 wrote the members: every rank reads them
            _read_main_rank_populations(run, root, {s: len(p) + 1 for s, p in run.populations.items()})
            entry["members"] = {s: p.members[-1].name for s, p in run.populations.items()}
        if run.recipe.multiagent.eval_episodes > 0 and dist.is_main:  # the yardstick: rank 0's (it trains nothing)
            entry["yardstick"] = {}
            for s in run.sides:
                ev = run.yardstick(s)
                if ev is None:
                    continue
                entry["yardstick"][s] = ev
                stats.update({f"{s}/eval/{k}": v for k, v in ev.items()})
        self.chunks.append(entry)
        self.write_log()
        # the next chunk
        self.chunk += 1
        self.chunk_iteration = 0
        self.chunk_start_step = run.global_step
        opp.mixed_counts = {s: {} for s in run.sides}
        ma = run.recipe.multiagent
        side = draw_pool_side(opp.generator, ma.pool_prob, ma.pool_sides, run.sides)
        opp.pooled_side = opp.pooled_member = None
        if side is not None and root is not None:
            other = opp.opponent[side]
            pool = opp.pool(other, exclude=entry["members"].get(other))  # the whole population by default
            if pool:
                opp.pooled_side, opp.pooled_member = side, pool[draw_member(opp.generator, len(pool))].name
        opp.rebuild()

    def write_log(self) -> None:
        if self.runner.run_dir is not None:
            write_atomic(self.runner.run_dir / CHUNKS_FILE, json.dumps(self.chunks, indent=1, default=float).encode(),
                         what="chunk log")

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        return {**self.opponents.state_dict(),
                "chunk": self.chunk, "chunk_iteration": self.chunk_iteration, "chunk_start_step": self.chunk_start_step,
                "population_sizes": {s: len(p) for s, p in self.runner.populations.items()},
                "chunks": json.loads(json.dumps(self.chunks, default=float))}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        run = self.runner
        self.opponents.load_state_dict(sd)
        self.chunk, self.chunk_iteration, self.chunk_start_step = sd["chunk"], sd["chunk_iteration"], sd["chunk_start_step"]
        self.chunks = list(sd["chunks"])
        dist, root = _parallel(run), _population_root(run)
        if run.run_dir is not None:
            for s in run.sides:  # members written after the checkpoint (a kill during a chunk end) are dropped
                run.populations[s] = open_population(run.side_dir(s) / "population", s, run.env_id,
                                                     int(sd["population_sizes"][s]))
            self.write_log()
        if dist.active and root is not None:  # rank 0 has cut the populations back: the others read them
            _read_main_rank_populations(run, root, {s: int(n) for s, n in sd["population_sizes"].items()})
        self.opponents.reset_cache()
        self.opponents.rebuild()


def _parallel(run: Any) -> DistContext:
    """The run's data-parallel context (one process when it has none)."""
    return getattr(run, "parallel", None) or DistContext()


def _population_root(run: Any) -> Path | None:
    """Where the run's populations live: its run directory, or rank 0's under torchrun (None: no populations)."""
    return getattr(run, "population_root", run.run_dir)


def _read_main_rank_populations(run: Any, root: Path, sizes: dict[str, int]) -> None:
    """Under torchrun, after rank 0 has written its populations: wait for it, then every other rank reads
    them (``sizes`` members each; rank 0 keeps its own)."""
    _parallel(run).barrier()
    if run.run_dir is None:
        for s in run.sides:
            run.populations[s] = open_population(root / s / "population", s, run.env_id, sizes[s])


def open_population(directory: Path, side: str, env_id: str, keep: int) -> Population:
    """The side's population as a checkpoint knew it: its first ``keep`` members (later ones are dropped)."""
    if not (directory / POPULATION_FILE).exists():
        if keep:
            raise CheckpointError(f"the {side} population {directory} is missing; the checkpoint records {keep} members")
        return Population(directory, side, env_id)
    pop = Population.load(directory)
    pop.check(side, env_id)
    if len(pop) < keep:
        raise CheckpointError(f"the {side} population {directory} has {len(pop)} members; the checkpoint records {keep}")
    if len(pop) > keep:
        pop.members = pop.members[:keep]
        if keep:
            pop.save()
        else:
            (directory / POPULATION_FILE).unlink()
    return pop


__all__ = ["CHUNKS_FILE", "ChunkSchedule", "draw_member", "draw_pool_side", "open_population"]
