"""What the no-lost-work guarantee costs: the per-iteration in-memory snapshot against one iteration.

    python benchmarks/snapshot_cost.py

The runner deep-copies its whole training state at the end of every completed iteration (when the
run has a directory), so an interruption anywhere can write the last completed iteration.
"""

from __future__ import annotations

import copy
import os
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

import torch  # noqa: E402

import reciperl  # noqa: E402,F401
from reciperl.learn.runner import Trainer  # noqa: E402
from reciperl.recipe import load_recipe  # noqa: E402

CASES = [("infoplane-ppo", "CartPole-v1"), ("sb3-ppo", "Hopper-v5"), ("nav-lidar-ppo", "reciperl/NavSpikesLidar-v0")]


def main() -> int:
    torch.set_num_threads(1)
    for name, env in CASES:
        t = Trainer(load_recipe(name), env)
        t0 = time.perf_counter()
        t.iterate()
        it = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(5):
            copy.deepcopy(t.state_dict())
        snap = (time.perf_counter() - t0) / 5
        print(f"{name} on {env}: iteration {it * 1e3:.0f} ms, snapshot {snap * 1e3:.2f} ms ({100 * snap / it:.2f} %)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
