"""``reciperl tournament | ratings``: checkpoint populations played against each other, then rated.

``reciperl tournament ATTACKERS DEFENDERS --matches 5`` plays every (attacker, defender) pair in one
vectorised combat env (:func:`reciperl.selfplay.tournament.play_tournament`) and writes a results
file; ``reciperl ratings RESULTS.json`` rates its players (sequential Elo over shuffled match orders,
Bradley–Terry with bootstrap intervals) and draws the heatmaps and rating curves.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from reciperl.cli.common import require_at_least, summary

DEFAULT_OUT = "tournament.json"


def _parse_option(kv: str) -> tuple[str, Any]:
    if "=" not in kv:
        raise ValueError(f"--option {kv!r}: write KEY=VALUE, e.g. --option observation=egocentric")
    k, v = kv.split("=", 1)
    try:
        return k.strip(), json.loads(v)
    except ValueError:
        return k.strip(), v


def _progress(a: argparse.Namespace):  # noqa: ANN202 - a callback or None
    """The tournament's progress display (games played, ETA), fed by play_tournament every ~5 s."""
    if a.no_progress:
        return None
    from reciperl.io.progress import ProgressDisplay

    display: list[ProgressDisplay] = []

    def report(p: dict[str, Any]) -> None:
        if not display:
            display.append(ProgressDisplay("tournament", p["total"], "game", interval=0.0))
            display[0].t0 = display[0].clock() - p["elapsed"]  # the games started before the first report
        display[0].update(p["games"])

    return report


def cmd_tournament(a: argparse.Namespace) -> int:
    import torch

    from reciperl.selfplay.tournament import SCRIPTED, play_tournament, save_results, summary_rows

    require_at_least("--threads", a.threads, 1, "torch needs at least one intra-op thread (1 is the default)")
    require_at_least("--matches", a.matches, 1)
    require_at_least("--envs", a.envs, 1, "leave it out for min(games, 4096)")
    require_at_least("--every", a.every, 1, "1 keeps every checkpoint")
    if Path(a.out).exists() and not a.force:  # refused before any game: results of hours of play are not overwritten
        raise ValueError(f"{a.out} exists (an earlier tournament's results); pass --out NEW.json, or --force to replace it")
    if a.threads is not None:
        torch.set_num_threads(a.threads)
    options = dict(_parse_option(kv) for kv in a.option)
    if a.observation is not None:
        options["observation"] = a.observation
    att: Any = a.attackers
    dfn: Any = a.defenders
    if a.scripted:  # the scripted controllers join both sides (an absolute yardstick)
        att = [att, f"builtin:{SCRIPTED['attacker']}"]
        dfn = [dfn, f"builtin:{SCRIPTED['defender']}"]
    res = play_tournament(att, dfn, matches=a.matches, seed=a.seed, num_envs=a.envs, env_options=options, every=a.every,
                          precision=a.precision, runs_dir=a.runs_dir, progress=_progress(a))
    out = save_results(res, a.out)
    rows = summary_rows(res) + [("tournament id", res.tournament_id), ("results", str(out))]
    print(summary("tournament finished", rows))
    return 0


def _fmt(x: float) -> str:
    return "nan" if math.isnan(x) else f"{x:.0f}"


