"""Tournament speed: 100 × 100 populations, 5 matches per pair (50,000 combats, the thesis's protocol).

    python benchmarks/tournament_speed.py                       # all scenarios, 1 and 2 threads
    python benchmarks/tournament_speed.py --threads 1 --scenarios random --members 100

The protocol of chapter 5 of "Autonomous Drone Control: A Reinforcement Learning Approach"
(Hansen) rates 100 attacker against 100 defender checkpoints, 5 matches per pair. This benchmark
writes two synthetic populations of ``--members`` policies each with the IPPO architecture (a
256-128 ELU MLP actor on the 35-value global state, Gaussian 4-d action, observation normaliser),
built with ``reciperl.learn.learner.build_model`` from the ``ppo`` recipe with those network
overrides, saved as population checkpoints (``Population.add_checkpoint``) and loaded back by
``play_tournament`` as a real tournament would, and times ``play_tournament`` end to end (loading
included). Scenarios:

- ``random``: random-init members (each its own seed). Their actions are near zero, below the hover
  thrust: both drones sink and crash within ~25 steps, so games are short and the figure is
  dominated by the per-step cost of 200 stacked MLP forwards.
- ``hover``: the same networks with the head's weights zeroed and its bias set to the hover action
  (every member still its own stacked network, so the compute is the same): the drones hold their
  spawn points until the 500-step time-out, the longest a game can last — the worst case for a
  trained population (with head weights merely scaled down, open-loop hover drifts and crashes). Played with ``--hover-matches`` (default 1)
  matches per pair and projected to 5.
- ``scripted``: the scripted attacker against the scripted defender (games of ~74 steps, the
  defender intercepts every time), ``--scripted-games`` games: the env plus the two scripts.

Each run reports games/s, env-steps/s (every env of the batch counts, idle tail envs included) and
the mean game length; the 50,000-game time is the measured one (``random``) or projected from the
measured games/s. Because a trained population's games last between these extremes (~75–500
steps), the table also projects 50,000 games at several mean lengths from the MLP scenarios'
env-steps/s. ``--precision bfloat16`` times the approximate bfloat16 forwards.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

import torch  # noqa: E402

THESIS_GAMES = 100 * 100 * 5


def make_populations(root: Path, members: int, hover: bool, seed: int = 0) -> tuple[Path, Path]:
    """Two populations of ``members`` random-init IPPO-architecture policies (see the module docstring)."""
    import gymnasium as gym
    import numpy as np

    from reciperl.envs.drones.dynamics import QuadrotorParams
    from reciperl.learn.learner import build_model
    from reciperl.policies import policy_spec
    from reciperl.recipe.overrides import to_dict
    from reciperl.recipe.registry import load_recipe
    from reciperl.selfplay.population import Population

    recipe = load_recipe("ppo", {"network.hidden": (256, 128), "network.activation": "elu"})
    obs = gym.spaces.Box(-np.inf, np.inf, (35,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    spec = policy_spec(obs, act, None)
    rd = to_dict(recipe)
    dirs = []
    for s, side in enumerate(("attacker", "defender")):
        d = root / ("hover" if hover else "random") / side / "population"
        dirs.append(d)
        if (d / "population.json").is_file() and len(Population.load(d)) == members:
            continue  # written by an earlier run with --dir
        pop = Population(d, side, "reciperl/Combat-v0")
        for k in range(members):
            torch.manual_seed(seed + 1000 * s + k)
            model = build_model(recipe, obs, act)
            if hover:
                with torch.no_grad():
                    model.actor_head.weight.zero_()
                    model.actor_head.bias.zero_()
                    model.actor_head.bias[0] = QuadrotorParams().hover_action
            state = {"recipe": rd, "env_id": "reciperl/Combat-v0", "seed": seed + k, "policy": spec,
                     "learner": {"model": model.state_dict()}}
            pop.add_checkpoint(state, step=(k + 1) * 10_000)
    return dirs[0], dirs[1]


def run(name: str, attackers: object, defenders: object, matches: int, threads: int, envs: int | None,
        precision: str) -> dict:
    from reciperl.selfplay.tournament import play_tournament

    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    res = play_tournament(attackers, defenders, matches=matches, num_envs=envs, precision=precision)
    wall = time.perf_counter() - t0
    m = res.meta
    games = res.total_games
    play = float(m["play_time_s"])
    rates = res.outcome_rates()
    steps = m["env_steps"] / m["num_envs"]  # loop iterations
    per_step = play / steps
    length = m["game_steps"] / games
    # 50,000 games of this mean length on the same envs: games × length / envs iterations plus about one game of tail
    proj = m["load_time_s"] + per_step * (THESIS_GAMES * length / m["num_envs"] + length)
    row = {"scenario": name, "threads": threads, "precision": precision, "players": f"{len(res.row_names)}x{len(res.col_names)}",
           "matches": matches, "games": games, "envs": m["num_envs"], "wall_s": round(wall, 2), "load_s": m["load_time_s"],
           "play_s": round(play, 2), "games_per_s": round(games / play, 1), "env_steps_per_s": round(m["env_steps"] / play),
           "mean_game_len": round(m["game_steps"] / games, 1),
           "ms_per_step": round(per_step * 1e3, 2),
           "projected_50k_s": round(wall if games == THESIS_GAMES else proj, 1),
           "attacker/defender/draw": f"{rates['attacker_win']:.2f}/{rates['defender_win']:.2f}/{rates['draw']:.2f}"}
    print(json.dumps(row), flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--members", type=int, default=100, help="policies per side (the thesis: 100)")
    ap.add_argument("--matches", type=int, default=5)
    ap.add_argument("--hover-matches", type=int, default=1, help="matches per pair of the 500-step hover scenario")
    ap.add_argument("--scripted-games", type=int, default=20_000)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--envs", type=int, default=None, help="parallel envs (default: play_tournament's)")
    ap.add_argument("--precision", nargs="+", default=["float32"], choices=["float32", "bfloat16"],
                    help="stacked forwards' precision(s); several are timed one after the other")
    ap.add_argument("--scenarios", nargs="+", default=["random", "hover", "scripted"],
                    choices=["random", "hover", "scripted"])
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    ap.add_argument("--dir", default=None, help="write the populations here (reused by later runs) instead of a temp dir")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = a.dir or tmp_dir
        pops = {}
        t0 = time.perf_counter()
        for sc in a.scenarios:
            if sc in ("random", "hover"):
                pops[sc] = make_populations(Path(tmp), a.members, hover=sc == "hover")
        print(f"[setup] populations ready ({len(pops)} × 2 of {a.members}) in {time.perf_counter() - t0:.1f} s; "
              f"load average {os.getloadavg()}", flush=True)
        for th in a.threads:
            for sc in a.scenarios:
                for prec in a.precision if sc != "scripted" else ["float32"]:
                    if sc == "scripted":
                        rows.append(run(sc, "builtin:combat-attacker", "builtin:combat-defender", a.scripted_games, th,
                                        a.envs, prec))
                    else:
                        m = a.matches if sc == "random" else a.hover_matches
                        rows.append(run(sc, str(pops[sc][0]), str(pops[sc][1]), m, th, a.envs, prec))
    print("\n| scenario | threads | precision | players × matches | games | envs | mean game length | games/s | env-steps/s "
          "| ms/step | wall (s) | 50,000 games (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scenario']} | {r['threads']} | {r['precision']} | {r['players']} × {r['matches']} | {r['games']:,} | "
              f"{r['envs']} | {r['mean_game_len']} | {r['games_per_s']:,.0f} | {r['env_steps_per_s']:,} | {r['ms_per_step']} | "
              f"{r['wall_s']} | {r['projected_50k_s']} |")
    print("(50,000 games: measured when the run played them, else projected: loading + ms/step × "
          "(50,000 × mean length / envs + one game of tail))")
    mlp = [r for r in rows if r["scenario"] in ("random", "hover")]
    if mlp:
        print("\nprojected 50,000 games of 200 stacked MLPs by mean game length, at each run's ms/step:")
        for r in mlp:
            envs = r["envs"]
            proj = {L: r["load_s"] + r["ms_per_step"] / 1e3 * (THESIS_GAMES * L / envs + L) for L in (75, 150, 300, 500)}
            print(f"  {r['scenario']:>7} threads={r['threads']} {r['precision']}: "
                  + ", ".join(f"{L} steps → {s:.0f} s" for L, s in proj.items()))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
