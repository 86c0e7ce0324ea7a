"""How much Gaussian action noise the combat task's defender tolerates: interception rates under noise.

    python benchmarks/combat_noise.py --episodes 128 --stds 0 0.01 0.05 0.1 0.2 0.5
    python benchmarks/combat_noise.py --checkpoint runs/<defender-run>     # a trained defender too

Each defender plays ``--episodes`` deterministic-start episodes (evaluation mode, the seed of
``reciperl eval``) against the straight-line attacker script on the body-frame observation. Its
action each step is its own (the script's, or a policy's mean) plus ``N(0, std²)`` per component,
clipped to the action box: the exploration noise of a Gaussian policy with that std. A policy
checkpoint is evaluated with its log std set to log(std) and sampled actions (std 0: its mean).
Printed per (defender, std): the interception rate, the attacker's target-reached rate and the
defender's crash rate.

Why it matters: policy-gradient training samples its actions, so an interception that needs a
precise flight is only ever seen at a small action std; the rate at the training std bounds what a
stochastic rollout can show the learner.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

import torch  # noqa: E402

from reciperl.envs.drones.combat import CombatConfig, make_combat_defender  # noqa: E402
from reciperl.evaluate.evaluation import evaluate_policy  # noqa: E402
from reciperl.experts import builtin_expert  # noqa: E402

SEED = 1_000_003  # reciperl eval's evaluation seed for seed 0


def rates(policy, episodes: int, stochastic: bool = False) -> dict[str, float]:  # noqa: ANN001
    env = make_combat_defender(min(64, episodes), config=CombatConfig(observation="egocentric", randomize_episode_start=False),
                               opponent="builtin:combat-attacker")
    m = evaluate_policy(policy, env, episodes, SEED, deterministic=not stochastic)["metrics"]
    return {k: m[f"outcome/{k}"] for k in ("interception", "target_reached", "defender_crash")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=128)
    p.add_argument("--stds", type=float, nargs="+", default=[0.0, 0.01, 0.05, 0.1, 0.2, 0.5])
    p.add_argument("--checkpoint", action="append", default=[], help="a defender run or checkpoint (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="the noise generator's seed")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    print("| defender | action std | interception | target reached | defender crash |")
    print("|---|---|---|---|---|")
    for name in ("combat-defender", "combat-defender-balanced"):
        expert = builtin_expert(name)
        for std in a.stds:
            g = torch.Generator().manual_seed(a.seed)

            def noisy(obs: torch.Tensor, std: float = std) -> torch.Tensor:
                act = expert(obs)
                return (act + std * torch.randn(act.shape, generator=g)).clamp(-1, 1) if std > 0 else act

            r = rates(noisy, a.episodes)
            print(f"| {name} | {std:g} | {r['interception']:.3f} | {r['target_reached']:.3f} | {r['defender_crash']:.3f} |")
    from reciperl.policies import load

    for ck in a.checkpoint:
        model = load(ck).model
        for std in a.stds:
            torch.manual_seed(a.seed)
            if std > 0:
                with torch.no_grad():
                    model.log_std.fill_(math.log(std))
            r = rates(model, a.episodes, stochastic=std > 0)
            print(f"| {ck} | {std:g} | {r['interception']:.3f} | {r['target_reached']:.3f} | {r['defender_crash']:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
