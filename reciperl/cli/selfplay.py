"""``reciperl selfplay``: both sides of a multi-agent env learning at once (IPPO, MAPPO, S-IPPO presets).

``reciperl selfplay RECIPE --env reciperl/Combat-v0`` starts a run; ``reciperl selfplay --resume RUN``
(instead of RECIPE) continues an interrupted one from its last checkpoint, bit for bit on CPU
(``--steps`` then sets a new total budget). See :mod:`reciperl.selfplay.runner` for what a run writes.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from reciperl.cli.common import progress, reports, require_at_least, summary

COMBAT_ID = "reciperl/Combat-v0"  # the default --env (kept here: start-up imports only the standard library)


def cmd_selfplay(a: argparse.Namespace) -> int:
    if a.resume is not None:
        if a.recipe is not None:
            raise ValueError("give either RECIPE (a new run) or --resume RUN (continue one), not both")
        if a.name is not None or a.seed is not None:
            raise ValueError("--name and --seed describe a new run; a resumed run keeps its own (give --steps, or --set "
                             "for a key that may change mid-run)")
        from reciperl.io.rundir import resolve_run

        return resume_selfplay(resolve_run(a.resume, a.runs_dir), a)
    require_at_least("--eval-episodes", a.eval_episodes, 0, "0 skips the scripted-opponent yardstick")
    if a.recipe is None:
        raise ValueError("give a recipe (e.g. `reciperl selfplay ippo --env reciperl/Combat-v0`) or --resume RUN")
    require_at_least("--seed", a.seed, 0, "Gymnasium seeds are non-negative")
    from reciperl.selfplay.runner import selfplay

    res = _interruptible(lambda: selfplay(a.recipe, env=a.env or COMBAT_ID, steps=a.steps, seed=a.seed or 0, name=a.name,
                                          overrides=a.set, runs_dir=a.runs_dir, progress=progress(a),
                                          eval_episodes=a.eval_episodes))
    if isinstance(res, int):
        return res
    if reports(res):
        print_selfplay(res, "self-play finished")
    return 0


def resume_selfplay(run_dir: Path, a: argparse.Namespace) -> int:
    """Continue the self-play run in ``run_dir`` (also what ``reciperl resume`` can dispatch to)."""
    from reciperl.cli.train import announce_changes, resumed_recipe
    from reciperl.io.checkpoint import load_checkpoint
    from reciperl.io.history import RecordResume
    from reciperl.io.rundir import checkpoint_path
    from reciperl.selfplay.runner import SelfPlayRunner, finish_selfplay, migrate_selfplay_checkpoint

    require_at_least("--eval-episodes", getattr(a, "eval_episodes", None), 0, "0 skips the scripted-opponent yardstick")
    overrides = getattr(a, "set", None) or []
    recipe, changes = (resumed_recipe(migrate_selfplay_checkpoint(load_checkpoint(checkpoint_path(run_dir))), overrides,
                                      "selfplay") if overrides else (None, {}))
    steps = getattr(a, "steps", None)
    record = RecordResume(run_dir)
    runner = SelfPlayRunner.from_checkpoint(run_dir, progress=progress(a), recipe=recipe, env_id=getattr(a, "env", None),
                                            callbacks=[record] if changes or steps is not None else [])
    if steps is not None and steps < runner.global_step:
        raise ValueError(f"--steps {steps} is below the {runner.global_step} steps already done")
    if steps is not None and steps != runner.total_steps:
        changes["steps"] = {"from": runner.total_steps, "to": steps}
    announce_changes(record, runner, changes, say=runner.parallel.is_main)
    res = _interruptible(lambda: finish_selfplay(runner, getattr(a, "eval_episodes", None), steps=steps))
    if isinstance(res, int):
        return res
    if reports(res):
        print_selfplay(res, "resumed self-play finished")
    return 0


def _interruptible(fn):  # noqa: ANN001, ANN202
    """``fn()``; on Ctrl-C / SIGTERM / SIGHUP print how to continue and return the exit status instead."""
    import sys

    try:
        return fn()
    except KeyboardInterrupt as e:
        what = str(e) or "interrupted"
        run = getattr(e, "run_dir", None)
        restart = getattr(e, "restart", None)
        if run is not None:
            print(f"\n{what}: the last completed iteration was saved; continue with `reciperl selfplay --resume {run}`",
                  file=sys.stderr)
        elif restart is not None:
            print(f"\n{what} during the warm start's imitation, before self-play began: there is no self-play checkpoint "
                  f"to resume; run the same command again (the imitation restarts; {restart} can be deleted)", file=sys.stderr)
        else:
            print(f"\n{what}", file=sys.stderr)
        signum = getattr(e, "signum", None)
        return 128 + signum if signum else 130


def _rate(ev: dict, key: str) -> str:
    v = ev.get(key)
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.0f}%"


def partial_chunk_steps(steps: int, chunk: int) -> int:
    """The env steps of a trailing partial chunk: a budget that is not a multiple of the chunk ends
    with one (``multiagent.chunk_steps`` is rounded up to whole iterations first: ``chunk``)."""
    return steps % chunk if chunk > 0 else 0


def print_selfplay(res, what: str) -> None:  # noqa: ANN001 - a SelfPlayResult
    r = res.runner
    pooled = sum(1 for c in r.chunks if c.get("pooled_side"))
    rows = [
        ("run", str(res.run_dir) if res.run_dir else "-"),
        ("recipe", r.recipe.name),
        ("env", r.env_id),
        ("steps", f"{res.steps:,}"),
        ("wall time", f"{res.wall_time:.1f} s"),
        ("SPS", f"{res.sps:,.0f}"),
        ("chunks", f"{len(r.chunks)} ({pooled} against a frozen opponent)"),
    ]
    tail = partial_chunk_steps(res.steps, r.chunk_iters * r.batch_size)
    if tail:
        rows.append(("last chunk", f"partial: {tail:,} steps after the last whole chunk trained both sides "
                                   "(in each side's last.pt) but joined no population"))
    for s in r.sides:
        ev = res.eval.get(s)
        if ev:
            line = (f"win {_rate(ev, 'win_rate')}, draw {_rate(ev, 'draw_rate')}, "
                    f"return {ev['mean_return']:.1f} ({int(ev['episodes'])} det. episodes)")
            rows.append((f"{s} vs scripted", line))
        if res.run_dir:
            rows.append((f"{s} population", f"{len(r.populations[s])} members in {r.populations[s].directory}"))
    print(summary(what, rows))


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``selfplay`` on ``sub``."""
    p = sub.add_parser("selfplay", help="train both sides of a multi-agent env (ippo, mappo, s-ippo); --resume RUN continues one")
    p.add_argument("recipe", nargs="?", default=None, help="self-play preset (ippo, mappo, s-ippo) or a YAML file; omit with --resume")
    p.add_argument("--env", default=None, help=f"multi-agent env id (default {COMBAT_ID}; with --resume: continue on "
                   "this env, whose spaces must be the run's)")
    p.add_argument("--resume", default=None, metavar="RUN", help="continue this self-play run (name under --runs-dir or a path) instead")
    p.add_argument("--steps", type=int, default=None, help="env steps (default: the recipe's train.total_steps; with --resume a new total)")
    p.add_argument("--seed", type=int, default=None, help="seed of a new run (default 0)")
    p.add_argument("--name", default=None, help="run name under --runs-dir (a suffix is added if taken)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a recipe key, e.g. multiagent.pool_prob=0.2 "
                   "(with --resume: a key that may change mid-run, see reciperl resume --help)")
    p.add_argument("--eval-episodes", type=int, default=None,
                   help="final episodes of each side against the scripted opponent (default: multiagent.eval_episodes)")
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_selfplay)
