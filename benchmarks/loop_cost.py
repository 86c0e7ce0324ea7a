"""Wall time of self-play and DAgger training, for comparing two checkouts of the library side by side.

Times ``SelfPlayRunner(...).learn()`` (IPPO on the combat task, 256 envs x 16 steps, 1.6e5 env steps,
chunks of 4.1e4 steps, yardsticks off) and ``ImitationRun(...).learn()`` (DAgger from the LQR on the
batched CartPole twin, 8 envs, 6 rounds, 30 epochs per fit), each in a fresh process, one torch thread.
Both APIs exist before and after the one-loop refactor, so one call times both checkouts, alternating::

    python benchmarks/loop_cost.py --checkouts /path/to/old /path/to/new --repeat 3
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

CASE = r'''
import json, sys, time, torch
torch.set_num_threads(1)
from reciperl.recipe.registry import load_recipe
case = sys.argv[1]
if case == "selfplay":
    from reciperl.selfplay.runner import SelfPlayRunner
    r = load_recipe("ippo", ["rollout.num_envs=256", "rollout.steps_per_env=16", "multiagent.chunk_steps=40960",
                             "multiagent.eval_episodes=0", "train.total_steps=163840"])
    run = SelfPlayRunner(r, seed=0)
else:
    from reciperl.experts.lqr import CartPoleLQR
    from reciperl.imitation.run import ImitationRun
    r = load_recipe("dagger", ["rollout.num_envs=8", "imitation.rounds=5", "imitation.epochs=30", "imitation.eval_episodes=4"])
    run = ImitationRun(r, "reciperl/CartPole-v1", CartPoleLQR(), seed=0)
t0 = time.perf_counter()
run.learn()
print(json.dumps({"case": case, "seconds": time.perf_counter() - t0}))
'''


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkouts", nargs="+", type=Path, required=True, help="library checkouts (put first on PYTHONPATH)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON")
    a = p.parse_args(argv)
    rows: dict[str, dict[str, list[float]]] = {str(c): {"selfplay": [], "dagger": []} for c in a.checkouts}
    for _ in range(a.repeat):
        for case in ("selfplay", "dagger"):
            for c in a.checkouts:  # alternate checkouts so that machine load falls on both alike
                env = {**os.environ, "PYTHONPATH": str(c.resolve())}
                out = subprocess.run([sys.executable, "-c", CASE, case], env=env, capture_output=True, text=True, check=True)
                rows[str(c)][case].append(json.loads(out.stdout.strip().splitlines()[-1])["seconds"])
    for c, r in rows.items():
        print(c, {k: f"{min(v):.2f} s (min of {len(v)}; all {', '.join(f'{x:.2f}' for x in v)})" for k, v in r.items()})
    if a.out is not None:
        a.out.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
