"""Discounted returns of idealised flights across the spike field: when crashing pays.

    python benchmarks/nav_gamble.py [--gamma 0.99] [--penalties -10 -30 -50 -100] [--progress 0 1]

A straight flight from the start (``d0`` = 8.2 m from the goal, the mean start distance) toward the goal
at constant speed ``v``, then a hover on the goal, scored with the navigation env's distance terms
(``NavConfig``'s ``15 (1 − tanh(d / 5)) + 15 (1 − tanh(d / 0.8))`` per second), its progress term
``w (d(t−1) − d(t))`` and its crash penalty, discounted by γ per 50-Hz step over the 500-step
episode. The velocity and rate penalties are left out (a few hundredths per step at these speeds).
Four behaviours: a fast flight (2 m/s) that arrives, the same flight crashing mid-field (step 100,
x ≈ 0), a 50/50 gamble between the two, and a careful flight at half the speed that never crashes.
When the gamble is worth more than the careful flight, a policy that crashes half its flights is
what the reward asks for.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))


def flight_value(speed: float, gamma: float, penalty: float, progress: float, crash_at: int | None = None,
                 d0: float = 8.2) -> float:
    """The discounted return of the idealised flight (module docstring); ``crash_at``: the step it crashes on."""
    from reciperl.envs.drones.nav import NavConfig

    c, dt = NavConfig(), 0.02
    steps = math.ceil(c.episode_length_s / dt)

    def distance_terms(d: float) -> float:
        return (c.distance_to_goal_reward_scale * (1 - math.tanh(d / c.distance_scale))
                + c.near_distance_reward_scale * (1 - math.tanh(d / c.near_distance_scale))) * dt

    total, d_prev = 0.0, d0
    for t in range(steps):
        if crash_at is not None and t == crash_at:
            return total + gamma**t * penalty
        d = max(d0 - speed * dt * (t + 1), 0.0)
        total += gamma**t * (distance_terms(d) + progress * (d_prev - d))
        d_prev = d
    return total


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--penalties", type=float, nargs="+", default=[-10.0, -30.0, -50.0, -100.0])
    p.add_argument("--progress", type=float, nargs="+", default=[0.0, 1.0])
    a = p.parse_args(argv)
    print(f"γ = {a.gamma}\n\n| progress w | crash penalty | fast, arrives | fast, crashes mid-field | 50/50 gamble "
          "| careful (1 m/s) | hover at the start |\n|---|---|---|---|---|---|---|")
    for w in a.progress:
        for pen in a.penalties:
            fast, crash = (flight_value(2.0, a.gamma, pen, w), flight_value(2.0, a.gamma, pen, w, crash_at=100))
            careful, hover = flight_value(1.0, a.gamma, pen, w), flight_value(0.0, a.gamma, pen, w)
            print(f"| {w:g} | {pen:g} | {fast:.2f} | {crash:.2f} | {(fast + crash) / 2:.2f} | {careful:.2f} | {hover:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
