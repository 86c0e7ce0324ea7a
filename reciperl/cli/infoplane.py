"""``reciperl infoplane``: the Information Plane protocol of "Analysis of the Information Plane for Deep
Reinforcement Learning Using Proximal Policy Optimization" as one command (see
:mod:`reciperl.analysis.infoplane`)."""

from __future__ import annotations

import argparse

from reciperl.cli.common import progress, require_at_least, summary


def cmd_infoplane(a: argparse.Namespace) -> int:
    from reciperl.analysis.infoplane import run_infoplane

    # before the run directory is made: these reach the recorder and the test stage only after it exists
    require_at_least("--seed", a.seed, 0, "Gymnasium seeds are non-negative")
    require_at_least("--k", a.k, 1, "KSG needs at least one neighbour (default 3)")
    require_at_least("--test-every", a.test_every, 1, "1 runs the test stage after every update")
    require_at_least("--probe", a.probe, 0, "0 means no probe set")
    res = run_infoplane(steps=a.steps, seed=a.seed, recipe=a.recipe, env=a.env, runs_dir=a.runs_dir, name=a.name,
                        overrides=a.set, test_stage=not a.no_test_stage, test_every=a.test_every, probe=a.probe, estimator=a.estimator,
                        zscore=a.zscore, compare=a.compare, critic=a.critic, k=a.k, reference=None if a.reference == "none" else a.reference,
                        figures=not a.no_figures, twin=a.twin, progress=progress(a))
    print_infoplane(res, a.env, "information plane run finished")
    return 0


def print_infoplane(res, env: str, what: str) -> None:  # noqa: ANN001 - an InfoPlaneResult
    """The summary table of a finished (or resumed) Information Plane run."""
    rec, ts = res.recorder, res.test_stage
    rows = [("run", str(res.run_dir) if res.run_dir else "-"),
            ("trained on", res.train_env + (" (the batched twin of CartPole-v1)" if res.train_env != env else "")),
            ("steps", f"{res.steps:,}"),
            ("wall time", f"{res.wall_time:.1f} s")]
    if rec is not None:
        m = rec.meta()
        rows += [("epochs (rows)", f"{len(rec.rows):,}"),
                 ("optimiser steps measured", f"{m['optimizer_steps_measured']:,}"),
                 ("recorder", f"{m['recorder_seconds']:.1f} s ({m['ms_per_step']:.2f} ms/step, probe {m['probe_seconds']:.1f} s)"),
                 ("estimator", f"{m['estimator_name']}: {m['estimator_description']}")]
        rows += [("compared", f"{c['name']} (columns {c['column_prefix']}*)") for c in m["compare"]]
    if ts is not None and ts.summaries:
        last = ts.summaries[-1]
        rows += [("test stage", f"{len(ts.summaries)} stages x {ts.stage.episodes} episodes, {ts.seconds:.1f} s"),
                 ("final test return", f"{float(last['returns'].mean()):.1f}")]
    if res.figures:
        rows.append(("figures", str(res.figures[0].parent)))
    print(summary(what, rows))


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``infoplane`` on ``sub``."""
    p = sub.add_parser("infoplane", help="train with the Information Plane recorder and the Fibonacci-seed test stage")
    p.add_argument("--recipe", default="infoplane-ppo", help="preset name or YAML file (default: infoplane-ppo, the paper's Table II)")
    p.add_argument("--env", default="CartPole-v1", help="Gymnasium id (default CartPole-v1, as in the paper)")
    p.add_argument("--steps", type=int, default=100_000, help="environment steps (default 100000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--name", default=None, help="run name under --runs-dir")
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a recipe key")
    p.add_argument("--estimator", choices=("ksg", "mixed", "binning"), default="ksg",
                   help="ksg: KSG on every pair, as the paper's NPEET (default); mixed: KSG, and Ross's estimator for "
                        "the discrete label; binning: Shwartz-Ziv & Tishby")
    z = p.add_mutually_exclusive_group()
    z.add_argument("--zscore", action="store_true", help="z-score every dimension before KSG (default: raw values, as NPEET)")
    z.add_argument("--no-zscore", dest="zscore", action="store_false", help="raw values (the default; kept for old scripts)")
    p.add_argument("--compare", action="append", default=[], choices=("ksg", "ksg-z", "mixed", "mixed-z", "binning"),
                   metavar="EST", help="also measure this estimator setting on the same minibatches (repeatable): "
                                       "ksg, ksg-z, mixed, mixed-z (-z: z-scored), binning; columns <EST>_mi_*")
    p.add_argument("--probe", type=int, default=512, help="probe-set size in test-stage states, measured once per update (0: none)")
    p.add_argument("--no-test-stage", action="store_true", help="skip the 100-episode test stage before each collection")
    p.add_argument("--test-every", type=int, default=1, metavar="N",
                   help="run the test stage before every N-th collection only (default 1: every one, as in the paper)")
    p.add_argument("--k", type=int, default=3, help="KSG neighbours")
    p.add_argument("--critic", action="store_true", help="also measure the critic's layers")
    p.add_argument("--reference", default="auto", help="labels Y: auto (LQR on CartPole), an expert name, or none")
    p.add_argument("--twin", action="store_true", help="train CartPole-v1 on its batched twin reciperl/CartPole-v1 (slower with "
                   "one env; the test stage always runs on the twin)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_infoplane)


__all__ = ["add_parser", "cmd_infoplane", "print_infoplane"]
