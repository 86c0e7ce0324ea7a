"""Behaviour cloning against DAgger over expert-label budgets (and the imitation loop's speed).

For each budget B and seed: BC fits the expert's first B labelled states (its own episodes, one env),
DAgger (preset ``dagger``: the expert's round, then the learner acts, beta_1 = 1 then 0) runs rounds
until B labels are spent, and the variant ``dagger+imitation.expert_round=false`` lets the learner act
from round 0 (its first episodes are short, so small budgets buy several rounds); both are evaluated deterministically on fresh episodes of the evaluation
env (seeds distinct from training and validation). Prints a markdown table, writes
``benchmarks/out/imitation_budgets.json`` and the figure.

    python benchmarks/imitation_budgets.py                                   # CartPole-v1, the LQR expert
    python benchmarks/imitation_budgets.py --env Pendulum-v1 --expert runs/ppo-pendulum --budgets 500 1000 5000 20000
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the benchmarks folder holds a profile.py: keep it from shadowing the standard library's
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "benchmarks"]
sys.path.insert(0, str(ROOT))


def run_one(method: str, env: str, eval_env: str, expert_spec: str, budget: int, seed: int, eval_episodes: int,
            overrides: list[str], episode_len: int) -> dict:
    from reciperl.evaluate.evaluation import evaluate_policy
    from reciperl.experts import make_expert
    from reciperl.imitation.run import ImitationRun
    from reciperl.learn.runner import env_factory
    from reciperl.recipe import load_recipe

    preset, *extra = method.split("+")  # e.g. dagger+imitation.expert_round=false
    over = ["rollout.num_envs=1", f"imitation.label_budget={budget}", *overrides, *extra]
    if preset == "bc":
        over.append(f"imitation.episodes_per_round={max(1, math.ceil(budget / episode_len))}")
    else:
        over.append("imitation.rounds=200")
    r = load_recipe(preset, over)
    t0 = time.perf_counter()
    run = ImitationRun(r, env, make_expert(expert_spec), seed=seed)
    out = run.learn()
    wall = time.perf_counter() - t0
    venv = env_factory(eval_env)(min(eval_episodes, 8))
    ev = evaluate_policy(run.model, venv, eval_episodes, seed + 2_000_003)
    venv.close()
    fit_s = sum(h["time/fit_s"] for h in run.history)
    collect_s = sum(h["time/collect_s"] for h in run.history)
    return {"method": method, "budget": budget, "seed": seed, "labels": out["labels"], "rounds": out["rounds"],
            "best_round": out["best_round"], "return": ev["mean_return"], "std": ev["std_return"], "wall_s": wall,
            "fit_s": fit_s, "collect_s": collect_s,
            "fit_samples_per_s": statistics.mean(h["fit/samples_per_s"] for h in run.history)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="reciperl/CartPole-v1", help="training env (the batched twin is CartPole-v1's dynamics, faster)")
    p.add_argument("--eval-env", default="CartPole-v1", help="evaluation env (Gymnasium's own)")
    p.add_argument("--expert", default="lqr")
    p.add_argument("--budgets", type=int, nargs="+", default=[100, 200, 500, 1000, 5000])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--methods", nargs="+", default=["bc", "dagger", "dagger+imitation.expert_round=false"],
                   help="presets, each optionally with +KEY=VALUE overrides (a variant)")
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--episode-len", type=int, default=500, help="the expert's episode length (BC collects ceil(B / len) episodes)")
    p.add_argument("--set", action="append", default=[], help="recipe override for both methods")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "imitation_budgets.json"))
    p.add_argument("--plot", default=str(ROOT / "docs" / "img" / "imitation_budgets.png"))
    p.add_argument("--replot", default=None, help="redraw the table and figure from a JSON this script wrote")
    a = p.parse_args()
    import torch

    torch.set_num_threads(a.threads)
    rows = []
    if a.replot:
        rows = json.loads(Path(a.replot).read_text())["rows"]
        a.methods = list(dict.fromkeys(r["method"] for r in rows))
        a.budgets = sorted({r["budget"] for r in rows})
        a.seeds = sorted({r["seed"] for r in rows})
    else:
        for budget in a.budgets:
            for method in a.methods:
                for seed in a.seeds:
                    row = run_one(method, a.env, a.eval_env, a.expert, budget, seed, a.eval_episodes, a.set, a.episode_len)
                    rows.append(row)
                    print(json.dumps(row), flush=True)
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps({"argv": sys.argv, "rows": rows}, indent=2))
    print(f"\n| labels | {' | '.join(a.methods)} |\n|---|" + "---|" * len(a.methods))
    for budget in a.budgets:
        cells = []
        for method in a.methods:
            rs = [r["return"] for r in rows if r["budget"] == budget and r["method"] == method]
            cells.append(f"{statistics.mean(rs):.1f} ± {statistics.pstdev(rs):.1f} (min {min(rs):.0f})")
        print(f"| {budget} | " + " | ".join(cells) + " |")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=100)
    for method in a.methods:
        ms = [statistics.mean(r["return"] for r in rows if r["budget"] == b and r["method"] == method) for b in a.budgets]
        ss = [statistics.pstdev([r["return"] for r in rows if r["budget"] == b and r["method"] == method]) for b in a.budgets]
        label = {"bc": "BC", "dagger": "DAgger", "dagger+imitation.expert_round=false": "DAgger, learner acts from round 0"}.get(method, method)
        ax.errorbar(a.budgets, ms, yerr=ss, marker="o", capsize=3, label=label)
        for b in a.budgets:
            pts = [r["return"] for r in rows if r["budget"] == b and r["method"] == method]
            ax.scatter([b] * len(pts), pts, s=6, alpha=0.4)
    ax.set_xscale("log")
    ax.set_xlabel("expert labels")
    ax.set_ylabel(f"return ({a.eval_episodes} det. episodes)")
    ax.set_title(f"imitation from {Path(a.expert).name} on {a.eval_env} ({len(a.seeds)} seeds)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    Path(a.plot).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.plot)
    print(f"wrote {a.plot}")


if __name__ == "__main__":
    main()
