"""Batched CartPole twin: raw env-steps/s at N envs, and PPO wall time to a deterministic 500.

    python benchmarks/native_cartpole.py --envs 4096 --steps 200
"""

from __future__ import annotations

import argparse
import os
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

import torch  # noqa: E402


def raw(num_envs: int, steps: int, threads: int, physics_dtype: torch.dtype) -> float:
    from reciperl.envs.native.cartpole import BatchedCartPole

    torch.set_num_threads(threads)
    env = BatchedCartPole(num_envs, physics_dtype=physics_dtype)
    env.reset(seed=0)
    acts = torch.randint(0, 2, (steps, num_envs))
    for t in range(10):
        env.step(acts[t])
    t0 = time.perf_counter()
    for t in range(steps):
        env.step(acts[t])
    return num_envs * steps / (time.perf_counter() - t0)


def ppo_to_500(overrides: list[str], max_steps: int) -> tuple[float, int, float]:
    """Train in chunks of one iteration until a 10-episode deterministic eval reaches 500."""
    from reciperl.learn.runner import Trainer
    from reciperl.recipe import load_recipe

    r = load_recipe("ppo", overrides + [f"train.total_steps={max_steps}"])
    t = Trainer(r, "reciperl/CartPole-v1", seed=0)
    t0 = time.perf_counter()
    ev = {"mean_return": 0.0}
    while t.iteration < t.num_iterations:
        t.learn(stop_after_iterations=2)
        ev = t.evaluate(10)
        if ev["mean_return"] >= 500:
            break
    return time.perf_counter() - t0, t.global_step, ev["mean_return"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, nargs="+", default=[1, 64, 1024, 4096])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    print("| envs | physics | env-steps/s |\n|---|---|---|")
    for n in a.envs:
        for dt in (torch.float64, torch.float32):
            print(f"| {n} | {str(dt).replace('torch.', '')} | {raw(n, a.steps, a.threads, dt):,.0f} |", flush=True)
    cfg = ["rollout.num_envs=64", "rollout.steps_per_env=32", "lr.lr=1e-3", "update.epochs=4", "update.minibatches=4"]
    secs, steps, ret = ppo_to_500(cfg, 300_000)
    print(f"\nPPO ({' '.join(cfg)}): eval {ret:.0f} after {steps:,} steps in {secs:.1f} s wall (evaluation included)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
