"""(c) Where the time goes: env stepping, rollout collection and updates, reciperl vs SB3.

    python benchmarks/profile.py --envs CartPole-v1 Hopper-v5 --steps 100000 --seed 0 --threads 1

CartPole runs reciperl ``infoplane-ppo`` against SB3 with the same hyperparameters (as
``cartpole_sb3.py``); Hopper runs reciperl ``sb3-ppo`` against SB3's defaults (as ``hopper_sb3.py``).

* reciperl: a Trainer is driven directly; ``time/rollout_s`` and ``time/update_s`` from each
  ``Trainer.iterate()`` are summed, and ``Trainer.estimate`` (advantages, part of ``time/update_s``)
  is timed on its own.
* SB3: ``collect_rollouts`` and ``train`` of the PPO instance are wrapped with timers, and so is its
  rollout buffer's ``compute_returns_and_advantage`` (GAE, called inside ``collect_rollouts``).
* raw env stepping: the same number of steps with pre-drawn random actions, through reciperl's
  ``GymVecEnv`` (incl. its numpy->torch conversions) and through SB3's ``DummyVecEnv`` (+ Monitor).

Writes ``benchmarks/out/profile.{json,md}``.
"""

from __future__ import annotations

import argparse
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from benchmarks import common as C  # noqa: E402
from benchmarks import cartpole_sb3, hopper_sb3  # noqa: E402

#: env id -> (reciperl recipe, SB3 PPO kwargs)
SETTINGS = {
    "CartPole-v1": (cartpole_sb3.RECIPE, cartpole_sb3.SB3_KWARGS),
    "Hopper-v5": (hopper_sb3.RECIPE, hopper_sb3.SB3_KWARGS),
}
DEFAULTS = {"envs": list(SETTINGS), "steps": 100_000, "seed": 0, "threads": 1}


