"""``reciperl tune``: Optuna hyperparameter search over a space file."""

from __future__ import annotations

import argparse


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


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tune`` on ``sub``."""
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
