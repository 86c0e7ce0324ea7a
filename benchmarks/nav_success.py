"""Deterministic success and crash rates of trained LiDAR-navigation runs on fresh spike fields.

    python benchmarks/nav_success.py RUN [RUN ...] --episodes 256 --seed 12345 [--env-set terrain_seed=7]

Each run's final checkpoint (``CheckpointPolicy``: the Gaussian mean, frozen normaliser) flies one
whole episode in each of ``--episodes`` parallel envs of the navigation id it was trained on
(``reciperl/NavSpikesLidar-v0``, the privileged ``reciperl/NavSpikes-v0`` of a distillation teacher, or
``reciperl/NavSpikesDistill-v0`` of its LiDAR student; ``--env ID`` flies another one) in evaluation
mode: no random episode start; new spikes, start and goal per env; the run's own ``env:`` options. Success = within the success
radius at some step without a crash (``episode/success``). Also prints quantiles of the closest
approach to the goal, which tell a policy that stops short from one that crashes, and what the
crashes were (from the last observation's world position, in the observations that hold one): into a
spike, the ground (z < z_min), the ceiling (z > z_max) or out of the arena's xy box, each as a share
of all episodes, with the median x of the crashes (the spike field spans x ∈ spike_x, the goal is at
goal_x).

``--env-set KEY=VALUE`` overrides one of the run's env options for the evaluation, e.g. a run trained on
``terrain=fixed`` flies its own fields as trained (env ``i`` of the evaluation gets training env ``i``'s
field) and unseen ones with ``--env-set terrain_seed=N`` for another ``N``, or ``--env-set
terrain=per_episode``.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

import torch  # noqa: E402


def evaluate(run: str, episodes: int, seed: int, overrides: dict[str, object] | None = None,
             env_id: str | None = None) -> dict[str, float | list[float]]:
    from reciperl.envs.drones.nav import OBS_IDS, BatchedNav, NavConfig
    from reciperl.policies import CheckpointPolicy

    import dataclasses

    from reciperl.envs.registry import env_kwargs
    from reciperl.recipe.config import env_options

    policy = CheckpointPolicy(run)
    # the run's own env options (observation layout, LiDAR settings, terrain), whole episodes from step 0
    modes = {v: k for k, v in OBS_IDS.items()}  # env id → obs mode
    env_id = env_id or getattr(policy, "env_id", "") or OBS_IDS["lidar"]
    if env_id not in modes:
        raise SystemExit(f"error: {run} was trained on {env_id!r}, not a navigation env ({', '.join(sorted(modes))}); pass --env")
    kw = env_kwargs(env_id, {**env_options(policy.recipe), **(overrides or {})})
    config = dataclasses.replace(kw.pop("config", NavConfig()), randomize_episode_start=False)
    kw.pop("obs", None)
    env = BatchedNav(episodes, obs=modes[env_id], config=config, **kw)
    env.evaluation = True
    obs = env.reset(seed=seed)
    closest = torch.full((episodes,), float("inf"))
    done = torch.zeros(episodes, dtype=torch.bool)
    success, crash = torch.zeros(episodes), torch.zeros(episodes)
    pos_slice, c = env.obs_layout.get("position"), env.cfg
    cause = torch.full((episodes,), -1, dtype=torch.long)  # CAUSES' index of each crash (-1: none, or no position observed)
    crash_x = torch.full((episodes,), float("nan"))
    while not done.all():
        closest = torch.where(done, closest, torch.minimum(closest, torch.linalg.vector_norm(env.goal - env.state.pos, dim=-1)))
        obs, _, _, _, info = env.step(policy(obs))
        if info:
            m, new = info["episode_metrics"], info["done"] & ~done
            success = torch.where(new, m["episode/success"], success)
            crash = torch.where(new, m["episode/crash"], crash)
            if pos_slice is not None:
                p = info["final_obs"][:, pos_slice]
                crashed = new & (m["episode/crash"] > 0)
                cause = torch.where(crashed, crash_causes(p, c), cause)
                crash_x = torch.where(crashed, p[:, 0], crash_x)
            done |= info["done"]
    q = torch.quantile(closest, torch.tensor([0.1, 0.25, 0.5, 0.75, 0.9])).tolist()
    out: dict[str, float | list[float]] = {"success": float(success.mean()), "crash": float(crash.mean()), "closest_quantiles": q}
    if pos_slice is not None:
        out["causes"] = [float((cause == k).float().mean()) for k in range(len(CAUSES))]
        xs = crash_x[torch.isfinite(crash_x)]
        out["crash_x_median"] = float(xs.median()) if xs.numel() else float("nan")
    return out


#: what a crash was, by the env's termination tests (a non-finite state last)
CAUSES = ("spike", "ground", "ceiling", "arena", "non-finite")


def crash_causes(pos: "torch.Tensor", c: Any) -> "torch.Tensor":
    """The :data:`CAUSES` index of a crash at world position ``pos [N, 3]`` under ``NavConfig`` ``c``: the env's
    tests for the ground, the ceiling and the arena box; a crash that passes them all hit a spike."""
    x, y, z = pos.unbind(-1)
    out_xy = (x < c.arena_x[0]) | (x > c.arena_x[1]) | (y < c.arena_y[0]) | (y > c.arena_y[1])
    return torch.where(~torch.isfinite(pos).all(-1), 4, torch.where(z < c.z_min, 1, torch.where(
        z > c.z_max, 2, torch.where(out_xy, 3, 0))))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--episodes", type=int, default=256)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--env-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one of the run's env options (YAML value), e.g. terrain_seed=7")
    p.add_argument("--env", default=None, help="navigation env id to fly (default: the one each run was trained on)")
    a = p.parse_args(argv)
    import yaml

    overrides = {}
    for item in a.env_set:
        key, sep, value = item.partition("=")
        if not sep:
            p.error(f"--env-set {item!r}: expected KEY=VALUE, e.g. terrain_seed=7")
        overrides[key.strip()] = yaml.safe_load(value)
    torch.set_num_threads(1)
    print(f"| run | success ({a.episodes} ep.) | crash | closest approach q10 / q25 / q50 / q75 / q90 (m) "
          f"| crashes: {' / '.join(CAUSES)} | crash x, median (m) |\n|---|---|---|---|---|---|")
    for run in a.runs:
        r = evaluate(run, a.episodes, a.seed, overrides, a.env)
        qs = " / ".join(f"{x:.2f}" for x in r["closest_quantiles"])  # type: ignore[union-attr]
        causes = " / ".join(f"{100 * x:.1f}" for x in r["causes"]) + " %" if "causes" in r else "–"  # type: ignore[union-attr]
        cx = f"{r['crash_x_median']:.2f}" if "crash_x_median" in r else "–"
        print(f"| {run} | {100 * r['success']:.1f} % | {100 * r['crash']:.1f} % | {qs} | {causes} | {cx} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
