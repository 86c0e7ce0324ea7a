"""Speed of the imitation loop: BC fitting throughput, and what a DAgger round costs beyond its env steps.

    python benchmarks/imitation_speed.py            # CartPole twin, 64-64 tanh policy, one torch thread

(1) ``fit`` samples/s (minibatch gradient steps over a fixed dataset of LQR labels) at two batch
sizes. (2) One DAgger round on ``reciperl/CartPole-v1`` with N envs (beta = 0.5: expert query,
learner forward, Bernoulli mixing and recording every step) against the same number of bare
``env.step`` calls with precomputed actions; the difference is the round's overhead.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "benchmarks"]
sys.path.insert(0, str(ROOT))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--samples", type=int, default=20000)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    import gymnasium as gym
    import numpy as np
    import torch

    from reciperl.envs.registry import make_vec_env
    from reciperl.experts.lqr import CartPoleLQR
    from reciperl.imitation.collect import collect_round
    from reciperl.imitation.fit import fit
    from reciperl.learn.learner import Learner
    from reciperl.optim.factory import make_optimizer
    from reciperl.recipe import load_recipe

    torch.set_num_threads(1)
    lqr = CartPoleLQR()
    env = make_vec_env("reciperl/CartPole-v1", 8)
    data, _ = collect_round(env, lqr, None, 1.0, 100, torch.Generator(), label_budget=a.samples)
    print(f"| measurement | value |\n|---|---|")
    for bs in (64, 256):
        r = load_recipe("bc", [f"imitation.batch_size={bs}", "imitation.epochs=5", "imitation.patience=0", "imitation.val_fraction=0"])
        best = 0.0
        for _ in range(a.repeats):
            torch.manual_seed(0)
            L = Learner(r, gym.spaces.Box(-np.inf, np.inf, (4,), np.float32), gym.spaces.Discrete(2), 1)
            opt = make_optimizer("adam", [L.state.policy_flat.param], r.lr.lr, 1e-8)
            res = fit(L.model, L.state.policy_flat, opt, data.obs, data.expert_actions, data.episode, r.imitation, torch.Generator())
            best = max(best, res.samples_per_s)
        print(f"| BC fit, batch {bs} | {best:,.0f} samples/s |")

    r = load_recipe("dagger")
    torch.manual_seed(0)
    L = Learner(r, gym.spaces.Box(-np.inf, np.inf, (4,), np.float32), gym.spaces.Discrete(2), a.envs)
    model, g = L.model, torch.Generator().manual_seed(0)
    learner = lambda obs: model.dist.sample(model.dist_params(obs), g)  # noqa: E731
    env = make_vec_env("reciperl/CartPole-v1", a.envs)
    t_round, steps = float("inf"), 0
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        d, st = collect_round(env, lqr, learner, 0.5, 1, g, seed=1)
        t_round, steps = min(t_round, time.perf_counter() - t0), st.steps
    acts = torch.randint(0, 2, (steps, a.envs), generator=torch.Generator().manual_seed(0))
    t_env = float("inf")
    for _ in range(a.repeats):
        env.evaluation = True
        env.reset(seed=1)
        t0 = time.perf_counter()
        with torch.no_grad():
            for t in range(steps):
                env.step(acts[t])
        t_env = min(t_env, time.perf_counter() - t0)
    print(f"| DAgger round, {a.envs} envs, {steps} steps ({len(d):,} labels) | {t_round * 1e3:.1f} ms |")
    print(f"| the same steps of bare env.step | {t_env * 1e3:.1f} ms |")
    print(f"| overhead beyond the env steps | {(t_round - t_env) / steps * 1e6:.0f} µs per step ({t_round / t_env:.2f}× the env alone) |")


if __name__ == "__main__":
    main()
