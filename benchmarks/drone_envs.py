"""Raw stepping speed of the drone tasks: env-steps/s at N envs with random actions (median of repeats).

    python benchmarks/drone_envs.py --envs 1024 --steps 50 --repeats 5   # the camera case at --camera-envs 128
    python benchmarks/drone_envs.py --compile   # then again with the configs' compile=True

Multi-agent envs (``combat``: attacker and defender, 2N drones simulated) count one env-step per
env and step, with random actions for every agent.

``--compile`` prints a second table with ``compile=True`` (``torch.compile`` of each env's per-step
computation) for the hover, nav (privileged), nav (lidar) and combat cases, right after the eager one in the
same process. The compile happens in a first step outside the timing (a warm-up env per case; the timed
envs then find the compiled code cached) and is reported in its own column.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import replace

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


def warm_up(make, n: int) -> float:
    """Seconds of an env's first steps (the compile, when compiling); later envs of the same shape reuse it."""
    env = make(n)
    env.reset(seed=0)
    agents = getattr(env, "possible_agents", None)
    t0 = time.perf_counter()
    for _ in range(2):
        a = torch.rand(n, 4) * 2 - 1
        env.step({k: a for k in agents} if agents else a)
    return time.perf_counter() - t0


def cases(compile: bool = False) -> dict:
    from reciperl.envs.drones.combat import BatchedCombat, CombatConfig
    from reciperl.envs.drones.hover import BatchedHover, HoverConfig
    from reciperl.envs.drones.nav import BatchedNav, NavConfig

    h, nv, cb = (replace(c(), compile=compile) for c in (HoverConfig, NavConfig, CombatConfig))
    out = {"hover": lambda n: BatchedHover(n, config=h), "nav (privileged)": lambda n: BatchedNav(n, obs="privileged", config=nv),
           "nav (lidar)": lambda n: BatchedNav(n, obs="lidar", config=nv), "combat": lambda n: BatchedCombat(n, config=cb)}
    if not compile:
        out["nav (camera)"] = lambda n: BatchedNav(n, obs="camera")
    return out


def table(a: argparse.Namespace, compile: bool) -> None:
    envs = {"nav (camera)": a.camera_envs}  # per-case env counts; the other cases run at --envs
    title = "compiled (compile=True)" if compile else "eager"
    print(f"\n{title}, {a.threads} thread(s)\n")
    extra, rule = (" compile s |", "---|") if compile else ("", "")
    print(f"| task | envs | env-steps/s (median of {a.repeats}) | min | max |{extra}\n|---|---|---|---|---|{rule}")
    for name, make in cases(compile).items():
        n = envs.get(name, a.envs)
        c = f" {warm_up(make, n):.1f} |" if compile else ""
        xs = [measure(make, n, a.steps) for _ in range(a.repeats)]
        print(f"| {name} | {n} | {statistics.median(xs):,.0f} | {min(xs):,.0f} | {max(xs):,.0f} |{c}", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=1024)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--camera-envs", type=int, default=128, help="envs for the camera case (80×80 RGB per env)")
    p.add_argument("--compile", action="store_true", help="also time compile=True (hover, nav state/lidar, combat)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    table(a, compile=False)
    if a.compile:
        table(a, compile=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
