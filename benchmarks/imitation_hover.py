"""A hover student cloned from the PD controller: mean final distance and crashes over 256 fresh goals.

    python benchmarks/imitation_hover.py dagger --set imitation.rounds=4 --set imitation.learner_actions=deterministic
    python benchmarks/imitation_hover.py bc
    python benchmarks/imitation_hover.py bc --set code_level.obs_norm_std_floor=0   # the normaliser without its floor

Trains ``PRESET`` from the ``hover-pd`` expert on ``reciperl/QuadcopterHover-v0`` (16 envs, MSE on the
action mean, every ``--set`` applied after those), then evaluates the deterministic student on 256
episodes (64 envs, seed 2,000,003) and the expert on the same episodes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "benchmarks"]
sys.path.insert(0, str(ROOT))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("preset")
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=256)
    a = p.parse_args()
    import numpy as np
    import torch

    from reciperl.envs.registry import make_vec_env
    from reciperl.evaluate.evaluation import evaluate_policy
    from reciperl.experts import builtin_expert
    from reciperl.imitation import ImitationRun
    from reciperl.recipe import load_recipe

    torch.set_num_threads(1)
    env_id = "reciperl/QuadcopterHover-v0"
    r = load_recipe(a.preset, ["rollout.num_envs=16", "imitation.loss=mse", "imitation.eval_episodes=16", *a.set])
    t0 = time.perf_counter()
    run = ImitationRun(r, env_id, builtin_expert("hover-pd"), seed=a.seed, progress=True)
    out = run.learn()
    wall = time.perf_counter() - t0
    res = {"preset": a.preset, "set": a.set, "labels": out["labels"], "rounds": out["rounds"], "wall_s": round(wall, 1)}
    for name, pol in (("student", run.model), ("expert", builtin_expert("hover-pd"))):
        ev = evaluate_policy(pol, make_vec_env(env_id, 64), a.episodes, seed=2_000_003)
        # a hover episode lasts max_episode_length − 1 steps unless it crashes (terminated: z out of range)
        res[name] = {"mean_final_distance_m": round(ev["metrics"]["episode/final_distance_to_goal"], 4),
                     "mean_length": ev["mean_length"], "no_crash": ev["mean_length"] == run.env.max_episode_length - 1,
                     "mean_return": round(ev["mean_return"], 2)}
    # the mean over episodes does not say whether one episode drifts or every episode ends off the goal
    dist = {name: final_distances(pol, env_id, a.episodes) for name, pol in (("student", run.model), ("expert", builtin_expert("hover-pd")))}
    twice = 2 * float(np.median(dist["expert"]))
    for name, d in dist.items():
        res[name].update({"median_final_distance_m": round(float(np.median(d)), 5),
                          "p90_final_distance_m": round(float(np.quantile(d, 0.9)), 5),
                          "within_2x_expert_median": round(float(np.mean(d <= twice)), 4)})
    fit = getattr(run.learner, "last_fit", None)  # the last round's fit: its epochs and the kept epoch
    if fit is not None:
        res["fit"] = {"epochs": fit.epochs, "best_epoch": fit.best_epoch, "val_loss": fit.val_loss}
    res["at_hover"] = at_hover(run.model, builtin_expert("hover-pd"))
    print(json.dumps(res, indent=2))


def final_distances(policy, env_id: str, episodes: int, seed: int = 2_000_003) -> "np.ndarray":
    """Each episode's distance to the goal at its end: ``episodes`` envs reset together from ``seed``, the
    deterministic policy flying each one episode (the first end of every env is kept)."""
    import torch

    from reciperl.envs.registry import make_vec_env

    env = make_vec_env(env_id, episodes)
    env.evaluation = True  # whole episodes: no training-time random episode starts
    obs, out = env.reset(seed=seed), torch.full((episodes,), float("nan"))
    act = policy.act_deterministic if hasattr(policy, "act_deterministic") else policy
    with torch.no_grad():
        while bool(out.isnan().any()):
            obs, _, _, _, info = env.step(act(obs))
            if "done" in info:
                first = info["done"] & out.isnan()
                out[first] = info["episode_metrics"]["episode/final_distance_to_goal"][first].float()
    env.close()
    return out.numpy()


def at_hover(student, expert, h: float = 0.01) -> dict[str, float]:
    """The student against the expert at the exact hover state (level, at rest, on the goal): the action
    difference (thrust, roll, pitch, yaw) and the pitch action's slope in the body-frame goal offset
    e_x, by central differences of ``h`` m. A memoryless policy with a pitch bias b and slope k settles
    about b / k off the goal, so these two numbers bound how close to the goal it can come to rest."""
    import torch

    obs = torch.zeros(3, 12)
    obs[:, 8] = -1.0  # gravity along −z of a level body
    obs[1, 9], obs[2, 9] = h, -h  # the goal h m ahead / behind along body x
    with torch.no_grad():
        a_s, a_e = student.act_deterministic(obs), expert(obs)
    slope_s, slope_e = (((a[1, 2] - a[2, 2]) / (2 * h)).item() for a in (a_s, a_e))
    diff = (a_s[0] - a_e[0]).tolist()
    return {"action_difference": [round(x, 6) for x in diff], "pitch_slope_student": round(slope_s, 5),
            "pitch_slope_expert": round(slope_e, 5),
            "settling_offset_m": round(abs(diff[2]) / max(abs(slope_s), 1e-9), 5)}


if __name__ == "__main__":
    main()
