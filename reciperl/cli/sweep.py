"""``reciperl sweep plan | run | status | resume | analyze`` and ``reciperl random-score``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def cmd_sweep(a: argparse.Namespace) -> int:
    from reciperl.experiments import sweep

    if a.action == "plan":
        spec, runs = sweep.plan(a.file, a.scale)
        print(sweep.format_plan(spec, runs))
        return 0
    if a.action == "status":
        print(sweep.format_status(sweep.status(a.file, root=a.sweeps_dir), show_all=a.all))
        return 0
    try:
        if a.action == "run":
            res = sweep.run(a.file, backend=a.backend, workers=a.workers, scale=a.scale, address=a.address,
                            root=a.sweeps_dir, max_retries=a.max_retries)
        else:
            res = sweep.resume(a.file, backend=a.backend, workers=a.workers, address=a.address, root=a.sweeps_dir,
                               max_retries=a.max_retries)
    except KeyboardInterrupt as e:
        print(f"\ninterrupted: finished runs are recorded and running ones checkpointed; continue with "
              f"`reciperl sweep resume {a.file}`", file=sys.stderr)
        signum = getattr(e, "signum", None)
        return 128 + signum if signum else 130
    return 0 if res["done"] == res["total"] else 1


def cmd_analyze(a: argparse.Namespace) -> int:
    from reciperl.cli.common import require_at_least
    from reciperl.experiments.report import analyze

    require_at_least("--random-episodes", a.random_episodes, 1, "J_random is a mean over at least one episode (default 100)")
    res = analyze(a.file, a.exp, out=a.out, root=a.sweeps_dir, row=a.row, col=a.col, cell=a.cell, group=a.group,
                  match=a.match, random_episodes=a.random_episodes)
    if "table" in res:
        print(res.pop("table"))
    for k, v in res.items():
        print(f"{k}: {v}")
    return 0


def cmd_random_score(a: argparse.Namespace) -> int:
    from reciperl.cli.common import require_at_least
    from reciperl.experiments.analysis import cached_random_score

    # before the cache is read: a score of no episodes is NaN, and it would be cached under its key
    require_at_least("--episodes", a.episodes, 1, "J_random is a mean over at least one episode (default 100)")
    print(json.dumps(cached_random_score(a.env, Path(a.cache), a.episodes, a.seed)))
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``sweep`` (with its ``plan``/``run``/``status``/``resume``/``analyze`` actions) and ``random-score``."""
    sw = sub.add_parser("sweep", help="plan | run | status | resume a sweep file (grids, seeds, random toggles)")
    swsub = sw.add_subparsers(dest="action", required=True)
    for action, text in (("plan", "print the expanded runs and their count; runs nothing"),
                         ("run", "execute every run that is not done (results in sweeps/<name>/results.sqlite)"),
                         ("status", "progress and scores of a sweep"),
                         ("resume", "continue after a crash: skip done runs, resume interrupted ones, retry failed ones")):
        q = swsub.add_parser(action, help=text)
        q.add_argument("file", help="sweep YAML file")
        if action in ("plan", "run"):
            q.add_argument("--scale", type=float, default=1.0, help="in (0, 1]: multiply steps and runs per cell (single-machine versions)")
        if action in ("run", "resume"):
            q.add_argument("--backend", choices=("local", "ray"), default="local")
            q.add_argument("--workers", type=int, default=None, help="parallel runs (default: CPU cores)")
            q.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
            q.add_argument("--max-retries", type=int, default=2, help="retries of a run whose worker died")
        if action == "status":
            q.add_argument("--all", action="store_true", help="list every run")
        q.add_argument("--sweeps-dir", default="sweeps", help="where sweeps/<name>/ lives")
        q.set_defaults(func=cmd_sweep)
    q = swsub.add_parser("analyze", help="the tables and figures of 'The Successful Ingredients of Policy Gradient Algorithms' from a sweep's results (Exp. a, b, c, curves)")
    q.add_argument("file", help="sweep YAML file")
    q.add_argument("--exp", choices=("a", "b", "c", "curves"), required=True)
    q.add_argument("--row", default=None, help="Exp. B row key, e.g. trust_region.kind; join keys with + (objective.kind+trust_region.kind)")
    q.add_argument("--col", default=None, help="Exp. B column key, e.g. advantage.kind")
    q.add_argument("--cell", nargs="*", default=[], help="Exp. B grid keys forming a cell, e.g. lr.lr update.epochs")
    q.add_argument("--group", default=None, help="Exp. C / curves grouping key, e.g. optimizer.kind")
    q.add_argument("--match", nargs="*", default=[], help="Exp. C: keys a rank comparison holds fixed (grid keys)")
    q.add_argument("--random-episodes", type=int, default=100, help="episodes for J_random (Exp. A)")
    q.add_argument("--out", default=None, help="output folder (default sweeps/<name>/analysis)")
    q.add_argument("--sweeps-dir", default="sweeps")
    q.set_defaults(func=cmd_analyze)

    rs = sub.add_parser("random-score", help="J_random: mean return of a uniform random policy (cached)")
    rs.add_argument("env")
    rs.add_argument("--episodes", type=int, default=100)
    rs.add_argument("--seed", type=int, default=0)
    rs.add_argument("--cache", default="sweeps/random_scores.json")
    rs.set_defaults(func=cmd_random_score)
