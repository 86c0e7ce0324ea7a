"""Data-parallel speed: 2 ranks x 1 thread against 1 process x 1 thread and 1 process x 2 threads.

Back to back in one call, for each case: the same run three ways (``reciperl train`` / ``reciperl
selfplay`` in one process with ``train.torch_threads`` 1 and 2, then ``torchrun --standalone
--nproc_per_node 2`` with 1 thread per rank). The figure is the median of the runs' ``charts/sps``
(env steps of all ranks per second of rollout + update, rank 0's log) over every iteration but the
first; start-up, chunk ends and the final evaluation are left out. Cases:

- ``hover``: ``isaaclab-quadcopter-ppo`` on ``reciperl/QuadcopterHover-v0``, 4096 envs x 24 steps;
- ``selfplay``: ``ippo`` on ``reciperl/Combat-v0``, 1024 envs x 16 steps (one chunk, no yardstick).

Usage (on an otherwise idle machine; two ranks need two free cores)::

    python benchmarks/data_parallel.py --iterations 6
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "hover": (["train", "isaaclab-quadcopter-ppo", "--env", "reciperl/QuadcopterHover-v0"], 4096, 24,
              ["train.eval_episodes=1"]),
    "selfplay": (["selfplay", "ippo", "--env", "reciperl/Combat-v0"], 1024, 16,
                 ["multiagent.eval_episodes=0", "multiagent.chunk_steps=1000000000"]),
}


def median_sps(run_dir: Path) -> float:
    with open(run_dir / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("charts/sps")]
    values = [float(r["charts/sps"]) for r in rows[1:]] or [float(r["charts/sps"]) for r in rows]
    return statistics.median(values)


def run(case: str, how: str, iterations: int, out: Path) -> float:
    cmd, envs, steps, sets = CASES[case]
    threads = 2 if how == "1 process x 2 threads" else 1
    name = f"{case}-{how.replace(' ', '')}"
    args = [*cmd, "--steps", str(envs * steps * iterations), "--name", name, "--runs-dir", str(out), "--no-progress",
            "--set", f"rollout.num_envs={envs}", "--set", f"rollout.steps_per_env={steps}",
            "--set", f"train.torch_threads={threads}", *sum((["--set", s] for s in sets), [])]
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"] \
        if how.startswith("2 ranks") else [sys.executable]
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    subprocess.run([*launcher, "-m", "reciperl", *args], check=True, env=env, cwd=str(ROOT),
                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return median_sps(out / name)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=6)
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    a = p.parse_args(argv)
    hows = ("1 process x 1 thread", "1 process x 2 threads", "2 ranks x 1 thread")
    print("| case | " + " | ".join(hows) + " | 2 ranks / 1 x 1 | 2 ranks / 1 x 2 |\n|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for case in a.cases:
            sps = {h: run(case, h, a.iterations, Path(tmp)) for h in hows}
            print(f"| {case} | " + " | ".join(f"{sps[h]:,.0f}" for h in hows)
                  + f" | {sps[hows[2]] / sps[hows[0]]:.2f} | {sps[hows[2]] / sps[hows[1]]:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
