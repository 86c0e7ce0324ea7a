"""Balance of the 1-vs-1 combat task (Task B): outcome rates and returns of scripted and random sides.

    python benchmarks/combat_balance.py --envs 1024 --episodes 2000

Each matchup (attacker player vs defender player) plays ``--episodes`` whole episodes in
evaluation mode (no random episode start): ``ceil(episodes / envs)`` rounds, each a fresh reset of
``--envs`` parallel combats seeded ``seed + round`` (so every matchup and rule meets the same
spawns), of which every env contributes its **first** episode only (taking later episodes of the
same batch would over-count the short ones). Players:

- ``scripted``: ``attacker_controller`` (straight at the target) / ``defender_controller``
  (pursuit matching the attacker's velocity);
- ``random``: actions uniform in [−1, 1]⁴ every step;
- ``cut thrust``: a0 = −1 (no thrust), no moments: the drone falls and crashes;
- ``hover``: the hover action, no moments: the drone stays where it spawned.

Printed per matchup: the outcome rates (interception, target reached, attacker's lone crash,
defender's lone crash, both crash (a draw), time-out (a draw)), each side's mean episode return and
the mean episode length in steps. ``--crash-rule`` picks the reward rule: ``loss`` (the default,
``crash_counts_as_loss=True``: a lone crasher gets the loss −300 and the crash −10), ``crash-only``
(the old rule: −10 only), or ``both`` (two tables). The outcome rates do not depend on the rule (the
scripts do not read rewards); only the returns do.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from typing import Callable

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

import torch  # noqa: E402
from torch import Tensor  # noqa: E402

Player = Callable[[Tensor, torch.Generator], Tensor]

OUTCOME_COLUMNS = ("interception", "target_reached", "attacker_crash", "defender_crash", "both_crash", "draw_timeout")


def players(side: str) -> dict[str, Player]:
    from reciperl.envs.drones.combat import attacker_controller, defender_controller
    from reciperl.envs.drones.dynamics import QuadrotorParams

    hover = QuadrotorParams().hover_action
    script = attacker_controller if side == "attacker" else defender_controller

    def const(a0: float) -> Player:
        def act(obs: Tensor, g: torch.Generator) -> Tensor:
            a = torch.zeros(obs.shape[0], 4)
            a[:, 0] = a0
            return a
        return act

    return {
        "scripted": lambda obs, g: script(obs),
        "random": lambda obs, g: torch.rand(obs.shape[0], 4, generator=g) * 2 - 1,
        "cut thrust": const(-1.0),
        "hover": const(hover),
    }


#: (attacker player, defender player)
MATCHUPS: tuple[tuple[str, str], ...] = (
    ("scripted", "scripted"),
    ("random", "scripted"),
    ("scripted", "random"),
    ("random", "random"),
    ("scripted", "cut thrust"),
    ("scripted", "hover"),
)


def play(attacker: Player, defender: Player, envs: int, episodes: int, seed: int, crash_counts_as_loss: bool,
         observation: str) -> dict[str, float]:
    from reciperl.envs.drones.combat import OUTCOMES, BatchedCombat, CombatConfig

    cfg = CombatConfig(randomize_episode_start=False, crash_counts_as_loss=crash_counts_as_loss, observation=observation)
    env = BatchedCombat(envs, config=cfg)
    env.evaluation = True
    g = torch.Generator().manual_seed(seed)
    outcome, ret_a, ret_d, length = [], [], [], []
    for r in range(math.ceil(episodes / envs)):
        obs = env.reset(seed=seed + r)
        first = torch.zeros(envs, dtype=torch.bool)  # the env's first episode has ended
        out = torch.full((envs,), -1, dtype=torch.long)
        ra, rd = torch.zeros(envs, dtype=torch.float64), torch.zeros(envs, dtype=torch.float64)
        ln = torch.zeros(envs, dtype=torch.long)
        while not first.all():
            obs, _, _, _, info = env.step({"attacker": attacker(obs["attacker"], g), "defender": defender(obs["defender"], g)})
            if info:
                new = info["done"] & ~first
                out = torch.where(new, info["outcome"], out)
                ra = torch.where(new, info["episode_return"]["attacker"], ra)
                rd = torch.where(new, info["episode_return"]["defender"], rd)
                ln = torch.where(new, info["episode_length"], ln)
                first |= info["done"]
        outcome.append(out)
        ret_a.append(ra)
        ret_d.append(rd)
        length.append(ln)
    out = torch.cat(outcome)[:episodes]
    res = {name: float((out == code).double().mean()) for code, name in enumerate(OUTCOMES)}
    res["return_attacker"] = float(torch.cat(ret_a)[:episodes].mean())
    res["return_defender"] = float(torch.cat(ret_d)[:episodes].mean())
    res["length"] = float(torch.cat(length)[:episodes].double().mean())
    res["episodes"] = float(out.numel())
    return res


def table(rows: list[tuple[str, str, dict[str, float]]], title: str) -> str:
    head = ("| attacker | defender | episodes | interception | target reached | attacker crash | defender crash "
            "| both crash (draw) | time-out (draw) | attacker return | defender return | length (steps) |")
    lines = [f"**{title}**", "", head, "|" + "---|" * 12]
    for a, d, r in rows:
        rates = " | ".join(f"{100 * r[c]:.1f} %" for c in OUTCOME_COLUMNS)
        lines.append(f"| {a} | {d} | {int(r['episodes'])} | {rates} | {r['return_attacker']:.1f} | "
                     f"{r['return_defender']:.1f} | {r['length']:.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=1024, help="parallel combats per round")
    p.add_argument("--episodes", type=int, default=2000, help="whole episodes per matchup")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--observation", choices=("state", "egocentric"), default="state",
                   help="the env's observation mode (the scripts read either)")
    p.add_argument("--crash-rule", choices=("loss", "crash-only", "both"), default="both",
                   help="loss: a lone crash is also a loss (the default rule); crash-only: the old −10-only rule")
    a = p.parse_args(argv)
    if a.envs < 1 or a.episodes < 1:
        p.error("--envs and --episodes must be positive")
    torch.set_num_threads(a.threads)
    rules = {"loss": (True,), "crash-only": (False,), "both": (True, False)}[a.crash_rule]
    att, dfn = players("attacker"), players("defender")
    t0 = time.perf_counter()
    for rule in rules:
        rows = []
        for pa, pd in MATCHUPS:
            rows.append((pa, pd, play(att[pa], dfn[pd], a.envs, a.episodes, a.seed, rule, a.observation)))
        name = ("crash_counts_as_loss=True (default): a lone crasher gets −300 − 10" if rule
                else "crash_counts_as_loss=False (old rule): a crasher gets −10 only")
        print(table(rows, f"{name}; {a.episodes} episodes per matchup, {a.envs} envs, evaluation mode, seed {a.seed}"))
        print(flush=True)
    print(f"({time.perf_counter() - t0:.1f} s, {a.threads} thread(s), observation={a.observation})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
