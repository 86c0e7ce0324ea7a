"""The self-play experiment of "Autonomous Drone Control: A Reinforcement Learning Approach" (Hansen),
chapter 5, analysed from finished runs: a sweep directory (e.g. of ``studies/thesis-selfplay-reduced.yaml``)
or self-play run directories, any mix. A run's method is S-IPPO when its recipe draws from a pool
(``multiagent.pool_prob`` > 0), IPPO otherwise; its seed is the one its checkpoint records.

    reciperl sweep run studies/thesis-selfplay-reduced.yaml --workers 2 --sweeps-dir runs/sweeps
    python benchmarks/selfplay_experiment.py runs/sweeps/thesis-selfplay-reduced --img docs/img \
        --best-response-steps 1000000
    # run directories of `reciperl selfplay` (e.g. the engage presets), figures named selfplay_engage_*
    python benchmarks/selfplay_experiment.py runs/sp_warm_s* runs/sp_swarm_s* --prefix selfplay_engage \
        --scripted-defenders combat-defender combat-defender-balanced --out benchmarks/out/engage

Stages (each tournament's results file is kept under ``--out`` and reused when the script runs again):

1. **Within each run**: every attacker checkpoint against every defender checkpoint (the thesis's
   heatmaps, ``--matches`` games per pair). Per method: the summed win-rate heatmap over its seeds,
   the variance heatmap across seeds, and the overfitting signature: a defender's win rate against
   attackers of earlier, the same and later chunks (all defenders, and the late half of training).
2. **Joint pool**: every ``--every``-th checkpoint of every run of both methods (counted back from the
   last, so the final policies are in) plus the scripted controllers, one tournament, rated by
   sequential Elo over shuffled orders (mean ± std) and Bradley–Terry with bootstrap intervals; final
   ratings per method and seed, rating versus training step per method and side.
3. **Cross-play of final defenders** against every run's final attacker and the scripted attacker
   (``--cross-matches`` games per pair).
4. **Outcome breakdown** per method, the last quarter's targets (decided games between a run's own
   sides, its defenders against the straight-line script, its attackers against the scripted defenders), the per-chunk yardstick (each side against the scripted opponent),
   the S-IPPO pool draws, samples per second and wall time.
   ``--targets-only`` stops here, with one row per run directory named by it, so that variants of one
   method and seed (pilots, ablations) compare side by side.
5. **Best responses** (``--best-response-steps N``): a fresh attacker (``--br-recipe``, default ``ippo``)
   trained for N env steps against each run's final defender frozen (``env.opponent``), then played
   against that defender (``--br-matches`` games): how exploitable each method's defender is.

6. **The thesis's four findings**, each per seed with the thesis's sign counted (k of n) and a 95 %
   bootstrap interval (seeds resampled with replacement, 10,000 times) of the mean difference:
   attackers rated above defenders (mean Elo of a run's attacker checkpoints minus its defenders', in
   its own population and in the joint pool); S-IPPO's final defender rated above IPPO's (seeds paired
   by index); IPPO defenders' temporal overfitting (win rate against same-stage minus earlier
   attackers); S-IPPO defenders better against earlier attackers (S-IPPO's earlier-attacker win rate
   minus IPPO's). An attacker checkpoint is *earlier* / *same stage* / *later* than a defender's when it
   is more than w chunks before it, within w, or after it (``--window``, default 10 % of the chunks).

Everything is printed as Markdown tables and written to ``<out>/report.md`` and ``<out>/summary.json``.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from reciperl.experiments.analysis import seed_bootstrap  # noqa: E402
from reciperl.selfplay.population import POPULATION_FILE, Population  # noqa: E402
from reciperl.selfplay.ratings import MatchResults, bradley_terry, elo  # noqa: E402
from reciperl.selfplay.stages import stage_win_rates  # noqa: E402
from reciperl.selfplay.tournament import (  # noqa: E402
    OUTCOMES,
    SCRIPTED,
    Player,
    TournamentResults,
    load_results,
    play_tournament,
    save_results,
    subsample,
)

METHODS = ("IPPO", "S-IPPO")
SIDES = ("attacker", "defender")


# ---------------------------------------------------------------------------------- the sweep's runs
@dataclass
class Run:
    run_id: str
    path: Path
    method: str
    seed: int
    pool_prob: float
    chunks: list[dict[str, Any]]
    wall_time: float | None = None
    started_at: float | None = None
    finished_at: float | None = None
    status: str = "?"
    sps: float = float("nan")
    populations: dict[str, Population] = field(default_factory=dict)
    metrics: list[dict[str, float]] = field(default_factory=list)
    label: str = ""  # --targets-only: the run directory's name, so that variants of one method and seed coexist

    @property
    def tag(self) -> str:
        return self.label or f"{self.method}-s{self.seed}"

    @property
    def shown(self) -> str:
        """The method column of the tables: the method, and the run's name when runs are compared as variants."""
        return f"{self.method} `{self.label}`" if self.label else self.method


def discover(sweep: Path) -> list[Run]:
    db = sweep / "results.sqlite"
    rows: dict[str, dict[str, Any]] = {}
    if db.is_file():
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        con.row_factory = sqlite3.Row
        rows = {r["run_id"]: dict(r) for r in con.execute("select * from runs")}
        con.close()
    runs = []
    for rj in sorted((sweep / "runs").glob("*/run.json")):
        d = rj.parent
        info = json.loads(rj.read_text())
        pool = float(info.get("cell", {}).get("multiagent.pool_prob", info["overrides"].get("multiagent.pool_prob", 0.0)))
        chunks_file = d / "chunks.json"
        chunks = json.loads(chunks_file.read_text()) if chunks_file.is_file() else []
        row = rows.get(info["run_id"], {})
        r = Run(info["run_id"], d, METHODS[pool > 0], int(info["seed"]), pool, chunks, row.get("wall_time"),
                row.get("started_at"), row.get("finished_at"), row.get("status", "?"))
        if not all((d / s / "population" / POPULATION_FILE).is_file() for s in SIDES):
            print(f"skipping {r.tag} ({d}): no checkpoints yet", file=sys.stderr)
            continue
        runs.append(_read_run(r))
    if not runs:
        raise SystemExit(f"{sweep}: no runs (expected {sweep}/runs/<id>/run.json from `reciperl sweep run`)")
    return sorted(runs, key=lambda r: (METHODS.index(r.method), r.seed))


