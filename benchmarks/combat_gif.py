"""A GIF of one decided game between a self-play run's two final policies (the README's combat GIF).

    python benchmarks/combat_gif.py runs/NAME --out docs/img/combat_trained.gif [--seed 0] [--tries 32]

Plays deterministic games on the run's own env and options (its recipe's ``env:`` section), one spawn
per seed from ``--seed`` on, and writes the first game that is decided (an interception or the target
reached) as a GIF; prints every game's outcome until then. A run whose games all time out or crash
writes nothing and says so.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

import reciperl
from reciperl.envs.drones.combat import OUTCOME_INTERCEPTION, OUTCOME_TARGET_REACHED
from reciperl.io.checkpoint import load_checkpoint
from reciperl.envs.multiagent import make_multiagent_env
from reciperl.recipe.config import env_options
from reciperl.recipe.overrides import from_saved_dict

NAMES = {OUTCOME_INTERCEPTION: "interception", OUTCOME_TARGET_REACHED: "target reached"}


def play(env: object, policies: dict, seed: int) -> tuple[int, list[np.ndarray], int]:
    """One deterministic game of ``policies`` on the one-env ``env`` from spawn ``seed``: (outcome code, frames, length)."""
    obs = env.reset(seed=seed)
    frames = [env.render(0)]
    with torch.no_grad():
        for t in range(10_000):
            obs, _, _, _, info = env.step({a: policies[a](obs[a]) for a in env.agents})
            if info.get("done") is not None and bool(info["done"][0]):
                frames.append(env.render_state(info["final_state"][0]))
                return int(info["outcome"][0]), frames, t + 1
            frames.append(env.render(0))
    return -1, frames, 10_000


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tries", type=int, default=32)
    p.add_argument("--fps", type=float, default=25.0)
    a = p.parse_args(argv)
    from PIL import Image

    torch.set_num_threads(1)
    sd = load_checkpoint(a.run / "checkpoints" / "last.pt")
    env = make_multiagent_env(sd["env_id"], 1, options=env_options(from_saved_dict(sd["recipe"])))
    policies = reciperl.load(a.run)
    for s in range(a.seed, a.seed + a.tries):
        code, frames, length = play(env, policies, s)
        print(f"seed {s}: {NAMES.get(code, f'outcome {code} (not decided)')} after {length} steps")
        if code in NAMES:
            images = [Image.fromarray(f) for f in frames[::2]]  # 50 Hz play, every other frame
            pal = images[0].quantize(colors=256)
            rest = [im.quantize(palette=pal, dither=Image.Dither.NONE) for im in images[1:]]
            a.out.parent.mkdir(parents=True, exist_ok=True)
            pal.save(a.out, save_all=True, append_images=rest, duration=int(1000 / a.fps), loop=0)
            print(f"wrote {a.out}: {len(images)} frames, {NAMES[code]} at step {length} (seed {s})")
            return 0
    print(f"no decided game in {a.tries} spawns: nothing written", file=sys.stderr)
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