def cmd_ratings(a: argparse.Namespace) -> int:
    import numpy as np

    from reciperl.selfplay.ratings import bradley_terry, elo
    from reciperl.selfplay.tournament import check_players, combine_results, load_results

    require_at_least("--elo-permutations", a.elo_permutations, 1)
    require_at_least("--bootstrap", a.bootstrap, 0, "0 means no bootstrap")
    results = [load_results(p) for p in a.results]
    res = combine_results(results, names=a.results)
    if a.attackers is not None or a.defenders is not None:
        check_players(res, a.attackers, a.defenders, every=int(res.meta.get("every", 1) or 1), where=a.results[0],
                      runs_dir=a.runs_dir)
    er = elo(res, k=a.elo_k, initial=a.elo_initial, permutations=a.elo_permutations, seed=a.seed)
    bt = bradley_terry(res, bootstrap=a.bootstrap, seed=a.seed)
    meta = {p["name"]: p for side in ("attacker", "defender") for p in res.side_players(side)}
    n_rows = len(res.row_names)
    table = []
    for k, name in enumerate(res.players):
        side = "attacker" if k < n_rows else "defender"
        info = meta.get(name, {})
        table.append({"player": name, "side": side, "step": int(info.get("step", 0) or 0), "label": info.get("label", ""),
                      "elo": float(er.rating[k]), "elo_std": float(er.std[k]), "bt": float(bt.rating[k]),
                      "bt_low": float(bt.ci_low[k]), "bt_high": float(bt.ci_high[k]), "bt_std": float(bt.std[k])})
    w = max(len(r["player"]) for r in table)
    ci = f"{bt_ci_label(a.bootstrap)}"
    print(f"{res.total_games:,} games, {len(res.row_names)} attackers x {len(res.col_names)} defenders; "
          f"Elo over {a.elo_permutations} match orders (K={a.elo_k:g}, start {a.elo_initial:g}); Bradley-Terry {ci}")
    print(f"{'player':<{w}}  {'side':<8} {'step':>11}  {'Elo':>13}  {'Bradley-Terry':>22}")
    for r in table:
        bt_s = _fmt(r["bt"]) + (f" [{_fmt(r['bt_low'])}, {_fmt(r['bt_high'])}]" if a.bootstrap else "")
        print(f"{r['player']:<{w}}  {r['side']:<8} {r['step']:>11,}  {r['elo']:>6.0f} ± {r['elo_std']:>4.0f}  {bt_s:>22}")
    for side in ("attacker", "defender"):
        for label in sorted({r["label"] for r in table if r["side"] == side}):
            sel = [r for r in table if r["side"] == side and r["label"] == label]
            print(f"mean {side} Elo ({label or '-'}, {len(sel)}): {np.mean([r['elo'] for r in sel]):.0f}")
    if a.out:
        from reciperl.io.checkpoint import write_atomic

        write_atomic(Path(a.out), json.dumps({"tournament_id": res.tournament_id, "games": res.total_games,
                                              "elo": {"k": a.elo_k, "initial": a.elo_initial, "permutations": a.elo_permutations},
                                              "bootstrap": a.bootstrap, "players": table}, indent=1).encode(),
                     what="ratings table", retry="run the command again")
        print(f"wrote {a.out}")
    if a.plots:
        for p in write_plots(res, er, table, Path(a.plots)):
            print(f"wrote {p}")
    return 0


def bt_ci_label(bootstrap: int) -> str:
    return f"with 95% bootstrap intervals ({bootstrap} resamples)" if bootstrap else "(no bootstrap)"