def discover_dirs(paths: Sequence[Path]) -> list[Run]:
    """Self-play run directories (``reciperl selfplay``): method from the recipe's pool, seed from the checkpoint.

    The wall time is the sum of the ``wall time`` lines of the run's logs next to it (``<run>.log`` and
    ``<run>.*.log``, e.g. the log of a resumed extension), when there are any.
    """
    from reciperl.io.checkpoint import load_checkpoint
    from reciperl.io.rundir import checkpoint_path

    runs = []
    for d in paths:
        if not (d / "chunks.json").is_file():
            raise SystemExit(f"{d}: no chunks.json (not a self-play run directory, nor a sweep's)")
        recipe = yaml.safe_load((d / "recipe.yaml").read_text())
        pool = float(recipe.get("multiagent", {}).get("pool_prob", 0.0))
        seed = int(load_checkpoint(checkpoint_path(d), check_finite=False)["seed"])
        walls = [float(line.split("|")[2].split()[0]) for log in [d.parent / f"{d.name}.log", *d.parent.glob(f"{d.name}.*.log")]
                 if log.is_file() for line in log.read_text().splitlines() if line.startswith("| wall time")]
        r = Run(d.name, d, METHODS[pool > 0], seed, pool, json.loads((d / "chunks.json").read_text()),
                sum(walls) if walls else None, status="done" if (d / "eval.json").is_file() else "running")
        runs.append(_read_run(r))
    return sorted(runs, key=lambda r: (METHODS.index(r.method), r.seed))


def _read_run(r: Run) -> Run:
    """``r`` with its metrics, mean training env steps/s and both populations read from its directory."""
    r.metrics = _metrics(r.path / "metrics.csv")
    sps = [m["charts/sps"] for m in r.metrics if "charts/sps" in m]
    r.sps = float(np.mean(sps)) if sps else float("nan")
    for side in SIDES:
        r.populations[side] = Population.load(r.path / side / "population")
    return r


def _metrics(csv: Path) -> list[dict[str, float]]:
    from reciperl.io.logging import read_metrics

    return read_metrics(csv) if csv.is_file() else []


def chunk_mean(run: Run, key: str, chunk: int) -> float:
    """Mean of metric ``key`` over the iterations of chunk ``chunk`` (negative: from the end)."""
    if not run.chunks:
        return float("nan")
    c = run.chunks[chunk]
    v = [r[key] for r in run.metrics if c["start_step"] < r["global_step"] <= c["end_step"] and key in r]
    return float(np.mean(v)) if v else float("nan")


def players(run: Run, side: str, every: int = 1, last_only: bool = False) -> list[Player]:
    pop = run.populations[side]
    members = [m for m in subsample(pop.members, every) if m.builtin is None]
    if last_only:
        members = members[-1:]
    return [Player(m.name, side, int(m.step), m.name, run.tag, str(pop.directory),
                   checkpoint=str(pop.checkpoint_of(m))) for m in members]


def scripted(side: str, name: str | None = None) -> Player:
    """A scripted controller (default: ``SCRIPTED[side]``) as a tournament player."""
    name = name or SCRIPTED[side]
    default = name == SCRIPTED[side]
    return Player(f"scripted-{side}" if default else f"scripted-{name}", side, 0, name,
                  "scripted" if default else f"scripted-{name}", f"builtin:{name}", builtin=name)


#: the scripted defenders of the joint pool and the cross-play (``--scripted-defenders``)
SCRIPTED_DEFENDERS: list[str] = [SCRIPTED["defender"]]
#: figure names start with this (``--prefix``)
PREFIX = "selfplay"


def key(p: Player | dict[str, Any]) -> tuple[str, str]:
    """A player's identity across tournaments: (its run's tag, its member name)."""
    return (p.label, p.member) if isinstance(p, Player) else (p["label"], p["member"])


def index(res: TournamentResults, side: str, p: Player) -> int:
    """Where ``p`` is among ``side``'s players of ``res`` (tournaments prefix names with the run's label)."""
    return [key(q) for q in res.side_players(side)].index(key(p))


def rated(res: TournamentResults, side: str, p: Player) -> str:
    """``p``'s name in ``res`` (the key of its rating)."""
    return res.side_players(side)[index(res, side, p)]["name"]


