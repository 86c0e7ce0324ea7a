"""(a) CartPole-v1: reciperl ``infoplane-ppo`` vs SB3 PPO with identical hyperparameters.

    python benchmarks/cartpole_sb3.py --steps 100000 --seeds 0 1 2 --threads 1 --eval-episodes 20

Per seed and library: training wall time (model construction and evaluation excluded) and the final
deterministic evaluation mean return; the libraries alternate per seed. Writes
``benchmarks/out/cartpole_sb3.{json,md}``.
"""

from __future__ import annotations

import argparse
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

import torch  # noqa: E402

from benchmarks import common as C  # noqa: E402

ENV_ID = "CartPole-v1"
RECIPE = "infoplane-ppo"
#: SB3 PPO set to exactly the infoplane-ppo preset (Table II of *Analysis of the Information Plane for Deep
#: Reinforcement Learning Using Proximal Policy Optimization*)
SB3_KWARGS = dict(
    n_steps=2048, batch_size=64, n_epochs=10, gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.0,
    vf_coef=0.5, max_grad_norm=0.5, learning_rate=3e-4,
    policy_kwargs=dict(net_arch=dict(pi=[32, 32], vf=[32, 32]), activation_fn=torch.nn.Tanh),
)
DEFAULTS = {"steps": 100_000, "seeds": [0, 1, 2], "threads": 1, "eval_episodes": 20}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=DEFAULTS["steps"])
    p.add_argument("--seeds", type=int, nargs="+", default=DEFAULTS["seeds"])
    p.add_argument("--threads", type=int, default=DEFAULTS["threads"])
    p.add_argument("--eval-episodes", type=int, default=DEFAULTS["eval_episodes"])
    p.add_argument("--no-warmup", dest="warmup", action="store_false", help="skip the untimed warm-up runs")
    p.add_argument("--abba", action="store_true", help="reverse the library order on odd seeds")
    p.add_argument("--out", default=None, help="output folder (default benchmarks/out)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a recipe override for the reciperl side, e.g. update.backend=numpy (repeatable)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    C.require_sb3()
    threads = C.set_threads(args.threads)
    runs, parity = C.compare(ENV_ID, RECIPE, SB3_KWARGS, args.steps, args.seeds, args.threads,
                             args.eval_episodes, warmup=args.warmup, abba=args.abba, extra=args.set)
    rows = C.paired_rows(runs, args.seeds)
    cols = ["seed", "steps", "reciperl train s", "SB3 train s", "time ratio reciperl/SB3", "reciperl eval", "SB3 eval"]
    notes = [
        f"reciperl `{RECIPE}` vs SB3 `PPO(\"MlpPolicy\", DummyVecEnv(1), n_steps=2048, batch_size=64, n_epochs=10, "
        "gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5, "
        "learning_rate=3e-4, net_arch pi/vf [32, 32], Tanh, device=cpu)`.",
        f"train s: wall time of `Trainer.learn()` / `PPO.learn()` only; eval: deterministic mean ± std over "
        f"{args.eval_episodes} episodes on fresh envs seeded {C.EVAL_SEED_OFFSET}+seed+i (same protocol for both).",
        f"torch threads {threads['torch_num_threads']} for both; libraries alternate per seed"
        + (" (ABBA order)" if args.abba else " (reciperl first)") + "; time ratio < 1 means reciperl is faster.",
    ]
    if args.set:
        notes.append("reciperl recipe overrides: " + " ".join(f"`--set {x}`" for x in args.set))
    C.write_results("cartpole_sb3", f"CartPole-v1: reciperl {RECIPE} vs SB3 PPO (same hyperparameters)", rows, cols,
                    C.meta(args, DEFAULTS), notes, args.out, extra={"runs": runs, "parity": parity, "threads": threads})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
