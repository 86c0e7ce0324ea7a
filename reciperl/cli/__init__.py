"""``reciperl`` command line: train | eval | resume | play | export | imitate | collect | selfplay | tournament | ratings | infoplane | recipe | sweep | random-score | tune.

Every anticipated failure (bad recipe keys or values, missing runs, corrupt checkpoints, unknown
environments, divergence) is reported as one ``error: ...`` line naming the fix, exit status 2.

One module per command group, each with ``add_parser(sub)`` registering its subcommands and the
``cmd_*`` functions they run: :mod:`~reciperl.cli.train` (train, resume, eval, play, export),
:mod:`~reciperl.cli.imitate` (imitate, collect), :mod:`~reciperl.cli.selfplay`, :mod:`~reciperl.cli.tournament` (tournament, ratings),
:mod:`~reciperl.cli.infoplane`, :mod:`~reciperl.cli.recipe`, :mod:`~reciperl.cli.sweep` (sweep, random-score), :mod:`~reciperl.cli.tune`;
:mod:`~reciperl.cli.common` holds what they share. Only the standard library is imported at start-up:
each command imports the heavy modules it needs when it runs.
"""

from __future__ import annotations

import argparse
import os
import sys

from reciperl.cli import imitate as _imitate
from reciperl.cli import infoplane as _infoplane
from reciperl.cli import recipe as _recipe
from reciperl.cli import selfplay as _selfplay
from reciperl.cli import tournament as _tournament
from reciperl.cli import sweep as _sweep
from reciperl.cli import train as _train
from reciperl.cli import tune as _tune
from reciperl.cli.common import SUMMARY_KEYS, print_result, progress, summary
from reciperl.cli.imitate import cmd_collect, cmd_imitate
from reciperl.cli.infoplane import cmd_infoplane
from reciperl.cli.recipe import cmd_recipe
from reciperl.cli.selfplay import cmd_selfplay
from reciperl.cli.tournament import cmd_ratings, cmd_tournament
from reciperl.cli.sweep import cmd_analyze, cmd_random_score, cmd_sweep
from reciperl.cli.train import cmd_eval, cmd_export, cmd_play, cmd_resume, cmd_train
from reciperl.cli.tune import cmd_tune

# the names these helpers had when the command line was one module
_summary, _print_result, _progress = summary, print_result, progress

__all__ = ["main", "build_parser", "SUMMARY_KEYS", "cmd_train", "cmd_resume", "cmd_eval", "cmd_play", "cmd_export",
           "cmd_imitate", "cmd_collect", "cmd_selfplay", "cmd_tournament", "cmd_ratings", "cmd_infoplane", "cmd_recipe", "cmd_sweep", "cmd_analyze", "cmd_random_score", "cmd_tune"]

# the order of the subcommands in ``reciperl --help``
_GROUPS = (_train, _imitate, _selfplay, _tournament, _infoplane, _recipe, _sweep, _tune)


def build_parser() -> argparse.ArgumentParser:
    from reciperl import __version__

    p = argparse.ArgumentParser(prog="reciperl", description="On-policy policy-gradient RL as recipes of ingredients.")
    p.add_argument("--version", action="version", version=f"reciperl {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for group in _GROUPS:
        group.add_parser(sub)
    return p


def _user_errors() -> tuple[type[BaseException], ...]:
    """The anticipated failures, printed as one ``error:`` line (imported once one happened: their
    modules import torch, which ``--help`` and ``recipe list`` never need)."""
    from reciperl.envs.gym_adapter import EnvError
    from reciperl.imitation.dataset import DatasetError  # noqa: F401  (a ValueError: caught below)
    from reciperl.io.checkpoint import CheckpointError
    from reciperl.io.export import ExportError
    from reciperl.learn.updater import DivergenceError
    from reciperl.recipe.overrides import RecipeError

    return (RecipeError, CheckpointError, EnvError, DivergenceError, ExportError, FileNotFoundError, ValueError)


def out_of_memory_line(e: BaseException) -> str:
    """One line for a device out of memory: torch's first line, the batch that did not fit and how to shrink it."""
    first = (str(e).strip().splitlines() or ["out of memory"])[0]
    batch = getattr(e, "batch", None)
    run = getattr(e, "run_dir", None)
    if batch is None:
        fix = "lower rollout.num_envs or rollout.steps_per_env, or raise update.minibatches"
    else:
        n, t, m = batch
        fix = (f"the batch was rollout.num_envs x rollout.steps_per_env = {n} x {t} = {n * t:,} samples in update.minibatches={m} "
               f"minibatch(es) of {n * t // max(m, 1):,}; shrink it, e.g. --set update.minibatches={2 * m} or --set rollout.num_envs={max(1, n // 2)}")
    saved = f"; the last completed iteration is in {run}/checkpoints/last.pt" if run is not None else ""
    return f"the device ran out of memory ({first}); {fix}{saved}"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        # torchrun sets WORLD_SIZE; read here without importing torch (``--help`` and ``recipe list`` stay light)
        if int(os.environ.get("WORLD_SIZE", "1") or 1) > 1 and getattr(args.func, "__name__", "") not in ("cmd_train", "cmd_resume", "cmd_selfplay"):
            from reciperl.learn import distributed

            raise distributed.DistributedError("only reciperl train, selfplay and resume run data-parallel under torchrun; "
                                               "run this command in one process (without torchrun)")
        return args.func(args)
    except Exception as e:  # noqa: BLE001 - sorted below, anything unanticipated is raised again
        if isinstance(e, (FileNotFoundError, ValueError)) or isinstance(e, _user_errors()):
            print(f"error: {' '.join(str(e).split())}", file=sys.stderr)  # one line, whatever the message's own layout
            return 2
        if isinstance(e, BrokenPipeError):  # output piped into `head` and closed
            return 0
        if isinstance(e, OSError):  # disk full, read-only file system, a path under a file, ...
            from reciperl.io.checkpoint import os_error_hint

            where = f" {e.filename}" if getattr(e, "filename", None) else ""
            print(f"error: cannot write{where}: {e.strerror or e} ({os_error_hint(e)})", file=sys.stderr)
            return 2
        if type(e).__name__ == "OutOfMemoryError":  # torch.OutOfMemoryError (CUDA and other devices); torch is imported by now
            print(f"error: {out_of_memory_line(e)}", file=sys.stderr)
            return 2
        if isinstance(e, ImportError):
            print(f"error: a dependency is missing ({e}); install the matching extra, e.g. pip install -e '.[export]'", file=sys.stderr)
            return 2
        raise
    except KeyboardInterrupt as e:
        from reciperl.learn.runner import TrainingInterrupted

        what = str(e) if isinstance(e, TrainingInterrupted) else "interrupted"
        run = getattr(e, "run_dir", None)
        if run is not None:
            print(f"\n{what}: the last completed iteration was saved; continue with `reciperl resume {run}`", file=sys.stderr)
        else:
            print(f"\n{what}", file=sys.stderr)
        signum = getattr(e, "signum", None)
        return 128 + signum if signum else 130
    finally:
        if "reciperl.learn.distributed" in sys.modules:  # a torchrun rank leaves its process group (nothing in one process)
            sys.modules["reciperl.learn.distributed"].shutdown()
