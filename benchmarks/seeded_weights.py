"""Seeded final weights of self-play, DAgger, BC and distillation runs: a refactor's equality check.

Each case trains a small seeded run through the command line (``reciperl selfplay`` / ``imitate`` /
``train``, in this process) and records a SHA-256 digest of every final policy's weights (the
tensors of ``<run>/checkpoints/last.pt``, and of each side's ``<run>/<side>/checkpoints/last.pt``
for self-play), plus the training wall time. Run it before a change to the training loops and after
it; ``--compare`` reports each case as equal or different, tensor by tensor::

    python benchmarks/seeded_weights.py --out before.json
    ... change the code ...
    python benchmarks/seeded_weights.py --out after.json --compare before.json

It imports whichever ``reciperl`` is first on the path, so one call can time two checkouts side by
side (``PYTHONPATH=/path/to/old/checkout python benchmarks/seeded_weights.py ...``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from pathlib import Path

# benchmarks/profile.py would shadow the standard library's profile module (torch imports cProfile)
sys.path[:] = [x for x in sys.path if Path(x).resolve() != Path(__file__).resolve().parent]

import torch  # noqa: E402

# self-play: 16 envs x 16 steps = 256 env steps per iteration, chunks of 2 iterations, 8 iterations
SP = ["rollout.num_envs=16", "rollout.steps_per_env=16", "multiagent.chunk_steps=512", "network.hidden=[32,32]",
      "update.epochs=2", "multiagent.eval_episodes=2"]
IM = ["rollout.num_envs=4", "imitation.epochs=5", "imitation.eval_episodes=2"]

CASES: dict[str, list[str]] = {
    "selfplay-ippo": ["selfplay", "ippo", "--steps", "2048", *sum((["--set", s] for s in SP), [])],
    "selfplay-mappo": ["selfplay", "mappo", "--steps", "2048", *sum((["--set", s] for s in SP), [])],
    "selfplay-s-ippo-pooled": ["selfplay", "s-ippo", "--steps", "2048", "--seed", "1",
                               *sum((["--set", s] for s in SP + ["multiagent.pool_prob=0.5", "multiagent.chunk_steps=256"]), [])],
    "selfplay-ippo-mixing": ["selfplay", "ippo", "--steps", "2048", "--seed", "2",
                             *sum((["--set", s] for s in SP + ["multiagent.pool_envs_fraction=0.25"]), [])],
    "dagger-lqr": ["imitate", "dagger", "--expert", "lqr", "--env", "CartPole-v1", "--seed", "3",
                   *sum((["--set", s] for s in IM + ["imitation.rounds=3", "imitation.episodes_per_round=1"]), [])],
    "bc-lqr": ["imitate", "bc", "--expert", "lqr", "--env", "CartPole-v1", "--seed", "4",
               *sum((["--set", s] for s in IM + ["imitation.episodes_per_round=1"]), [])],
    "dagger-hover": ["imitate", "dagger", "--expert", "hover-pd", "--env", "reciperl/QuadcopterHover-v0", "--seed", "5",
                     *sum((["--set", s] for s in IM + ["imitation.rounds=2", "imitation.episodes_per_round=1",
                                                       "imitation.label_budget=4000"]), [])],
    # distillation needs a privileged teacher: a short run on the privileged navigation env
    "teacher-ppo": ["train", "nav-teacher-ppo", "--env", "reciperl/NavSpikes-v0", "--steps", "4096", "--seed", "6",
                    "--set", "rollout.num_envs=16", "--set", "train.eval_episodes=2"],
    "distill-nav": ["imitate", "nav-distill", "--expert", "{teacher-ppo}", "--env", "reciperl/NavSpikesDistill-v0",
                    "--seed", "7", *sum((["--set", s] for s in ["rollout.num_envs=8", "imitation.rounds=2",
                                                               "imitation.epochs=2", "imitation.eval_episodes=2",
                                                               "imitation.label_budget=3000"]), [])],
    "ppo-cartpole": ["train", "ppo", "--env", "CartPole-v1", "--steps", "8192", "--seed", "8"],
}


def digest(sd: dict[str, torch.Tensor]) -> dict[str, str]:
    """SHA-256 of each tensor's bytes (dtype and shape included), by name."""
    out = {}
    for k in sorted(sd):
        t = sd[k].detach().cpu().reshape(-1).contiguous()
        h = hashlib.sha256(f"{t.dtype}{tuple(sd[k].shape)}".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        out[k] = h.hexdigest()
    return out


def final_weights(run_dir: Path) -> dict[str, dict[str, str]]:
    """Digests of the run's policy weights: ``""`` for the run's own checkpoint, ``<side>`` for self-play sides."""
    from reciperl.io.checkpoint import load_checkpoint

    out: dict[str, dict[str, str]] = {}
    sides = [p.parent.parent for p in sorted(run_dir.glob("*/checkpoints/last.pt"))]
    for d in sides:
        sd = load_checkpoint(d / "checkpoints" / "last.pt")
        out[d.name] = digest(sd["learner"]["model"])
    if not sides:
        sd = load_checkpoint(run_dir / "checkpoints" / "last.pt")
        out[""] = digest(sd["learner"]["model"])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="where to write the digests (JSON)")
    p.add_argument("--compare", type=Path, help="an earlier --out file to compare with")
    p.add_argument("--cases", nargs="*", help="a subset of the cases (default: all)")
    a = p.parse_args(argv)
    from reciperl.cli import main as cli

    root = Path(tempfile.mkdtemp(prefix="seeded-weights-"))
    result: dict[str, dict] = {}
    for name, args in CASES.items():
        if a.cases and name not in a.cases:
            continue
        args = [x.format(**{k: str(root / k) for k in CASES}) if "{" in x else x for x in args]
        t0 = time.perf_counter()
        rc = cli([*args[:2], *args[2:], "--name", name, "--runs-dir", str(root)])
        wall = time.perf_counter() - t0
        if rc:
            print(f"{name}: exit status {rc}", file=sys.stderr)
            return rc
        result[name] = {"wall_s": round(wall, 3), "weights": final_weights(root / name)}
        print(f"{name}: {wall:.1f} s", flush=True)
    a.out.write_text(json.dumps(result, indent=1))
    if a.compare is None:
        return 0
    ref = json.loads(a.compare.read_text())
    same = True
    for name, r in result.items():
        if name not in ref:
            print(f"{name}: not in {a.compare}")
            continue
        diff = [f"{pol or 'policy'}:{k}" for pol, w in r["weights"].items() for k, h in w.items()
                if ref[name]["weights"].get(pol, {}).get(k) != h]
        diff += [f"{pol or 'policy'}:{k} (missing)" for pol, w in ref[name]["weights"].items() for k in w
                 if k not in r["weights"].get(pol, {})]
        same &= not diff
        status = "equal" if not diff else f"DIFFERENT ({len(diff)}: {', '.join(diff[:4])}...)"
        print(f"{name:26s} {status:12s} wall {ref[name]['wall_s']:7.2f} s -> {r['wall_s']:7.2f} s")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
