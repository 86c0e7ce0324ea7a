"""``reciperl`` command line: train | eval | resume | play | export | recipe.

Every anticipated failure (bad recipe keys or values, missing runs, corrupt checkpoints, unknown
environments, divergence) is reported as one ``error: ...`` line naming the fix, exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

SUMMARY_KEYS = ("steps", "wall time", "SPS", "eval return")


def _summary(title: str, rows: list[tuple[str, str]]) -> str:
    w = max(len(k) for k, _ in rows)
    v = max(len(x) for _, x in rows)
    line = "+" + "-" * (w + 2) + "+" + "-" * (v + 2) + "+"
    out = [title, line] + [f"| {k:<{w}} | {x:>{v}} |" for k, x in rows] + [line]
    return "\n".join(out)


def _print_result(res: Any, what: str) -> None:
    ev = res.eval
    rows = [
        ("run", str(res.run_dir) if res.run_dir else "-"),
        ("recipe", res.trainer.recipe.name),
        ("env", res.trainer.env_id),
        ("steps", f"{res.steps:,}"),
        ("wall time", f"{res.wall_time:.1f} s"),
        ("SPS", f"{res.sps:,.0f}"),
        ("eval return", f"{ev['mean_return']:.1f} ± {ev['std_return']:.1f} ({ev['episodes']} det. episodes)"),
    ]
    if res.run_dir:
        rows.append(("curve", str(Path(res.run_dir) / "curve.png")))
    print(_summary(what, rows))


def _progress(a: argparse.Namespace) -> bool:
    """Progress: a live bar on a terminal, one line every few seconds in logs and CI (``--no-progress``: none)."""
    return not a.no_progress


def cmd_train(a: argparse.Namespace) -> int:
    from reciperl.api import train

    res = train(a.recipe, env=a.env, steps=a.steps, seed=a.seed, name=a.name, overrides=a.set,
                runs_dir=a.runs_dir, progress=_progress(a), eval_episodes=a.eval_episodes)
    _print_result(res, "training finished")
    return 0


def cmd_resume(a: argparse.Namespace) -> int:
    from reciperl.api import finish
    from reciperl.io.rundir import checkpoint_path, resolve_run
    from reciperl.learn.runner import Trainer

    run_dir = resolve_run(a.run, a.runs_dir)
    trainer = Trainer.from_checkpoint(checkpoint_path(run_dir), run_dir=run_dir, progress=_progress(a))
    if a.steps is not None and a.steps < trainer.global_step:
        raise ValueError(f"--steps {a.steps} is below the {trainer.global_step} steps already done")
    res = finish(trainer, a.eval_episodes, steps=a.steps)
    _print_result(res, "resumed run finished")
    return 0


def cmd_eval(a: argparse.Namespace) -> int:
    from reciperl.api import evaluate

    ev = evaluate(a.run, episodes=a.episodes, seed=a.seed, env=a.env, runs_dir=a.runs_dir)
    print(json.dumps({k: v for k, v in ev.items() if k != "returns"}, indent=2))
    return 0


def cmd_play(a: argparse.Namespace) -> int:
    from reciperl.evaluate.play import play_run
    from reciperl.io.rundir import resolve_run

    out = play_run(resolve_run(a.run, a.runs_dir), a.gif, episodes=a.episodes, seed=a.seed, env=a.env)
    print(f"wrote {out['path']} ({out['frames']} frames, returns {out['returns']})")
    return 0


def cmd_export(a: argparse.Namespace) -> int:
    from reciperl.io.export import export_run
    from reciperl.io.rundir import resolve_run

    if not (a.onnx or a.torchscript):
        raise ValueError("choose --onnx and/or --torchscript")
    for rep in export_run(resolve_run(a.run, a.runs_dir), onnx=a.onnx, torchscript=a.torchscript, out_dir=a.out):
        print(json.dumps(rep))
    return 0


def cmd_recipe(a: argparse.Namespace) -> int:
    from reciperl.recipe import diff, load_recipe, preset, preset_names, to_yaml
    from reciperl.recipe.config import leaves

    if a.action == "list":
        for n in preset_names():
            print(f"{n:<24} {preset(n).description}")
    elif a.action == "show":
        if not a.names:
            raise ValueError("usage: reciperl recipe show NAME [--set k=v ...] [--yaml]")
        r = load_recipe(a.names[0], a.set)
        if a.yaml:
            print(to_yaml(r), end="")
        else:
            print(f"{r.name}: {r.description}")
            for k, (v, f) in leaves(r).items():
                if k in ("name", "description"):
                    continue
                choices = f.metadata.get("choices")
                extra = f"  [{'|'.join(choices)}]" if choices else ""
                vs = ",".join(map(str, v)) if isinstance(v, tuple) else str(v)
                print(f"  {k:<30} {vs:<14} {f.metadata.get('doc', '')}{extra}")
    elif a.action == "diff":
        if len(a.names) != 2:
            raise ValueError("usage: reciperl recipe diff A B")
        ra, rb = load_recipe(a.names[0]), load_recipe(a.names[1])
        d = diff(ra, rb)
        if not d:
            print(f"{a.names[0]} and {a.names[1]} are identical")
        w = max([len(k) for k, _, _ in d] + [3])
        for k, va, vb in d:
            print(f"  {k:<{w}}  {va!s:>16}  ->  {vb!s}")
    return 0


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
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished runs are recorded and running ones checkpointed; continue with "
              f"`reciperl sweep resume {a.file}`", file=sys.stderr)
        return 130
    return 0 if res["done"] == res["total"] else 1


def cmd_analyze(a: argparse.Namespace) -> int:
    from reciperl.experiments.report import analyze

    res = analyze(a.file, a.exp, out=a.out, root=a.sweeps_dir, row=a.row, col=a.col, cell=a.cell, group=a.group,
                  match=a.match, random_episodes=a.random_episodes)
    if "table" in res:
        print(res.pop("table"))
    for k, v in res.items():
        print(f"{k}: {v}")
    return 0


def cmd_random_score(a: argparse.Namespace) -> int:
    from reciperl.experiments.analysis import cached_random_score

    print(json.dumps(cached_random_score(a.env, Path(a.cache), a.episodes, a.seed)))
    return 0


def cmd_tune(a: argparse.Namespace) -> int:
    from reciperl.experiments.tune import tune

    res = tune(a.recipe, a.env, a.space, a.trials, storage_path=a.storage, study_name=a.study, out=a.out,
               steps=a.steps, overrides=a.set, tunes_dir=a.tunes_dir, workers=a.workers, backend=a.backend,
               address=a.address)
    print(f"study {res['study'].study_name}: {res['n_trials']} trials in {res['storage']}")
    print(f"trials: {res['trials_csv']}")
    if res["best_recipe"] is None:
        print("no trial completed (all pruned or failed); see the trials table")
        return 1
    print(f"best value: {res['best_value']:.4f} (trial {res['best_trial']})")
    for k, v in res["best_params"].items():
        print(f"  {k} = {v}")
    print(f"best recipe: {res['best_recipe']}  (train it: reciperl train {res['best_recipe']} --env {a.env})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="reciperl", description="On-policy policy-gradient RL as recipes of ingredients.")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a recipe on an environment")
    t.add_argument("recipe", help="preset name (reciperl recipe list) or a YAML file")
    t.add_argument("--env", required=True, help="Gymnasium id, e.g. CartPole-v1, Hopper-v5")
    t.add_argument("--steps", type=int, default=None, help="environment steps (default: the recipe's train.total_steps)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--name", default=None, help="run name under --runs-dir (a suffix is added if taken)")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a recipe key, e.g. advantage.lam=0.9")
    t.add_argument("--eval-episodes", type=int, default=None)
    t.add_argument("--runs-dir", default="runs")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=cmd_train)

    r = sub.add_parser("resume", help="continue a run from its last checkpoint")
    r.add_argument("run")
    r.add_argument("--steps", type=int, default=None, help="new total step budget (extends the schedules' horizon)")
    r.add_argument("--eval-episodes", type=int, default=None)
    r.add_argument("--runs-dir", default="runs")
    r.add_argument("--no-progress", action="store_true")
    r.set_defaults(func=cmd_resume)

    e = sub.add_parser("eval", help="deterministic evaluation of a run; writes eval.json")
    e.add_argument("run")
    e.add_argument("--episodes", type=int, default=10)
    e.add_argument("--seed", type=int, default=None)
    e.add_argument("--runs-dir", default="runs")
    e.add_argument("--env", default=None, help="env id to evaluate on instead of the run's (e.g. module:EnvId-v0)")
    e.set_defaults(func=cmd_eval)

    pl = sub.add_parser("play", help="record the deterministic policy as a GIF")
    pl.add_argument("run")
    pl.add_argument("--gif", required=True)
    pl.add_argument("--episodes", type=int, default=1)
    pl.add_argument("--seed", type=int, default=0)
    pl.add_argument("--runs-dir", default="runs")
    pl.add_argument("--env", default=None, help="env id to play on instead of the run's (e.g. module:EnvId-v0)")
    pl.set_defaults(func=cmd_play)

    x = sub.add_parser("export", help="export the deterministic policy (normaliser inside) with a parity check")
    x.add_argument("run")
    x.add_argument("--onnx", action="store_true")
    x.add_argument("--torchscript", action="store_true")
    x.add_argument("--out", default=None, help="output directory (default: the run directory)")
    x.add_argument("--runs-dir", default="runs")
    x.set_defaults(func=cmd_export)

    rc = sub.add_parser("recipe", help="list | show NAME | diff A B")
    rc.add_argument("action", choices=("list", "show", "diff"))
    rc.add_argument("names", nargs="*")
    rc.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    rc.add_argument("--yaml", action="store_true", help="show as YAML")
    rc.set_defaults(func=cmd_recipe)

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

    tu = sub.add_parser("tune", help="Optuna hyperparameter search over a space file (resumable SQLite study)")
    tu.add_argument("recipe", help="preset name or a YAML file")
    tu.add_argument("--env", required=True, help="Gymnasium id, e.g. CartPole-v1")
    tu.add_argument("--space", required=True, help="search-space YAML (params: {key: {type, low, high, log}}, ...)")
    tu.add_argument("--trials", type=int, required=True, help="trials to run now (added to those already in the study)")
    tu.add_argument("--storage", default=None, help="SQLite file (default tunes/<study>.sqlite)")
    tu.add_argument("--study", default=None, help="study name (default <recipe>-<env>-<space file>)")
    tu.add_argument("--out", default=None, help="where best_recipe.yaml and trials.csv go (default tunes/<study>/)")
    tu.add_argument("--steps", type=int, default=None, help="env steps per trial (default: the space file's steps, else the recipe's)")
    tu.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="fixed recipe override for every trial")
    tu.add_argument("--tunes-dir", default="tunes")
    tu.add_argument("--workers", type=int, default=1, help="trials in parallel worker processes / Ray tasks on the same storage")
    tu.add_argument("--backend", choices=("local", "ray"), default="local")
    tu.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    tu.set_defaults(func=cmd_tune)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from reciperl.envs.gym_adapter import EnvError
    from reciperl.io.checkpoint import CheckpointError
    from reciperl.learn.updater import DivergenceError
    from reciperl.recipe.overrides import RecipeError

    try:
        return args.func(args)
    except (RecipeError, CheckpointError, EnvError, DivergenceError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # disk full, read-only file system, a path under a file, ...
        from reciperl.io.checkpoint import os_error_hint

        where = f" {e.filename}" if getattr(e, "filename", None) else ""
        print(f"error: cannot write{where}: {e.strerror or e} ({os_error_hint(e)})", file=sys.stderr)
        return 2
    except ImportError as e:
        print(f"error: a dependency is missing ({e}); install the matching extra, e.g. pip install -e '.[export]'", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and closed
        return 0
    except KeyboardInterrupt as e:
        from reciperl.learn.runner import TrainingInterrupted

        what = str(e) if isinstance(e, TrainingInterrupted) else "interrupted"
        print(f"\n{what}: the last completed iteration was saved; continue with `reciperl resume RUN`", file=sys.stderr)
        return 128 + e.signum if isinstance(e, TrainingInterrupted) else 130


if __name__ == "__main__":
    sys.exit(main())
