"""Raw stepping speed of the drone tasks: env-steps/s at N envs with random actions (median of repeats).

    python benchmarks/drone_envs.py --envs 1024 --steps 50 --repeats 5   # the camera case at --camera-envs 128

Multi-agent envs (``combat``: attacker and defender, 2N drones simulated) count one env-step per
env and step, with random actions for every agent.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

import torch  # noqa: E402


def measure(make, n: int, steps: int) -> float:
    env = make(n)
    env.reset(seed=0)
    g = torch.Generator().manual_seed(0)
    agents = getattr(env, "possible_agents", None)  # a multi-agent env takes {agent: actions}
    acts = torch.rand(steps + 10, len(agents or (0,)), n, 4, generator=g) * 2 - 1
    batches = [{a: x[i] for i, a in enumerate(agents)} if agents else x[0] for x in acts]
    for t in range(10):
        env.step(batches[t])
    t0 = time.perf_counter()
    for t in range(10, steps + 10):
        env.step(batches[t])
    return n * steps / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    from reciperl.envs.drones.combat import BatchedCombat
    from reciperl.envs.drones.hover import BatchedHover
    from reciperl.envs.drones.nav import BatchedNav

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=1024)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--camera-envs", type=int, default=128, help="envs for the camera case (80×80 RGB per env)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    cases = {"hover": lambda n: BatchedHover(n), "nav (state)": lambda n: BatchedNav(n, obs="state"),
             "nav (lidar)": lambda n: BatchedNav(n, obs="lidar"), "combat": lambda n: BatchedCombat(n)}
    cases["nav (camera)"] = lambda n: BatchedNav(n, obs="camera")
    envs = {"nav (camera)": a.camera_envs}  # per-case env counts; the other cases run at --envs
    print(f"| task | envs | env-steps/s (median of {a.repeats}) | min | max |\n|---|---|---|---|---|")
    for name, make in cases.items():
        n = envs.get(name, a.envs)
        xs = [measure(make, n, a.steps) for _ in range(a.repeats)]
        print(f"| {name} | {n} | {statistics.median(xs):,.0f} | {min(xs):,.0f} | {max(xs):,.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
