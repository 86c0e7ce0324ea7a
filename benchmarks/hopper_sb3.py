"""(b) Hopper-v5: reciperl ``sb3-ppo`` preset vs SB3 ``PPO("MlpPolicy", env)`` with SB3's defaults.

    python benchmarks/hopper_sb3.py --steps 100000 --seeds 0 1 2 --threads 1 --eval-episodes 10

SB3 defaults: n_steps 2048, batch 64, 10 epochs, lr 3e-4, 64-64 tanh, no observation normalisation,
one DummyVecEnv copy. Reports steps/s (env steps / training wall time), the final deterministic
evaluation return and the SPS ratio. Writes ``benchmarks/out/hopper_sb3.{json,md}``.
"""

from __future__ import annotations

import argparse
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

from benchmarks import common as C  # noqa: E402

ENV_ID = "Hopper-v5"
RECIPE = "sb3-ppo"
SB3_KWARGS: dict = {}  # SB3's own defaults, on purpose
DEFAULTS = {"steps": 100_000, "seeds": [0, 1, 2], "threads": 1, "eval_episodes": 10}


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
    cols = ["seed", "steps", "reciperl steps/s", "SB3 steps/s", "SPS ratio reciperl/SB3", "reciperl eval", "SB3 eval"]
    notes = [
        f"reciperl `{RECIPE}` preset vs SB3 `PPO(\"MlpPolicy\", env)` with SB3's defaults (1 x 2048 steps, "
        "batch 64, 10 epochs, lr 3e-4, 64-64 tanh, no observation/reward normalisation, device=cpu).",
        "steps/s: env steps / wall time of `Trainer.learn()` / `PPO.learn()` (evaluation excluded); eval: deterministic "
        f"mean ± std over {args.eval_episodes} episodes on fresh envs seeded {C.EVAL_SEED_OFFSET}+seed+i (same protocol).",
        f"torch threads {threads['torch_num_threads']} for both; libraries alternate per seed"
        + (" (ABBA order)" if args.abba else " (reciperl first)") + "; SPS ratio > 1 means reciperl is faster.",
        "1e5 steps is a speed budget: returns at this budget are early-training numbers, not final performance.",
    ]
    if args.set:
        notes.append("reciperl recipe overrides: " + " ".join(f"`--set {x}`" for x in args.set))
    C.write_results("hopper_sb3", f"Hopper-v5: reciperl {RECIPE} vs SB3 PPO defaults", rows, cols,
                    C.meta(args, DEFAULTS), notes, args.out, extra={"runs": runs, "parity": parity, "threads": threads})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
