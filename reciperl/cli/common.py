"""Helpers shared by the command modules: the result table and the progress switch.

Only the standard library here: this module is imported by every command at start-up.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

SUMMARY_KEYS = ("steps", "wall time", "SPS", "eval return")


def summary(title: str, rows: list[tuple[str, str]]) -> str:
    """``title`` over a two-column box table of ``rows`` (keys left-aligned, values right-aligned)."""
    w = max(len(k) for k, _ in rows)
    v = max(len(x) for _, x in rows)
    line = "+" + "-" * (w + 2) + "+" + "-" * (v + 2) + "+"
    out = [title, line] + [f"| {k:<{w}} | {x:>{v}} |" for k, x in rows] + [line]
    return "\n".join(out)


def print_result(res: Any, what: str, asked: int | None = None) -> None:
    """Print the summary table of a finished training (``train``, ``resume``).

    ``asked``: the step budget; a run trains whole rollouts, so a budget that is not a multiple of
    one is rounded up, and the table says so next to the steps trained.
    """
    ev = res.eval
    steps = f"{res.steps:,}"
    if asked is not None and res.steps > asked:
        steps += f" ({asked:,} asked: rounded up to whole rollouts)"
    rows = [
        ("run", str(res.run_dir) if res.run_dir else "-"),
        ("recipe", res.trainer.recipe.name),
        ("env", res.trainer.env_id),
        ("steps", steps),
        ("wall time", f"{res.wall_time:.1f} s"),
        ("SPS", f"{res.sps:,.0f}"),
        ("eval return", f"{ev['mean_return']:.1f} ± {ev['std_return']:.1f} ({ev['episodes']} det. episodes)"),
    ]
    if res.run_dir:
        rows.append(("curve", str(Path(res.run_dir) / "curve.png")))
    print(summary(what, rows))


def progress(a: argparse.Namespace) -> bool:
    """Progress: a live bar on a terminal, one line every few seconds in logs and CI (``--no-progress``: none)."""
    return not a.no_progress


def require_at_least(option: str, value: int | float | None, minimum: int | float, fix: str = "") -> None:
    """Refuse ``--option`` below ``minimum`` before the command does any work (``None``: the default, passes).

    argparse checks types, not ranges; a ``--threads 0`` or ``--episodes 0`` reaching torch or an
    evaluation loop ends in a traceback or a NaN that gets cached, so the commands check first.
    """
    if value is not None and value < minimum:
        raise ValueError(f"{option} must be >= {minimum} (got {value}){'; ' + fix if fix else ''}")


def reports(res: Any) -> bool:
    """Whether this process prints a run's summary: always, except a data-parallel rank other than 0
    (which has no run directory of its own)."""
    from reciperl.learn import distributed

    return res.run_dir is not None or not distributed.launched() or distributed.context().is_main
