"""What the second learner of a self-play run costs, and the floor its arithmetic puts under that cost.

Two runs of one recipe (default ``ippo``, 256 envs x 16 steps, one torch thread), in one process, one
after the other, each for ``--iterations`` policy iterations after one warm-up iteration:

- **one learner**: the attacker learns on ``reciperl/CombatAttacker-v0`` against the scripted pursuit
  defender (``env.opponent=builtin:combat-defender``);
- **two learners**: IPPO self-play on ``reciperl/Combat-v0`` (both sides learn), one after the other
  (``multiagent.fuse_learners=never``, the CPU's default);
- **two learners, fused**: the same with ``multiagent.fuse_learners=always``: both sides' rollout
  forwards and minibatch updates as one stacked computation (:mod:`reciperl.nn.fused`).

For each: env steps per second, seconds per iteration spent collecting (env, policy forwards, the
scripted opponent) and updating. Then the update's arithmetic: the multiply-accumulates of one
learner's update (forward and backward of actor and critic over every epoch's samples, counted
from the layer shapes: backward = 2 x forward), the rate this CPU reached on them, and the best
ratio ``two learners / one learner`` any scheme that runs the second learner's update at that rate
could reach if everything else about the second learner were free, and the same at the CPU's
one-thread matmul peak (one 1024 x 1024 product)::

    best ratio = t_one / (t_one + t_update)        best ratio at peak = t_one / (t_one + MACs / peak)

Batching the two learners into one computation (stacked weights, one bmm per layer) removes
per-operation overhead, not arithmetic; on a CPU whose update is arithmetic-bound this bound is
what the second learner costs at least, and the fused row measures how close to it fusing gets. On a
GPU, where small updates are launch-bound, fusing is what removes that cost. Usage::

    python benchmarks/second_learner.py --iterations 20
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
# this folder's profile.py would shadow the standard library's (torch imports cProfile)
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "benchmarks"]
sys.path.insert(0, str(ROOT))


def update_macs(learner: Any) -> float:
    """Multiply-accumulates of one update of ``learner``: every Linear layer of actor and critic, forward and
    backward (2x forward), over the samples of every epoch (the separate value optimiser's epochs for the critic)."""
    r, m = learner.recipe, learner.model
    batch = learner.batch_size

    def linear_macs(modules: list[torch.nn.Module]) -> int:
        return sum(x.in_features * x.out_features for mod in modules for x in mod.modules() if isinstance(x, torch.nn.Linear))

    actor, critic = linear_macs(m.policy_modules()), linear_macs(m.value_modules())
    policy_passes = r.update.epochs * batch
    value_passes = policy_passes if r.value.optimizer == "joint" else r.value.epochs * batch
    # the closing full-batch KL forward of the actor, and the rollout's one batched forward of both
    extra = batch * (actor + actor + critic)
    return float(3 * (actor * policy_passes + critic * value_passes) + extra)


def peak_gmac_per_s(n: int = 1024, repeats: int = 20) -> float:
    """This CPU's float32 matmul rate on one large square product (the best of ``repeats``), GMAC/s."""
    x, y = torch.randn(n, n), torch.randn(n, n)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.mm(x, y)
        best = min(best, time.perf_counter() - t0)
    return n ** 3 / best / 1e9


def timed(run: Any, iterations: int) -> dict[str, float]:
    """Mean seconds per iteration (collect, update) and env steps/s over ``iterations`` after one warm-up."""
    run.iterate()
    rows = [run.iterate() for _ in range(iterations)]
    collect = float(np.mean([s["time/rollout_s"] for s in rows]))
    upd = float(np.mean([s["time/update_s"] for s in rows]))
    return {"collect_s": collect, "update_s": upd, "iteration_s": collect + upd,
            "sps": run.batch_size / (collect + upd)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recipe", default="ippo")
    p.add_argument("--envs", type=int, default=256)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    from reciperl.learn.runner import Trainer
    from reciperl.recipe.registry import load_recipe
    from reciperl.selfplay.runner import SelfPlayRunner

    sets = [f"rollout.num_envs={a.envs}", "multiagent.eval_episodes=0", "multiagent.chunk_steps=100000000"]
    r_sp = load_recipe(a.recipe, sets)
    r_one = load_recipe(a.recipe, sets + ["env.opponent=builtin:combat-defender"])
    single = Trainer(r_one, "reciperl/CombatAttacker-v0", seed=0)
    torch.set_num_threads(a.threads)  # the trainer set the recipe's
    one = timed(single, a.iterations)
    learner = single.learner
    sp = SelfPlayRunner(load_recipe(a.recipe, sets + ["multiagent.fuse_learners=never"]), seed=0)
    torch.set_num_threads(a.threads)
    two = timed(sp, a.iterations)
    sp_fused = SelfPlayRunner(load_recipe(a.recipe, sets + ["multiagent.fuse_learners=always"]), seed=0)
    torch.set_num_threads(a.threads)
    fused = timed(sp_fused, a.iterations)
    macs = update_macs(learner)
    rate = macs / one["update_s"]
    best = one["iteration_s"] / (one["iteration_s"] + one["update_s"])
    peak = peak_gmac_per_s()
    best_peak = one["iteration_s"] / (one["iteration_s"] + macs / (peak * 1e9))
    out = {"recipe": a.recipe, "envs": a.envs, "threads": a.threads, "iterations": a.iterations,
           "one_learner": one, "two_learners": two, "ratio": two["sps"] / one["sps"],
           "two_learners_fused": fused, "fused_ratio": fused["sps"] / one["sps"],
           "update_gmac": macs / 1e9, "update_gmac_per_s": rate / 1e9, "best_ratio_at_this_rate": best,
           "peak_gmac_per_s": peak, "best_ratio_at_peak": best_peak}
    print(f"| run | env steps/s | collect s/iter | update s/iter |\n|---|---|---|---|\n"
          f"| one learner vs the scripted defender | {one['sps']:,.0f} | {one['collect_s']:.3f} | {one['update_s']:.3f} |\n"
          f"| two learners (self-play) | {two['sps']:,.0f} | {two['collect_s']:.3f} | {two['update_s']:.3f} |\n"
          f"| two learners, fused | {fused['sps']:,.0f} | {fused['collect_s']:.3f} | {fused['update_s']:.3f} |\n\n"
          f"two / one = {out['ratio']:.2f}, fused / one = {out['fused_ratio']:.2f}; one update = {macs / 1e9:.2f} GMAC at {rate / 1e9:.1f} GMAC/s; best ratio "
          f"with the second update at that rate and nothing else = {best:.2f}; this CPU's one-thread matmul peak = "
          f"{peak:.1f} GMAC/s, the best ratio with the second update at that peak = {best_peak:.2f}")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
