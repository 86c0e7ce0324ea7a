"""The LiDAR CNN student's distillation fit with circular against zero padding of the azimuths.

    python benchmarks/distill_padding.py --expert RUN --labels 40000 --seed 0 [--set KEY=VALUE ...]

Collects one dataset on ``reciperl/NavSpikesDistill-v0`` with the privileged teacher ``RUN`` flying
(β = 1: its own flights, one whole episode per env or until ``--labels``), every state labelled with
its deterministic action read off the ``privileged`` group. Then fits the ``nav-distill`` student with
``network.encoder=cnn`` (the thesis CNN over the LiDAR block, then the 256-128-64 ELU MLP) twice on
that dataset, from the same initial weights and the same generator (the same validation split and
minibatches): ``network.cnn_periodic_padding=circular`` and ``=zeros``. Prints the validation MSE
per epoch and the best of each, with the fit's wall time, and writes them as JSON (``--out``).

    python benchmarks/distill_padding.py --speed

times instead one forward + backward of the thesis CNN alone (batch 1024, the LiDAR block of
NavSpikesDistill-v0, ``nn.Conv2d``) under each padding, interleaved, 1 thread, medians of 8 rounds.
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
    p.add_argument("--expert", default="", help="the privileged teacher's run directory or checkpoint (required unless --speed)")
    p.add_argument("--envs", type=int, default=128)
    p.add_argument("--labels", type=int, default=40000, help="label budget of the one collection")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], help="recipe override for both fits")
    p.add_argument("--out", default="")
    p.add_argument("--speed", action="store_true", help="time the CNN's forward + backward under each padding instead")
    a = p.parse_args()
    import torch

    if a.speed:
        speed()
        return
    if not a.expert:
        p.error("--expert RUN is required (the privileged teacher), unless --speed")

    from reciperl.envs.registry import make_vec_env
    from reciperl.experts import make_expert
    from reciperl.imitation.collect import collect_round
    from reciperl.imitation.fit import fit
    from reciperl.learn.learner import Learner
    from reciperl.nn.encoders import image_block
    from reciperl.recipe import load_recipe

    torch.set_num_threads(1)
    env_id = "reciperl/NavSpikesDistill-v0"
    env = make_vec_env(env_id, a.envs)
    layout = env.obs_layout
    idx = torch.arange(*layout["privileged"].indices(int(env.single_observation_space.shape[0]))[:2])
    t0 = time.perf_counter()
    data, stats = collect_round(env, make_expert(a.expert), None, 1.0, 1, torch.Generator().manual_seed(a.seed),
                                seed=a.seed, expert_index=idx, label_budget=a.labels)
    res: dict = {"expert": a.expert, "labels": len(data), "episodes": stats.episodes, "collect_s": round(time.perf_counter() - t0, 1),
                 "set": a.set, "fits": {}}
    print(f"{len(data):,} labels, {stats.episodes} whole episodes, teacher return {stats.mean_return:.1f}", flush=True)
    for padding in ("circular", "zeros"):
        r = load_recipe("nav-distill", ["network.encoder=cnn", f"network.cnn_periodic_padding={padding}",
                                        "rollout.num_envs=1", *a.set])
        torch.manual_seed(a.seed)
        L = Learner(r, env.single_observation_space, env.single_action_space, 1, seed=a.seed,
                    image=image_block(env, r.network.cnn_block), layout=layout)
        t1 = time.perf_counter()
        f = fit(L.model, L.state.policy_flat, L.state.optimizer, data.obs, data.expert_actions, data.episode,
                r.imitation, torch.Generator().manual_seed(a.seed))
        wall = time.perf_counter() - t1
        curve = [round(h["val_loss"], 5) for h in f.history]
        res["fits"][padding] = {"best_val_mse": round(f.val_loss, 5), "best_epoch": f.best_epoch, "epochs": f.epochs,
                                "val_curve": curve, "fit_s": round(wall, 1)}
        print(f"{padding:8s} best val MSE {f.val_loss:.5f} (epoch {f.best_epoch} of {f.epochs}), curve {curve}, "
              f"{wall:.0f} s", flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=2))
    print(json.dumps(res, indent=2))


def speed(batch: int = 1024, rounds: int = 8, calls: int = 3) -> None:
    import statistics
    import time

    import torch

    from reciperl.nn.encoders import ImageBlock, ImageEncoder

    torch.set_num_threads(1)
    torch.manual_seed(0)
    block = ImageBlock("lidar", 19, 163, (1, 36, 4), periodic=(1,))
    encs = {m: ImageEncoder(163, block, (32, 64, 64), (4, 3, 3), (2, 2, 2), periodic_padding=m) for m in ("circular", "zeros")}
    x = torch.randn(batch, 163)
    times: dict[str, list[float]] = {m: [] for m in encs}
    for _ in range(rounds):
        for m, enc in encs.items():
            t0 = time.perf_counter()
            for _ in range(calls):
                enc.zero_grad()
                enc(x).sum().backward()
            times[m].append((time.perf_counter() - t0) / calls)
    med = {m: statistics.median(t) for m, t in times.items()}
    for m, t in med.items():
        print(f"{m:8s} {1e3 * t:7.1f} ms per forward + backward of {batch}")
    print(f"circular / zeros: {med['circular'] / med['zeros']:.2f}")


if __name__ == "__main__":
    main()
