"""Torch intra-op threads: 1 vs 2 on this machine, idle and with the other core busy.

    python benchmarks/threads.py --steps 20480

Trains the same recipe with ``train.torch_threads`` 1 and 2, first on an idle machine, then while
a busy-loop process occupies one core (as a second run, a helper, or the OS would); reports wall
time per setting. This is the measurement behind the default ``train.torch_threads = 1``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))


def _burn(stop) -> None:  # noqa: ANN001 - an mp.Event
    x = 0
    while not stop.is_set():
        x += 1


def _time(recipe: str, env: str, steps: int, threads: int) -> float:
    import reciperl

    t0 = time.perf_counter()
    reciperl.train(recipe, env=env, steps=steps, runs_dir=None, eval_episodes=1, overrides=[f"train.torch_threads={threads}"])
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20480)
    p.add_argument("--cases", nargs="+", default=["infoplane-ppo:CartPole-v1", "ppo:CartPole-v1", "sb3-ppo:Hopper-v5"])
    a = p.parse_args(argv)
    rows = []
    _time("infoplane-ppo", "CartPole-v1", 2048, 1)  # warm-up: imports and first-call costs stay out of the table
    for case in a.cases:
        recipe, env = case.split(":")
        for load in ("idle", "one core busy"):
            stop = mp.Event()
            burner = mp.Process(target=_burn, args=(stop,)) if load != "idle" else None
            if burner:
                burner.start()
            try:
                t1, t2 = _time(recipe, env, a.steps, 1), _time(recipe, env, a.steps, 2)
            finally:
                if burner:
                    stop.set()
                    burner.join()
            rows.append((recipe, env, load, t1, t2))
            print(f"{recipe} {env} {load}: 1 thread {t1:.1f} s, 2 threads {t2:.1f} s", flush=True)
    print(f"\nCommand: `python benchmarks/threads.py --steps {a.steps}`\n")
    print("| recipe | env | machine | 1 thread s | 2 threads s | 2 / 1 |\n|---|---|---|---|---|---|")
    for r, e, l, t1, t2 in rows:
        print(f"| {r} | {e} | {l} | {t1:.1f} | {t2:.1f} | {t2 / t1:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
