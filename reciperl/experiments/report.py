"""Turn a finished sweep into the tables and figures of *The Successful Ingredients of Policy Gradient
Algorithms* (``reciperl sweep analyze``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import yaml

from reciperl.experiments import analysis as A
from reciperl.experiments.spec import SweepError
from reciperl.experiments.store import Store
from reciperl.experiments.sweep import db_path, plan
from reciperl.io.checkpoint import write_atomic
from reciperl.io.logging import read_metrics
from reciperl.recipe.overrides import flatten


def records(file: str | Path, root: str | Path = "sweeps") -> tuple[Any, list[dict[str, Any]]]:
    """Done runs of the sweep as analysis records; toggles appear under their names as booleans."""
    spec, _ = plan(file)
    path = db_path(spec, root)
    if not path.exists():
        raise SweepError(f"sweep {spec.name} has no results yet ({path} does not exist); run `reciperl sweep run {file}`")
    with Store(path) as s:
        rows = s.rows(status="done")
    if not rows:
        raise SweepError(f"sweep {spec.name} has no finished runs yet; see `reciperl sweep status {file}`")
    # every key of the run's full recipe, so grouping works on keys the sweep did not vary too;
    # toggles are added under their names as booleans (for a non-boolean key that replaces its value)
    recs = [{"env": r["env"], "seed": r["seed"], "score": r["score_mean"], "run_dir": r["run_dir"],
             "overrides": {**flatten(yaml.safe_load(r["recipe_yaml"])), **r["toggles"]}} for r in rows]
    return spec, recs


def analyze(file: str | Path, exp: str, out: str | Path | None = None, root: str | Path = "sweeps",
            row: str | None = None, col: str | None = None, cell: Sequence[str] = (), group: str | None = None,
            match: Sequence[str] = (), random_episodes: int = 100) -> dict[str, Any]:
    """Write the experiment's table (CSV + Markdown) and figure (PNG) into ``out``; returns their paths."""
    spec, recs = records(file, root)
    out = Path(out) if out else db_path(spec, root).parent / "analysis"
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Any] = {"records": len(recs)}
    if exp == "a":
        if not spec.toggles:
            raise SweepError("Exp. A needs random toggles in the sweep file")
        names = [t.name for t in spec.toggles]
        cache = Path(root) / "random_scores.json"
        j_random = {env: A.cached_random_score(env, cache, random_episodes)["mean_return"] for env in spec.envs}
        rows = A.ingredient_impact(recs, names, j_random)
        written["csv"] = str(A.write_rows_csv(rows, out / "exp_a_impact.csv"))
        write_atomic(out / "exp_a_impact.md", (A.impact_markdown(rows) + "\n").encode(), what="report", retry="run the command again")
        written["markdown"] = str(out / "exp_a_impact.md")
        written["figure"] = str(A.plot_impact(rows, out / "exp_a_impact.png", title=f"{spec.name}: ingredient impact (%)"))
        written["table"] = A.impact_markdown(rows)
    elif exp == "b":
        if not (row and col):
            raise SweepError("Exp. B needs --row KEY and --col KEY (e.g. --row trust_region.kind --col advantage.kind) and the --cell keys")
        # "a+b" combines keys into one row/column label
        cells = A.best_cells(recs, row.split("+") if "+" in row else row, col.split("+") if "+" in col else col, list(cell))
        written["csv"] = str(A.write_rows_csv(cells, out / "exp_b_best_cells.csv"))
        md = A.best_cells_markdown(cells)
        write_atomic(out / "exp_b_best_cells.md", (md + "\n").encode(), what="report", retry="run the command again")
        written["markdown"] = str(out / "exp_b_best_cells.md")
        written["table"] = md
    elif exp == "c":
        if not group:
            raise SweepError("Exp. C needs --group KEY (e.g. --group optimizer.kind)")
        cdfs = A.score_cdfs(recs, group)
        ranks = A.mean_ranks(recs, group, list(match))
        written["figure"] = str(A.plot_cdfs(cdfs, out / f"exp_c_cdf_{group}.png", f"{spec.name}: final scores by {group}", ranks))
        written["table"] = "\n".join(f"- {k}: mean rank {v:.2f}" for k, v in ranks.items())
    elif exp == "curves":
        if not group:
            raise SweepError("learning curves need --group KEY")
        curves: dict[str, list] = {}
        for r in recs:
            m = Path(r["run_dir"] or "") / "metrics.csv"
            if m.exists():
                pts = [(x["global_step"], x["charts/episodic_return"]) for x in read_metrics(m) if "charts/episodic_return" in x]
                if pts:
                    xs, ys = zip(*pts)
                    curves.setdefault(str(r["overrides"].get(group)), []).append((list(xs), list(ys)))
        written["figure"] = str(A.plot_curve_bands(A.curve_bands(curves), out / f"curves_{group}.png", f"{spec.name}: by {group}"))
    else:
        raise SweepError(f"unknown experiment '{exp}'; choose a, b, c or curves")
    return written
