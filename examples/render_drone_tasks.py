"""Write the README's pictures of the drone tasks that need no trained policy.

    python examples/render_drone_tasks.py --out docs/img

- ``combat.gif``: one 1-vs-1 combat, both sides flown by their scripted controllers
  (``attacker_controller`` flies at the target, ``defender_controller`` pursues the attacker);
- ``nav_camera.png``: the camera variant of spike navigation, top view and the 80×80 image;
- with ``--combat-run RUN`` (a self-play run, e.g. ``reciperl selfplay ippo``): ``combat_trained.gif``, its final
  attacker against its final defender (the first of ``--combat-tries`` spawns from ``--combat-seed`` on that ends
  in an interception or the target reached, else the first; every 4th frame, 64 colours);
- with ``--nav-run RUN`` (a trained LiDAR navigation run, e.g. ``nav-lidar-ppo``): ``nav_lidar.gif``,
  one deterministic episode of its policy on fresh spikes (``--nav-seed``; every 8th frame, 32 colours, to
  stay small).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from reciperl.envs.drones.combat import OUTCOMES, BatchedCombat, CombatConfig, attacker_controller, defender_controller
from reciperl.envs.drones.nav import BatchedNav, NavConfig


def combat_gif(path: Path, seed: int = 3, stride: int = 2) -> str:
    env = BatchedCombat(1, config=CombatConfig(randomize_episode_start=False))
    obs = env.reset(seed=seed)
    frames = [env.render()]
    while True:
        act = {"attacker": attacker_controller(obs["attacker"]), "defender": defender_controller(obs["defender"])}
        obs, _, te, tr, info = env.step(act)
        if info:  # the finished episode's last frame, not the auto-reset one
            frames.append(env.render_state(info["final_state"][0]))
            outcome = OUTCOMES[int(info["outcome"][0])]
            break
        frames.append(env.render())
    imgs = [Image.fromarray(f) for f in frames[::stride]] + [Image.fromarray(frames[-1])] * 25
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=40, loop=0)
    return outcome


def combat_trained_gif(run: str, path: Path, seed: int = 0, tries: int = 16, stride: int = 4) -> tuple[int, str]:
    """The final attacker and defender of self-play run ``run`` in one combat; returns (spawn seed, outcome)."""
    from reciperl.envs.drones.combat import opponent_policy

    def episode(s: int, record: bool) -> tuple[str, list[np.ndarray]]:
        env = BatchedCombat(1, config=CombatConfig(randomize_episode_start=False))
        act = {side: opponent_policy(run, side, env) for side in ("attacker", "defender")}
        obs = env.reset(seed=s)
        frames = [env.render()] if record else []
        while True:
            with torch.no_grad():
                obs, _, te, tr, info = env.step({side: act[side](obs[side]) for side in act})
            if info:
                if record:
                    frames.append(env.render_state(info["final_state"][0]))
                return OUTCOMES[int(info["outcome"][0])], frames
            if record:
                frames.append(env.render())

    chosen = seed
    for s in range(seed, seed + tries):
        if episode(s, False)[0] in ("interception", "target_reached"):
            chosen = s
            break
    outcome, frames = episode(chosen, True)
    imgs = [Image.fromarray(f).quantize(64) for f in frames[::stride]] + [Image.fromarray(frames[-1]).quantize(64)] * 12
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=80, loop=0)
    return chosen, outcome


def nav_camera_png(path: Path, seed: int = 1) -> None:
    env = BatchedNav(1, obs="camera", config=NavConfig(randomize_episode_start=False, random_yaw=False))
    env.reset(seed=seed)
    for _ in range(40):  # climb a little and drift forward so the spikes fill the view
        env.step(torch.tensor([[0.06, 0.0, 0.004, 0.0]]))
    Image.fromarray(np.asarray(env.render())).save(path)


def nav_lidar_gif(run: str, path: Path, seed: int = 3) -> tuple[int, bool]:
    import gymnasium as gym

    from reciperl.policies import CheckpointPolicy

    policy = CheckpointPolicy(run)
    env = gym.make("reciperl/NavSpikesLidar-v0", render_mode="rgb_array")
    obs, _ = env.reset(seed=seed)

    def frame() -> Image.Image:
        return Image.fromarray(env.render()).resize((373, 178)).quantize(32)

    frames, success = [], False
    for t in range(500):
        if t % 8 == 0:
            frames.append(frame())
        obs, _, te, tr, info = env.step(policy(torch.as_tensor(obs)[None])[0].numpy())
        if te or tr:
            success = bool(info["episode/success"])
            break
    frames.append(frame())
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=160, loop=0)
    return t + 1, success


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/img")
    p.add_argument("--nav-run", default=None, help="a trained LiDAR navigation run directory")
    p.add_argument("--combat-run", default=None, help="a self-play run directory (its final attacker and defender)")
    p.add_argument("--combat-seed", type=int, default=0, help="first spawn seed tried for combat_trained.gif")
    p.add_argument("--combat-tries", type=int, default=16, help="spawn seeds tried for a decisive game")
    p.add_argument("--nav-seed", type=int, default=3, help="reset seed of the GIF's episode (its spikes, start and goal)")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    print("combat.gif:", combat_gif(out / "combat.gif"))
    nav_camera_png(out / "nav_camera.png")
    print("nav_camera.png written")
    if a.combat_run:
        print("combat_trained.gif: seed, outcome =", combat_trained_gif(a.combat_run, out / "combat_trained.gif",
                                                                      a.combat_seed, a.combat_tries))
    if a.nav_run:
        print("nav_lidar.gif: steps, success =", nav_lidar_gif(a.nav_run, out / "nav_lidar.gif", a.nav_seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
