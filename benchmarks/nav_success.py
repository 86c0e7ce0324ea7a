"""Deterministic success and crash rates of trained LiDAR-navigation runs on fresh spike fields.

    python benchmarks/nav_success.py RUN [RUN ...] --episodes 256 --seed 12345 [--env-set terrain_seed=7]

Each run's final checkpoint (``CheckpointPolicy``: the Gaussian mean, frozen normaliser) flies one
whole episode in each of ``--episodes`` parallel envs of the navigation id it was trained on
(``reciperl/NavSpikesLidar-v0``, the privileged ``reciperl/NavSpikes-v0`` of a distillation teacher, or
``reciperl/NavSpikesDistill-v0`` of its LiDAR student; ``--env ID`` flies another one) in evaluation
mode: no random episode start; new spikes, start and goal per env; the run's own ``env:`` options. Success = within the success
radius at some step without a crash (``episode/success``). Also prints quantiles of the closest
approach to the goal, which tell a policy that stops short from one that crashes.

``--env-set KEY=VALUE`` overrides one of the run's env options for the evaluation, e.g. a run trained on
``terrain=fixed`` flies its own fields as trained (env ``i`` of the evaluation gets training env ``i``'s
field) and unseen ones with ``--env-set terrain_seed=N`` for another ``N``, or ``--env-set
terrain=per_episode``.
"""

from __future__ import annotations

import argparse
import os
import sys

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
    while not done.all():
        closest = torch.where(done, closest, torch.minimum(closest, torch.linalg.vector_norm(env.goal - env.state.pos, dim=-1)))
        obs, _, _, _, info = env.step(policy(obs))
        if info:
            m, new = info["episode_metrics"], info["done"] & ~done
            success = torch.where(new, m["episode/success"], success)
            crash = torch.where(new, m["episode/crash"], crash)
            done |= info["done"]
    q = torch.quantile(closest, torch.tensor([0.1, 0.25, 0.5, 0.75, 0.9])).tolist()
    return {"success": float(success.mean()), "crash": float(crash.mean()), "closest_quantiles": q}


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
    print(f"| run | success ({a.episodes} ep.) | crash | closest approach q10 / q25 / q50 / q75 / q90 (m) |\n|---|---|---|---|")
    for run in a.runs:
        r = evaluate(run, a.episodes, a.seed, overrides, a.env)
        qs = " / ".join(f"{x:.2f}" for x in r["closest_quantiles"])
        print(f"| {run} | {100 * r['success']:.1f} % | {100 * r['crash']:.1f} % | {qs} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
