"""Sweep overhead per run and the 2-worker speed-up over running the same runs one after another.

    python benchmarks/sweep_overhead.py --runs 8 --steps 20480

(1) the runs trained one after another in this process with ``reciperl.train`` (1 torch thread);
(2) the same runs as a sweep with 1 worker: (sweep wall − sequential wall) / runs = overhead per run;
(3) the same sweep with 2 workers: sequential wall / sweep wall = speed-up.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

import yaml  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    import reciperl
    from reciperl.experiments import sweep

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=8)
    p.add_argument("--steps", type=int, default=20480)
    a = p.parse_args(argv)
    over = {"rollout": {"num_envs": 8, "steps_per_env": 256}, "lr.lr": 1.0e-3}
    spec = {"name": "overhead", "base": "ppo", "envs": ["CartPole-v1"], "seeds": list(range(a.runs)), "steps": a.steps,
            "eval_episodes": 10, "overrides": over}
    tmp = Path(tempfile.mkdtemp())
    reciperl.train("ppo", env="CartPole-v1", steps=2048, runs_dir=None, eval_episodes=1)  # warm imports
    t0 = time.perf_counter()
    for seed in range(a.runs):
        reciperl.train("ppo", env="CartPole-v1", steps=a.steps, seed=seed, runs_dir=str(tmp / "seq"), eval_episodes=10,
                       overrides=["rollout.num_envs=8", "rollout.steps_per_env=256", "lr.lr=1e-3", "train.torch_threads=1"])
    seq = time.perf_counter() - t0
    walls = {}
    for workers in (1, 2):
        f = tmp / f"w{workers}.yaml"
        f.write_text(yaml.safe_dump({**spec, "name": f"overhead-w{workers}"}))
        t0 = time.perf_counter()
        res = sweep.run(f, workers=workers, root=tmp / "sweeps")
        walls[workers] = time.perf_counter() - t0
        assert res["done"] == a.runs, res
    print(f"Command: `python benchmarks/sweep_overhead.py --runs {a.runs} --steps {a.steps}`\n")
    print("| setting | wall s | per run s |\n|---|---|---|")
    print(f"| sequential, in process | {seq:.1f} | {seq / a.runs:.2f} |")
    for w, t in walls.items():
        print(f"| sweep, {w} worker{'s' if w > 1 else ''} | {t:.1f} | {t / a.runs:.2f} |")
    print(f"\noverhead per run (1 worker vs sequential): {(walls[1] - seq) / a.runs:.2f} s; "
          f"2-worker speed-up over sequential: {seq / walls[2]:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