def tournament(path: Path, attackers: list[Player], defenders: list[Player], matches: int, seed: int) -> TournamentResults:
    """Play (or reuse the kept results of) one tournament."""
    if path.is_file():
        res = load_results(path)
        if [key(q) for q in res.side_players("attacker")] == [key(q) for q in attackers] \
                and [key(q) for q in res.side_players("defender")] == [key(q) for q in defenders] \
                and res.meta.get("matches") == matches:
            return res
        attackers, defenders = [copy.copy(q) for q in attackers], [copy.copy(q) for q in defenders]
    t0 = time.perf_counter()
    res = play_tournament(attackers, defenders, matches=matches, seed=seed)
    save_results(res, path)
    print(f"[{path.name}] {len(attackers)} x {len(defenders)} x {matches} = {res.total_games:,} games in "
          f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return res


def ms(x: Sequence[float]) -> str:
    """mean ± std (sample std over seeds)."""
    a = np.asarray([v for v in x if np.isfinite(v)], dtype=float)
    if a.size == 0:
        return "n/a"
    return f"{a.mean():.1f} ± {a.std(ddof=1) if a.size > 1 else 0.0:.1f}"


def pct(x: Sequence[float]) -> str:
    out = ms(100 * np.asarray(x, dtype=float))
    return out if out == "n/a" else out + " %"


# ---------------------------------------------------------------------------------- stage 1
def overfitting_signature(res: TournamentResults, late_from: int, window: int = 0) -> dict[str, float]:
    """A defender's win rate against attackers of earlier / the same / later chunks, all and late defenders."""
    out = {}
    for name, first in (("all", 0), ("late", late_from)):
        st = stage_win_rates(res.defender_view(), rows_from=first, window=window)
        out.update({f"{name}/earlier": st.earlier, f"{name}/same": st.same, f"{name}/later": st.later})
    return out


def summed(results: list[TournamentResults], rows: list[str], cols: list[str]) -> MatchResults:
    return MatchResults(tuple(rows), tuple(cols), sum(r.wins_row for r in results), sum(r.wins_col for r in results),
                        sum(r.draws for r in results))


def decided(res: TournamentResults, rows: Sequence[int] | None = None, cols: Sequence[int] | None = None) -> float:
    """The share of games decided by an interception or the target reached (crashes and time-outs are not)."""
    tot = res.outcome_totals(rows=rows, cols=cols)
    n = sum(tot.values())
    return (tot["interception"] + tot["target_reached"]) / n if n else float("nan")


def within_runs(runs: list[Run], out: Path, img: Path, matches: int, seed: int, window: int, permutations: int,
                report: list[str]) -> dict[str, Any]:
    from reciperl.selfplay.heatmap import variance_heatmap, win_rate_heatmap

    per_run: dict[str, TournamentResults] = {}
    sig: dict[str, dict[str, float]] = {}
    own: dict[str, dict[str, float]] = {}
    for r in runs:
        res = tournament(out / f"within_{r.tag}.json", players(r, "attacker"), players(r, "defender"), matches, seed)
        per_run[r.tag] = res
        sig[r.tag] = overfitting_signature(res, late_from=len(r.chunks) // 2, window=window)
        er = elo(res, permutations=permutations, seed=seed)
        ra, rd = er.side("row")[0], er.side("col")[0]
        own[r.tag] = {"attacker_mean": float(ra.mean()), "defender_mean": float(rd.mean()), "attacker_final": float(ra[-1]),
                      "defender_final": float(rd[-1]), "decided": decided(res), "games": res.total_games}
    report += ["", "### Ratings within each run's own population (as the thesis rates them)", "",
               f"Every attacker checkpoint of a run against every defender checkpoint of the same run, {matches} games per "
               f"pair; sequential Elo (K 32, start 1500, mean over {permutations} shuffled orders). Decided = interception "
               "or target reached (crashes and time-outs are not decided games).", "",
               "| method | seed | games | decided | mean attacker Elo | mean defender Elo | final attacker | final defender |",
               "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        o = own[r.tag]
        report.append(f"| {r.method} | {r.seed} | {o['games']:,} | {100 * o['decided']:.1f} % | {o['attacker_mean']:.0f} | "
                      f"{o['defender_mean']:.0f} | {o['attacker_final']:.0f} | {o['defender_final']:.0f} |")
    report += ["", "### Overfitting signature (defender win rate against its own run's attackers)", "",
               f"{matches} games per (attacker, defender) pair of the same run; mean ± std over seeds; 'late' = "
               f"defenders of the second half of training; an attacker is earlier / same stage / later when it is more "
               f"than w = {window} chunks before the defender, within w, or more than w after.", "",
               "| method | runs | earlier attackers | same chunk | later attackers | late: earlier | late: same | late: later |",
               "|---|---|---|---|---|---|---|---|"]
    for m in METHODS:
        tags = [r.tag for r in runs if r.method == m]
        if not tags:
            continue
        cells = [pct([sig[t][k] for t in tags]) for k in
                 ("all/earlier", "all/same", "all/later", "late/earlier", "late/same", "late/later")]
        report.append(f"| {m} | {len(tags)} | " + " | ".join(cells) + " |")
    # heatmaps: each method's summed counts (rows = defender chunk, cols = attacker chunk), the variance across seeds
    figs = {}
    for m in METHODS:
        tags = [r.tag for r in runs if r.method == m]
        if not tags:
            continue
        views = [per_run[t].defender_view() for t in tags]
        n = min(v.shape[0] for v in views), min(v.shape[1] for v in views)
        steps = [p.step for p in players(next(r for r in runs if r.method == m), "defender")][:n[0]]
        rows = [f"D@{s / 1e6:.1f}M" for s in steps]
        cols = [f"A@{s / 1e6:.1f}M" for s in steps[:n[1]]]
        trimmed = [MatchResults(tuple(rows), tuple(cols), v.wins_row[:n[0], :n[1]], v.wins_col[:n[0], :n[1]],
                                v.draws[:n[0], :n[1]]) for v in views]
        slug = m.lower().replace("-", "")
        p = img / f"{PREFIX}_winrate_{slug}.png"
        win_rate_heatmap(summed(trimmed, rows, cols), p, title=f"{m}: defender win rate, {len(tags)} seeds summed",
                         row_label="defender (training step)", col_label="attacker (training step)", annotate_counts=False)
        figs[f"winrate_{slug}"] = str(p)
        if len(trimmed) > 1:
            p = img / f"{PREFIX}_variance_{slug}.png"
            variance_heatmap(trimmed, p, title=f"{m}: defender win-rate variance across {len(tags)} seeds",
                             row_label="defender (training step)", col_label="attacker (training step)")
            figs[f"variance_{slug}"] = str(p)
    # outcome breakdown per method (all within-run games)
    counts = {}
    for m in METHODS:
        tags = [r.tag for r in runs if r.method == m]
        if tags:
            tot = {k: 0 for k in OUTCOMES}
            for t in tags:
                for k, v in per_run[t].outcome_totals().items():
                    tot[k] += v
            counts[m] = tot
    report += ["", "### Outcomes of the within-run games", "", "| method | games | " + " | ".join(OUTCOMES) + " |",
               "|---|---|" + "---|" * len(OUTCOMES)]
    for m, tot in counts.items():
        n_games = sum(tot.values())
        report.append(f"| {m} | {n_games:,} | " + " | ".join(f"{100 * tot[k] / n_games:.1f} %" for k in OUTCOMES) + " |")
    if counts:
        from reciperl.selfplay.heatmap import outcome_breakdown

        p = img / f"{PREFIX}_outcomes.png"
        outcome_breakdown(counts, p, title="outcomes of the within-run games", outcomes=list(OUTCOMES))
        figs["outcomes"] = str(p)
    return {"signature": sig, "own": own, "outcomes": counts, "figures": figs}


# ---------------------------------------------------------------------------------- stage 2
def joint_pool(runs: list[Run], out: Path, img: Path, every: int, matches: int, seed: int, permutations: int,
               bootstrap: int, report: list[str]) -> dict[str, Any]:
    from reciperl.selfplay.heatmap import rating_curve

    att = [p for r in runs for p in players(r, "attacker", every)] + [scripted("attacker")]
    dfn = [p for r in runs for p in players(r, "defender", every)] + [scripted("defender", n) for n in SCRIPTED_DEFENDERS]
    res = tournament(out / f"joint_every{every}.json", att, dfn, matches, seed)
    n_att, n_def = len(att) - 1, len(dfn) - len(SCRIPTED_DEFENDERS)
    er = elo(res, permutations=permutations, seed=seed)
    bt = bradley_terry(res, bootstrap=bootstrap, seed=seed)
    table = {}
    for k, name in enumerate(res.players):
        table[name] = {"elo": float(er.rating[k]), "elo_std": float(er.std[k]), "bt": float(bt.rating[k]),
                       "bt_low": float(bt.ci_low[k]), "bt_high": float(bt.ci_high[k])}
    report += ["", f"### Ratings in the joint pool (every {every}-th checkpoint of all {len(runs)} runs + the scripts)", "",
               f"{len(att)} attackers × {len(dfn)} defenders × {matches} games = {res.total_games:,} games; Elo K 32, start "
               f"1500, mean ± std over {permutations} shuffled match orders; Bradley–Terry with 95 % bootstrap intervals "
               f"({bootstrap} resamples). Decided games between learned players: "
               f"{100 * decided(res, rows=range(n_att), cols=range(n_def)):.1f} % (all games: {100 * decided(res):.1f} %).", "",
               "| method | seed | final attacker Elo | final defender Elo | final attacker BT | final defender BT |",
               "|---|---|---|---|---|---|"]
    finals: dict[str, dict[str, list[float]]] = {m: {"attacker": [], "defender": [], "attacker_bt": [], "defender_bt": []}
                                                 for m in METHODS}
    final_names: dict[str, list[str]] = {m: [] for m in METHODS}
    for r in runs:
        a = rated(res, "attacker", players(r, "attacker", last_only=True)[0])
        d = rated(res, "defender", players(r, "defender", last_only=True)[0])
        final_names[r.method].append(d)
        ta, td = table[a], table[d]
        finals[r.method]["attacker"].append(ta["elo"])
        finals[r.method]["defender"].append(td["elo"])
        finals[r.method]["attacker_bt"].append(ta["bt"])
        finals[r.method]["defender_bt"].append(td["bt"])
        report.append(f"| {r.method} | {r.seed} | {ta['elo']:.0f} ± {ta['elo_std']:.0f} | {td['elo']:.0f} ± {td['elo_std']:.0f} "
                      f"| {ta['bt']:.0f} [{ta['bt_low']:.0f}, {ta['bt_high']:.0f}] | {td['bt']:.0f} [{td['bt_low']:.0f}, "
                      f"{td['bt_high']:.0f}] |")
    for m in METHODS:
        if finals[m]["attacker"]:
            f = finals[m]
            report.append(f"| **{m} mean ± std over seeds** | | {ms(f['attacker'])} | {ms(f['defender'])} | "
                          f"{ms(f['attacker_bt'])} | {ms(f['defender_bt'])} |")
    for q in [scripted("attacker")] + [scripted("defender", n) for n in SCRIPTED_DEFENDERS]:
        t = table[rated(res, q.side, q)]
        report.append(f"| {q.name} | | {t['elo']:.0f} ± {t['elo_std']:.0f} | | {t['bt']:.0f} "
                      f"[{t['bt_low']:.0f}, {t['bt_high']:.0f}] | |")
    # all trained attackers against all trained defenders, per method
    report += ["", "| method | mean Elo of all its attacker checkpoints | of all its defender checkpoints |", "|---|---|---|"]
    for m in METHODS:
        tags = {r.tag for r in runs if r.method == m}
        if tags:
            ea = [table[rated(res, "attacker", p)]["elo"] for p in att if p.label in tags]
            ed = [table[rated(res, "defender", p)]["elo"] for p in dfn if p.label in tags]
            report.append(f"| {m} | {ms(ea)} | {ms(ed)} |")
    means = {r.tag: {side: float(np.mean([table[rated(res, side, p)]["elo"] for p in players(r, side, every)]))
                     for side in SIDES} for r in runs}
    # rating versus training step, per method and side (mean ± std over seeds)
    series = {}
    steps = None
    for m in METHODS:
        rs = [r for r in runs if r.method == m]
        if not rs:
            continue
        for side in SIDES:
            per_seed = [[table[rated(res, side, p)]["elo"] for p in players(r, side, every)] for r in rs]
            n = min(map(len, per_seed))
            vals = np.array([s[-n:] for s in per_seed])
            steps = [p.step for p in players(rs[0], side, every)][-n:]
            series[f"{m} {side}s"] = (vals.mean(0), vals.std(0, ddof=1) if len(rs) > 1 else np.zeros(n))
    figs = {}
    if steps is not None and len(steps) >= 2:
        p = img / f"{PREFIX}_elo_steps.png"
        rating_curve(steps, series, p, title="Elo versus training step (joint pool, mean ± std over seeds)",
                     ylabel="Elo")
        figs["elo_steps"] = str(p)
    return {"table": table, "finals": finals, "final_names": final_names, "means": means, "games": res.total_games,
            "decided": decided(res, rows=range(n_att), cols=range(n_def)), "figures": figs}


# ---------------------------------------------------------------------------------- stage 3
def cross_play(runs: list[Run], out: Path, matches: int, seed: int, report: list[str]) -> dict[str, Any]:
    att = [players(r, "attacker", last_only=True)[0] for r in runs] + [scripted("attacker")]
    dfn = [players(r, "defender", last_only=True)[0] for r in runs] + [scripted("defender", n) for n in SCRIPTED_DEFENDERS]
    res = tournament(out / "cross_final.json", att, dfn, matches, seed)
    w = res.defender_view().win_rate()  # [defender, attacker]
    wa = res.match_results.win_rate()  # [attacker, defender]
    tags = [r.tag for r in runs]
    n = len(tags)
    method = {r.tag: r.method for r in runs}
    rows = {}
    for i, t in enumerate(tags):
        rows[t] = {
            "own": float(w[i, i]),
            **{f"vs {m}": float(np.mean([w[i, j] for j, u in enumerate(tags) if method[u] == m and u != t]))
               if any(method[u] == m and u != t for u in tags) else float("nan") for m in METHODS},
            "vs scripted": float(w[i, n]),
            **{f"attacker vs {name}": float(wa[i, n + k]) for k, name in enumerate(SCRIPTED_DEFENDERS)},
        }
    report += ["", "### Cross-play of the final policies", "",
               f"Each run's final defender against every run's final attacker and the scripted attacker, and each run's "
               f"final attacker against the scripted defenders, {matches} games per pair; win rates, mean ± std over "
               f"seeds. Decided games between the final learned policies: {100 * decided(res, rows=range(n), cols=range(n)):.1f} %.",
               "", "| policies of | defender vs own run's attacker | defender vs IPPO attackers (other runs) | "
               "defender vs S-IPPO attackers (other runs) | defender vs scripted attacker | "
               + " | ".join(f"attacker vs {name}" for name in SCRIPTED_DEFENDERS) + " |",
               "|---|---|---|---|---|" + "---|" * len(SCRIPTED_DEFENDERS)]
    for m in METHODS:
        ts = [t for t in tags if method[t] == m]
        if ts:
            report.append(f"| {m} | {pct([rows[t]['own'] for t in ts])} | {pct([rows[t]['vs IPPO'] for t in ts])} | "
                          f"{pct([rows[t]['vs S-IPPO'] for t in ts])} | {pct([rows[t]['vs scripted'] for t in ts])} | "
                          + " | ".join(pct([rows[t][f'attacker vs {name}'] for t in ts]) for name in SCRIPTED_DEFENDERS)
                          + " |")
    outcomes = {m: res.outcome_totals(rows=range(n), cols=[i for i, t in enumerate(tags) if method[t] == m]) for m in METHODS
                if any(method[t] == m for t in tags)}
    report += ["", "| final defenders of (against the final learned attackers) | games | " + " | ".join(OUTCOMES) + " |",
               "|---|---|" + "---|" * len(OUTCOMES)]
    for m, tot in outcomes.items():
        games = sum(tot.values())
        report.append(f"| {m} | {games:,} | " + " | ".join(f"{100 * tot[k] / games:.1f} %" for k in OUTCOMES) + " |")
    return {"policies": rows, "outcomes": outcomes}


# ---------------------------------------------------------------------------------- stage 4
def training_log(runs: list[Run], img: Path, report: list[str]) -> dict[str, Any]:
    report += ["", "### Training: yardstick, pool draws, speed", "",
               "Yardstick: each side's deterministic policy against the scripted opponent, 32 episodes per chunk end "
               "(win rate, mean of the last 5 chunks). Pool draws: chunks the S-IPPO defender spent against a frozen "
               "attacker (expected p = 0.2 of the chunk ends).", "",
               "| method | seed | chunks | steps | attacker wins vs script | defender wins vs script | pooled chunks | "
               "training games drawn (first → last chunk) | attacker's final distance to target, m (first → last chunk) | "
               "env steps/s (training) | wall time |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    out = {}
    for r in runs:
        ya = [c["yardstick"]["attacker"]["win_rate"] for c in r.chunks if "yardstick" in c]
        yd = [c["yardstick"]["defender"]["win_rate"] for c in r.chunks if "yardstick" in c]
        pooled = sum(1 for c in r.chunks if c.get("pooled_side"))
        steps = r.chunks[-1]["end_step"] if r.chunks else 0
        out[r.tag] = {"yard_att": ya, "yard_def": yd, "pooled": pooled, "chunks": len(r.chunks), "steps": steps,
                      "sps": r.sps, "wall_time": r.wall_time}
        wt = f"{r.wall_time / 60:.1f} min" if r.wall_time else "n/a"
        draw = [chunk_mean(r, "outcome_rate/draw", k) for k in (0, -1)]
        # the last chunk the live attacker played (it is paused while the defender plays the frozen pool)
        dist = [chunk_mean(r, "attacker/episode/final_distance_to_target", k) for k in (0, -1)]
        for k in range(2, len(r.chunks) + 1):
            if np.isfinite(dist[1]):
                break
            dist[1] = chunk_mean(r, "attacker/episode/final_distance_to_target", -k)
        out[r.tag].update({"draw_first_last": draw, "attacker_distance_first_last": dist})
        report.append(f"| {r.shown} | {r.seed} | {len(r.chunks)} | {steps:,} | {100 * np.mean(ya[-5:]):.1f} % | "
                      f"{100 * np.mean(yd[-5:]):.1f} % | {pooled} | {100 * draw[0]:.0f} → {100 * draw[1]:.0f} % | "
                      f"{dist[0]:.2f} → {dist[1]:.2f} | {r.sps:,.0f} | {wt} |")
    starts = [r.started_at for r in runs if r.started_at]
    ends = [r.finished_at for r in runs if r.finished_at]
    total_steps = sum(o["steps"] for o in out.values())
    span = (max(ends) - min(starts)) if starts and ends else float("nan")
    report += ["", f"All {len(runs)} runs: {total_steps:,} env steps; first start to last finish {span / 3600:.2f} h "
                   f"(two runs side by side); {total_steps / span:,.0f} env steps/s end to end over the experiment "
                   "(training, chunk-end checkpoints and yardsticks)." if np.isfinite(span) else ""]
    if any(r.label for r in runs):  # variants side by side: a per-method band would mix them
        return {"runs": out, "span_s": span, "total_steps": total_steps, "figures": {}}
    # yardstick curves per method
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), dpi=100, sharey=True)
    for ax, side, key in ((axes[0], "attacker", "yard_att"), (axes[1], "defender", "yard_def")):
        for m in METHODS:
            rs = [r for r in runs if r.method == m]
            if not rs:
                continue
            n = min(len(out[r.tag][key]) for r in rs)
            if n == 0:
                continue
            v = 100 * np.array([out[r.tag][key][:n] for r in rs])
            x = [c["end_step"] / 1e6 for c in rs[0].chunks[:n]]
            (line,) = ax.plot(x, v.mean(0), label=f"{m} ({len(rs)} seeds)")
            ax.fill_between(x, v.min(0), v.max(0), color=line.get_color(), alpha=0.2, linewidth=0)
        ax.set_title(f"{side} against the scripted {SIDES[1 - SIDES.index(side)]}")
        ax.set_xlabel("env steps (millions)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("win rate, % (mean; band: min-max over seeds)")
    fig.tight_layout()
    p = img / f"{PREFIX}_yardstick.png"
    fig.savefig(p)
    plt.close(fig)
    return {"runs": out, "span_s": span, "total_steps": total_steps, "figures": {"yardstick": str(p)}}


# ---------------------------------------------------------------------------------- stage 5
def best_responses(runs: list[Run], out: Path, steps: int, num_envs: int, matches: int, seed: int, workers: int,
                   report: list[str], recipe: str = "ippo") -> dict[str, Any]:
    br_dir = out / "best_response"
    br_dir.mkdir(parents=True, exist_ok=True)
    exe = Path(sys.executable).with_name("reciperl")
    jobs = []
    for r in runs:
        run_dir = br_dir / r.tag
        if (run_dir / "done").is_file():
            continue
        if run_dir.exists():  # an interrupted attempt: start it again under the same name
            shutil.rmtree(run_dir)
        cmd = [str(exe), "train", recipe, "--env", "reciperl/CombatAttacker-v0", "--steps", str(steps), "--seed", str(r.seed),
               "--set", f"rollout.num_envs={num_envs}", "--set", f"env.opponent={r.path}",
               "--name", r.tag, "--runs-dir", str(br_dir), "--no-progress"]
        jobs.append((r, run_dir, cmd))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    running: list[tuple[Run, Path, subprocess.Popen, float]] = []
    times: dict[str, float] = {}
    while jobs or running:
        while jobs and len(running) < workers:
            r, d, cmd = jobs.pop(0)
            log = open(br_dir / f"{r.tag}.log", "w")  # noqa: SIM115 - closed with the process
            running.append((r, d, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env), time.time()))
        time.sleep(2)
        for item in list(running):
            r, d, proc, t0 = item
            if proc.poll() is not None:
                running.remove(item)
                if proc.returncode != 0:
                    raise SystemExit(f"best response {r.tag} failed; see {br_dir / (r.tag + '.log')}")
                times[r.tag] = time.time() - t0
                (d / "done").write_text(f"{times[r.tag]:.1f}\n")
    rows = {}
    for r in runs:
        d = br_dir / r.tag
        brp = Player(f"BR-{r.tag}", "attacker", steps, "last", f"BR-{r.tag}", str(d), checkpoint=str(d / "checkpoints" / "last.pt"))
        own = players(r, "attacker", last_only=True)[0]
        res = tournament(out / f"br_{r.tag}.json", [brp, own, scripted("attacker")], players(r, "defender", last_only=True),
                         matches, seed)
        w = res.match_results.win_rate()[:, 0]
        rows[r.tag] = {"br": float(w[0]), "own": float(w[1]), "scripted": float(w[2]),
                       "wall_s": float((d / "done").read_text()) if (d / "done").is_file() else float("nan"),
                       "outcomes": res.outcome_totals(rows=[0])}
    report += ["", f"### Best responses to the final defenders ({steps:,} env steps each, {num_envs} envs)", "",
               f"A fresh attacker (the {recipe} recipe) trained against each run's final defender, frozen; then "
               f"{matches} games against it. Attacker win rate, mean ± std over seeds.", "",
               "| defender of | best-response attacker | that run's own final attacker | scripted attacker |", "|---|---|---|---|"]
    for m in METHODS:
        ts = [r.tag for r in runs if r.method == m]
        if ts:
            report.append(f"| {m} | {pct([rows[t]['br'] for t in ts])} | {pct([rows[t]['own'] for t in ts])} | "
                          f"{pct([rows[t]['scripted'] for t in ts])} |")
    return rows


# ---------------------------------------------------------------------------------- stage 4b
def last_quarter(runs: list[Run], out: Path, matches: int, seed: int, report: list[str]) -> dict[str, Any]:
    """The targets of a self-play run in its last quarter of training: decided games between its own
    sides, its defenders against the straight-line script, its attackers against the scripted defenders."""
    rows: dict[str, dict[str, float]] = {}
    for r in runs:
        att, dfn = players(r, "attacker"), players(r, "defender")
        q = max(1, len(att) // 4)
        la, ld = att[-q:], dfn[-q:]
        res = tournament(out / f"lastq_{r.tag}.json", la + [scripted("attacker")],
                         ld + [scripted("defender", n) for n in SCRIPTED_DEFENDERS], matches, seed)
        own = list(range(q))
        vs_script = res.outcome_totals(rows=[q], cols=own)
        games = sum(vs_script.values())
        total = r.chunks[-1]["end_step"] if r.chunks else 0
        late = [m for m in r.metrics if m.get("global_step", 0) > 0.75 * total and "outcome_rate/interception" in m]
        row = {"members": q,
               "decided_training": float(np.mean([m["outcome_rate/interception"] + m["outcome_rate/target_reached"] for m in late]))
               if late else float("nan"),
               "crashes_training": float(np.mean([m["outcome_rate/attacker_crash"] + m["outcome_rate/defender_crash"] for m in late]))
               if late else float("nan"),
               "decided_own": decided(res, rows=own, cols=own),
               "defender_intercepts_script": vs_script["interception"] / games if games else float("nan")}
        for k, name in enumerate(SCRIPTED_DEFENDERS):
            tot = res.outcome_totals(rows=own, cols=[q + k])
            n = sum(tot.values())
            row[f"attacker_beats_{name}"] = (tot["target_reached"] + tot["defender_crash"]) / n if n else float("nan")
            row[f"attacker_hits_{name}"] = tot["target_reached"] / n if n else float("nan")
        rows[r.tag] = row
    names = SCRIPTED_DEFENDERS
    report += ["", "### Last quarter of training: the targets", "",
               f"Decided = interception or target reached; crashes are reported apart. Training: the outcome rates of the "
               f"training games in the last 25 % of the steps (an S-IPPO run's pooled chunks included). Checkpoints: the "
               f"run's last quarter of attacker and defender checkpoints against each other and against the scripts, "
               f"{matches} games per pair; the defender's share of interceptions against the straight-line script, the "
               f"attacker's share of wins (target reached or the defender's crash) against each scripted defender "
               f"(hits alone in brackets).", "",
               "| method | seed | decided (training) | crashes (training) | decided (last-quarter checkpoints) | defender "
               "intercepts the script | " + " | ".join(f"attacker beats {n}" for n in names) + " |",
               "|---|---|---|---|---|---|" + "---|" * len(names)]
    for r in runs:
        o = rows[r.tag]
        report.append(f"| {r.shown} | {r.seed} | {100 * o['decided_training']:.1f} % | {100 * o['crashes_training']:.1f} % | "
                      f"{100 * o['decided_own']:.1f} % | {100 * o['defender_intercepts_script']:.1f} % | "
                      + " | ".join(f"{100 * o[f'attacker_beats_{n}']:.1f} % ({100 * o[f'attacker_hits_{n}']:.1f} %)"
                                   for n in names) + " |")
    for m in METHODS:
        ts = [r.tag for r in runs if r.method == m and not r.label]  # variants are not seeds of one method
        if ts:
            report.append(f"| **{m}, mean ± std** | {len(ts)} seeds | {pct([rows[t]['decided_training'] for t in ts])} | "
                          f"{pct([rows[t]['crashes_training'] for t in ts])} | {pct([rows[t]['decided_own'] for t in ts])} | "
                          f"{pct([rows[t]['defender_intercepts_script'] for t in ts])} | "
                          + " | ".join(pct([rows[t][f'attacker_beats_{n}'] for t in ts]) for n in names) + " |")
    return rows


# ---------------------------------------------------------------------------------- stage 6
def findings(runs: list[Run], within: dict[str, Any], joint: dict[str, Any], window: int,
             report: list[str]) -> dict[str, Any]:
    """The thesis's four findings of chapter 5, per seed and with bootstrap intervals over seeds."""
    by = {m: [r for r in runs if r.method == m] for m in METHODS}
    own, sig, means = within["own"], within["signature"], joint["means"]
    finals = {m: [joint["table"][name]["elo"] for name in joint["final_names"][m]] for m in METHODS}
    rows: list[dict[str, Any]] = []

    def one(name: str, sign: str, per_seed: list[float], a: list[float], b: list[float] | None, unit: str) -> None:
        point, lo, hi = seed_bootstrap(a, b)
        vals = [v for v in per_seed if np.isfinite(v)]
        rows.append({"finding": name, "sign": sign, "k": sum(v > 0 for v in vals), "n": len(vals),
                     "difference": point, "low": lo, "high": hi, "unit": unit, "per_seed": per_seed})

    diff1 = [own[r.tag]["attacker_mean"] - own[r.tag]["defender_mean"] for r in runs]
    one("attackers rated above defenders (own populations, all checkpoints)", "attacker − defender > 0", diff1, diff1,
        None, "Elo")
    diff1j = [means[r.tag]["attacker"] - means[r.tag]["defender"] for r in runs]
    one("attackers rated above defenders (joint pool, sampled checkpoints)", "attacker − defender > 0", diff1j, diff1j,
        None, "Elo")
    pair = min(len(by["IPPO"]), len(by["S-IPPO"]))
    if pair:
        fo = {m: [own[r.tag]["defender_final"] for r in by[m]] for m in METHODS}
        one("S-IPPO's final defender above IPPO's (own populations; thesis 1450 vs 1350)", "S-IPPO − IPPO > 0",
            [fo["S-IPPO"][k] - fo["IPPO"][k] for k in range(pair)], fo["S-IPPO"], fo["IPPO"], "Elo")
        one("S-IPPO's final defender above IPPO's (joint pool)", "S-IPPO − IPPO > 0",
            [finals["S-IPPO"][k] - finals["IPPO"][k] for k in range(pair)], finals["S-IPPO"], finals["IPPO"], "Elo")
    for part, label in (("all", "all defenders"), ("late", "defenders of the second half")):
        d3 = [sig[r.tag][f"{part}/same"] - sig[r.tag][f"{part}/earlier"] for r in by["IPPO"]]
        one(f"IPPO defenders overfit in time ({label}: same-stage minus earlier attackers)", "same − earlier > 0",
            d3, [100 * v for v in d3], None, "points")
    if pair:
        for part, label in (("all", "all defenders"), ("late", "defenders of the second half")):
            e = {m: [sig[r.tag][f"{part}/earlier"] for r in by[m]] for m in METHODS}
            one(f"S-IPPO defenders better against earlier attackers ({label})", "S-IPPO − IPPO > 0",
                [e["S-IPPO"][k] - e["IPPO"][k] for k in range(pair)], [100 * v for v in e["S-IPPO"]],
                [100 * v for v in e["IPPO"]], "points")
    n_ippo, n_sippo = len(by["IPPO"]), len(by["S-IPPO"])
    report += ["", "### The thesis's four findings", "",
               f"{n_ippo} IPPO and {n_sippo} S-IPPO runs; window w = {window} chunks. k of n: seeds (or seed pairs, "
               "matched by index) whose difference has the thesis's sign. Interval: 95 % percentile bootstrap of the "
               "mean difference, seeds resampled with replacement (10,000 resamples; with 4 seeds it is coarse). "
               "Win-rate differences in percentage points. Decided games (interception or target reached): "
               f"{100 * np.nanmean([own[r.tag]['decided'] for r in runs]):.1f} % of the within-run games (mean over runs), "
               f"{100 * joint['decided']:.1f} % of the joint pool's games between learned players.", "",
               "| finding | the thesis's sign | k of n | mean difference | 95 % interval | reproduced |", "|---|---|---|---|---|---|"]
    for f in rows:
        ok = f["n"] > 0 and f["low"] > 0
        verdict = "yes" if ok else ("no (opposite sign)" if f["high"] < 0 else "not shown (interval spans 0)")
        report.append(f"| {f['finding']} | {f['sign']} | {f['k']} of {f['n']} | {f['difference']:+.1f} {f['unit']} | "
                      f"[{f['low']:+.1f}, {f['high']:+.1f}] | {verdict} |")
    return {"window": window, "findings": rows}


# ---------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sources", type=Path, nargs="+",
                   help="sweep directories (runs/sweeps/thesis-selfplay-reduced) and/or self-play run directories")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "selfplay_experiment")
    p.add_argument("--img", type=Path, default=None, help="where the figures go (default: <out>)")
    p.add_argument("--matches", type=int, default=5, help="games per pair within a run and in the joint pool (the thesis: 5)")
    p.add_argument("--every", type=int, default=4, help="joint pool: every K-th checkpoint of each population")
    p.add_argument("--cross-matches", type=int, default=32, help="games per pair in the cross-play of final policies")
    p.add_argument("--permutations", type=int, default=100, help="Elo match orders")
    p.add_argument("--bootstrap", type=int, default=200, help="Bradley-Terry bootstrap resamples")
    p.add_argument("--best-response-steps", type=int, default=0, help="train best-response attackers for N steps (0: skip)")
    p.add_argument("--br-envs", type=int, default=256)
    p.add_argument("--br-recipe", default="ippo", help="the best-response attacker's recipe (e.g. ippo-engage)")
    p.add_argument("--br-matches", type=int, default=256)
    p.add_argument("--workers", type=int, default=2, help="best-response trainings side by side")
    p.add_argument("--seed", type=int, default=0, help="tournament spawn seed")
    p.add_argument("--window", type=int, default=None,
                   help="stage window w in chunks for earlier / same / later (default: 10 %% of the chunks, at least 1)")
    p.add_argument("--prefix", default="selfplay", help="figure file names start with this")
    p.add_argument("--scripted-defenders", nargs="+", default=[SCRIPTED["defender"]],
                   help="scripted defenders in the joint pool and the cross-play (e.g. combat-defender combat-defender-balanced)")
    p.add_argument("--targets-only", action="store_true",
                   help="only the training log and the last quarter's targets, one row per run directory named by it: "
                        "variants of one method and seed side by side (pilots, ablations)")
    a = p.parse_args(argv)
    global PREFIX
    PREFIX = a.prefix
    SCRIPTED_DEFENDERS[:] = a.scripted_defenders
    torch.set_num_threads(1)
    a.out.mkdir(parents=True, exist_ok=True)
    img = a.img or a.out
    img.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    runs = [r for src in a.sources if (src / "runs").is_dir() for r in discover(src)]
    runs += discover_dirs([src for src in a.sources if not (src / "runs").is_dir()])
    runs.sort(key=lambda r: (METHODS.index(r.method), r.seed))
    if a.targets_only:
        for r in runs:
            r.label = r.path.name
    if len({r.tag for r in runs}) < len(runs):
        raise SystemExit("two runs share a method and seed: " + ", ".join(sorted(r.tag for r in runs)))
    unfinished = [r.tag for r in runs if r.status != "done"]
    window = a.window if a.window is not None else max(1, round(0.1 * min(len(r.chunks) for r in runs)))
    report = [f"## Self-play experiment: {len(runs)} runs",
              "", f"Command: `python benchmarks/selfplay_experiment.py {' '.join(sys.argv[1:] if argv is None else argv)}`"]
    if unfinished:
        report.append(f"\n**Not finished:** {', '.join(unfinished)} (their populations so far are used).")
    summary: dict[str, Any] = {"runs": {r.tag: {"run_id": r.run_id, "path": str(r.path), "status": r.status} for r in runs}}
    summary["training"] = training_log(runs, img, report)
    if a.targets_only:
        summary["last_quarter"] = last_quarter(runs, a.out, a.cross_matches, a.seed, report)
        report.append(f"\nAnalysis wall time: {time.perf_counter() - t0:.0f} s.")
        return _write(a.out, report, summary)
    summary["within"] = within_runs(runs, a.out, img, a.matches, a.seed, window, a.permutations, report)
    summary["joint"] = joint_pool(runs, a.out, img, a.every, a.matches, a.seed, a.permutations, a.bootstrap, report)
    summary["cross"] = cross_play(runs, a.out, a.cross_matches, a.seed, report)
    summary["last_quarter"] = last_quarter(runs, a.out, a.cross_matches, a.seed, report)
    summary["findings"] = findings(runs, summary["within"], summary["joint"], window, report)
    if a.best_response_steps:
        summary["best_response"] = best_responses(runs, a.out, a.best_response_steps, a.br_envs, a.br_matches, a.seed,
                                                  a.workers, report, a.br_recipe)
    report.append(f"\nAnalysis wall time: {time.perf_counter() - t0:.0f} s.")
    return _write(a.out, report, summary)


def _write(out: Path, report: list[str], summary: dict[str, Any]) -> int:
    text = "\n".join(report) + "\n"
    (out / "report.md").write_text(text)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