def random_actions(space, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if hasattr(space, "n"):
        return rng.integers(0, int(space.n), size=(n, 1))
    return rng.uniform(space.low, space.high, size=(n, 1, *space.shape)).astype(np.float32)


def env_step_reciperl(env_id: str, n: int, seed: int) -> float:
    from reciperl.envs.gym_adapter import GymVecEnv

    env = GymVecEnv(env_id, 1)
    env.reset(seed=seed)
    acts = torch.as_tensor(random_actions(env.single_action_space, n, seed))
    with C.stopwatch() as t:
        for i in range(n):
            env.step(acts[i])
    env.close()
    return t["s"]


def env_step_sb3(env_id: str, n: int, seed: int) -> float:
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(env_id, n_envs=1, seed=seed)
    env.reset()
    acts = random_actions(env.action_space, n, seed)
    with C.stopwatch() as t:
        for i in range(n):
            env.step(acts[i])
    env.close()
    return t["s"]


def profile_reciperl(env_id: str, recipe: str, steps: int, seed: int, threads: int) -> dict:
    tr = C.reciperl_trainer(recipe, env_id, steps, seed, threads)
    est = C.Timer()
    tr.estimate = est.wrap(tr.estimate)  # instance attribute: iterate() calls self.estimate
    rollout = update = 0.0
    with C.stopwatch() as t:
        while tr.iteration < tr.num_iterations:
            st = tr.iterate()
            rollout += st["time/rollout_s"]
            update += st["time/update_s"]
    tr.env.close()
    return {"steps": tr.global_step, "iterations": tr.iteration, "rollout_s": rollout, "advantage_s": est.total,
            "update_s": update - est.total, "total_s": t["s"], "torch_threads": C.torch_threads_now()}


def profile_sb3(env_id: str, ppo_kwargs: dict, steps: int, seed: int) -> dict:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(env_id, n_envs=1, seed=seed)
    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **ppo_kwargs)
    collect, train, gae = C.Timer(), C.Timer(), C.Timer()
    model.collect_rollouts = collect.wrap(model.collect_rollouts)
    model.train = train.wrap(model.train)
    buf = model.rollout_buffer
    buf.compute_returns_and_advantage = gae.wrap(buf.compute_returns_and_advantage)
    with C.stopwatch() as t:
        model.learn(total_timesteps=steps)
    env.close()
    return {"steps": int(model.num_timesteps), "iterations": train.calls, "rollout_s": collect.total - gae.total,
            "advantage_s": gae.total, "update_s": train.total, "total_s": t["s"], "torch_threads": C.torch_threads_now()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=DEFAULTS["envs"], choices=list(SETTINGS))
    p.add_argument("--steps", type=int, default=DEFAULTS["steps"])
    p.add_argument("--seed", type=int, default=DEFAULTS["seed"])
    p.add_argument("--threads", type=int, default=DEFAULTS["threads"])
    p.add_argument("--no-warmup", dest="warmup", action="store_false")
    p.add_argument("--out", default=None, help="output folder (default benchmarks/out)")
    args = p.parse_args(argv)
    C.require_sb3()
    threads = C.set_threads(args.threads)
    rows, raw = [], []
    for env_id in args.envs:
        recipe, kwargs = SETTINGS[env_id]
        if args.warmup:
            print(f"[warm-up] {env_id}: one iteration of each library (untimed)", flush=True)
            C.run_reciperl(recipe, env_id, 2048, 10_000, args.threads, 0)
            C.run_sb3(env_id, 2048, 10_000, 0, kwargs)
        for lib in ("reciperl", "sb3"):
            print(f"[profile] {lib} {env_id}, {args.steps} steps ...", flush=True)
            if lib == "reciperl":
                r = profile_reciperl(env_id, recipe, args.steps, args.seed, args.threads)
                r["env_step_s"] = env_step_reciperl(env_id, r["steps"], args.seed)
            else:
                r = profile_sb3(env_id, kwargs, args.steps, args.seed)
                r["env_step_s"] = env_step_sb3(env_id, r["steps"], args.seed)
            r.update(env=env_id, library=lib, setting=recipe if lib == "reciperl" else (
                "SB3 defaults" if not kwargs else f"SB3 = {recipe} hyperparameters"))
            r["load_average"] = C.load_average()
            raw.append(r)
            other = r["total_s"] - r["rollout_s"] - r["advantage_s"] - r["update_s"]
            rows.append({
                "env": env_id, "library": "reciperl" if lib == "reciperl" else "SB3", "steps": r["steps"],
                "env-step s": r["env_step_s"], "rollout s (incl. env)": r["rollout_s"],
                "rollout − env s": r["rollout_s"] - r["env_step_s"], "advantage s": r["advantage_s"],
                "update s": r["update_s"], "other s": other, "total s": r["total_s"],
                "steps/s": r["steps"] / r["total_s"],
            })
            print(f"      total {r['total_s']:.1f} s: rollout {r['rollout_s']:.1f}, advantage {r['advantage_s']:.2f}, "
                  f"update {r['update_s']:.1f}; raw env stepping {r['env_step_s']:.1f} s", flush=True)
    cols = ["env", "library", "steps", "env-step s", "rollout s (incl. env)", "rollout − env s", "advantage s",
            "update s", "other s", "total s", "steps/s"]
    notes = [
        "CartPole: reciperl `infoplane-ppo` vs SB3 with identical hyperparameters; Hopper: reciperl `sb3-ppo` vs SB3 defaults; "
        f"seed {args.seed}, one env copy, torch threads {threads['torch_num_threads']} for both.",
        "env-step s: the same number of steps with random actions through reciperl's GymVecEnv / SB3's DummyVecEnv+Monitor, "
        "measured separately (not inside training); random actions end CartPole episodes sooner than a trained policy, "
        "so this includes more resets.",
        "rollout s: reciperl `time/rollout_s` summed over `Trainer.iterate()`; SB3 `collect_rollouts` minus its GAE call. "
        "rollout − env s approximates policy inference + buffer writes.",
        "advantage s: reciperl `Trainer.estimate` (counted in `time/update_s`, moved here); SB3 "
        "`RolloutBuffer.compute_returns_and_advantage` (called inside `collect_rollouts`, moved here).",
        "update s: reciperl `time/update_s` minus advantages; SB3 `train`. other s: loop overhead, logging "
        "(SB3 `dump_logs`, callbacks, `_setup_learn`). total s: wall time of the whole training loop.",
    ]
    C.write_results("profile", "Where the time goes (reciperl vs SB3)", rows, cols, C.meta(args, DEFAULTS), notes,
                    args.out, extra={"runs": raw, "threads": threads})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