def write_plots(res: Any, er: Any, table: list[dict[str, Any]], out: Path) -> list[Path]:
    """Win-rate heatmaps (defenders' and attackers' view), rating versus step per side and label, outcome breakdowns."""
    from reciperl.selfplay.heatmap import outcome_breakdown, rating_curve, win_rate_heatmap
    from reciperl.selfplay.tournament import OUTCOMES

    out.mkdir(parents=True, exist_ok=True)
    written = []
    p = out / "winrate_defenders.png"
    win_rate_heatmap(res.defender_view(), p, title="defender win rate", row_label="defender", col_label="attacker")
    written.append(p)
    p = out / "winrate_attackers.png"
    win_rate_heatmap(res.match_results, p, title="attacker win rate", row_label="attacker", col_label="defender")
    written.append(p)
    # rating versus training step, per side: one curve per label (method / run) of trained players; labels with
    # other steps get their own plot
    for side in ("attacker", "defender"):
        groups: dict[tuple, dict[str, tuple[list[float], list[float]]]] = {}
        for label in sorted({r["label"] for r in table if r["side"] == side and r["label"] != "scripted"}):
            sel = [r for r in table if r["side"] == side and r["label"] == label]
            groups.setdefault(tuple(r["step"] for r in sel), {})[label or side] = (
                [r["elo"] for r in sel], [r["elo_std"] for r in sel])
        drawn = [(steps, series) for steps, series in groups.items() if len(steps) >= 2]
        for k, (steps, series) in enumerate(drawn):
            p = out / (f"elo_{side}s.png" if len(drawn) == 1 else f"elo_{side}s_{k}.png")
            rating_curve(steps, series, p, title=f"{side} Elo versus training step",
                         ylabel="Elo (mean ± std over match orders)")
            written.append(p)
    counts: dict[str, dict[str, int]] = {}
    players = {"attacker": res.side_players("attacker"), "defender": res.side_players("defender")}
    for side, key in (("defender", "cols"), ("attacker", "rows")):
        for label in sorted({q.get("label", "") for q in players[side]}):
            idx = [i for i, q in enumerate(players[side]) if q.get("label", "") == label]
            counts[f"{label or '-'} {side}s"] = res.outcome_totals(**{key: idx})
    p = out / "outcomes.png"
    outcome_breakdown(counts, p, title="outcomes of each method's games", outcomes=list(OUTCOMES))
    written.append(p)
    return written


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tournament`` and ``ratings`` on ``sub``."""
    t = sub.add_parser("tournament", help="play every attacker against every defender of two populations (combat game)")
    t.add_argument("attackers", help="attacker population directory (<run>/attacker/population), a self-play run, or a "
                                     "comma-separated list of runs, checkpoints and builtin:combat-attacker")
    t.add_argument("defenders", help="defender population, self-play run, or a comma-separated list (builtin:combat-defender)")
    t.add_argument("--matches", type=int, default=5, help="games per (attacker, defender) pair (the thesis: 5)")
    t.add_argument("--out", default=DEFAULT_OUT, help=f"results file (JSON; default {DEFAULT_OUT}); an existing one is refused")
    t.add_argument("--force", action="store_true", help="replace an existing results file")
    t.add_argument("--envs", type=int, default=None, help="parallel envs (default: min(games, 4096))")
    t.add_argument("--seed", type=int, default=0, help="seed of the env's spawns")
    t.add_argument("--every", type=int, default=1, metavar="K",
                   help="keep every K-th checkpoint of each population (counted back from the last; scripted members stay)")
    t.add_argument("--scripted", action="store_true", help="add the scripted attacker and defender to the two sides")
    t.add_argument("--observation", choices=["state", "egocentric"], default=None,
                   help="what the env provides (default the env's: state); other layouts are adapted per policy")
    t.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="an env option, e.g. target_xy=0.5")
    t.add_argument("--precision", choices=["float32", "bfloat16"], default="float32",
                   help="stacked forwards' precision (bfloat16: faster, approximate policies)")
    t.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1: on a shared 2-core machine two threads "
                   "ran 4-20x slower)")
    t.add_argument("--runs-dir", default="runs")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=cmd_tournament)

    r = sub.add_parser("ratings", help="Elo and Bradley-Terry ratings (and plots) from tournament results")
    r.add_argument("results", nargs="+", help="results file(s) of `reciperl tournament` (several runs of the same "
                                              "tournament are combined)")
    r.add_argument("--elo-permutations", type=int, default=100, help="shuffled match orders of sequential Elo")
    r.add_argument("--elo-k", type=float, default=32.0)
    r.add_argument("--elo-initial", type=float, default=1500.0)
    r.add_argument("--bootstrap", type=int, default=200, help="Bradley-Terry bootstrap resamples (0: none)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--plots", default=None, metavar="DIR", help="write heatmaps, rating curves and outcome bars (PNG) here")
    r.add_argument("--out", default=None, help="write the ratings as JSON")
    r.add_argument("--attackers", default=None, help="check the results are of these attackers (population or list)")
    r.add_argument("--defenders", default=None, help="check the results are of these defenders")
    r.add_argument("--runs-dir", default="runs")
    r.set_defaults(func=cmd_ratings)


__all__ = ["add_parser", "cmd_ratings", "cmd_tournament", "write_plots"]
