"""What the thesis CNN's PPO iteration costs under each way of computing it, side by side in one process.

    python benchmarks/cnn_speed.py                 # all variants, 1 torch thread, the preset's sizes
    python benchmarks/cnn_speed.py --threads 2 --rounds 5 --variants conv2d im2col
    python benchmarks/cnn_speed.py --quick         # tiny sizes, one round: checks that everything runs

``thesis-nav-ppo`` on ``reciperl/NavSpikesLidar-v0`` (LiDAR CNN 32 4x4/2, 64 3x3/2, 64 3x3/2 over the
(1, 36, 4) block + shared MLP 512-256-128 ELU; 1024 envs x 24 steps = 24,576 samples, 5 epochs x 4
minibatches of 6,144). Every model is built by :class:`~reciperl.learn.runner.Trainer` exactly as
``reciperl train`` builds it. Variants:

- ``conv2d``: the baseline, ``network.cnn_impl=conv2d`` (``nn.Conv2d``);
- ``channels_last``: ``network.cnn_impl=channels_last`` (``F.conv2d`` on channels-last tensors);
- ``im2col``: ``network.cnn_impl=im2col`` (pad + unfold + one matmul per layer);
- ``compile``: the baseline with ``torch.compile`` on ``ActorCritic.forward`` (the update's forward
  and backward) and on the encoder (the rollout's CNN); its compile time is the warm-up column;
- ``nav-lidar-ppo``: the flat MLP preset (256-128-64 over the 163 values), as a reference;
- ``conv2d-zeros``, ``channels_last-zeros``: those with ``network.cnn_periodic_padding=zeros`` (the
  azimuths zero-padded, as before circular padding), what the circular padding costs.

Per variant, after one untimed warm-up iteration (collect + update) and interleaved over
``--rounds`` rounds (medians reported):

- update: real ``Learner.update()`` calls on the filled rollout storage (advantages, the 20
  minibatch forward + backward + clip + Adam steps, the closing full-batch KL forward);
- act: the per-step rollout work of ``Learner.act`` (observation-normaliser update + actor forward +
  Gaussian sample) on the 1024 current observations;
- closing forward: ``finish_rollout``'s batched forward over the 24,576 stored observations
  (log-probs, values) plus the bootstrap value of the last observations;
- env step: ``env.step`` of the trainer's own ``BatchedNav(1024, obs="lidar")`` with pre-drawn
  random actions, measured once (it does not depend on the model).

End-to-end samples/s = batch / (steps x env step + steps x act + closing forward + update); the
last column is a real ``Trainer.iterate()`` for comparison (it includes the same pieces measured
together). Ratios are to ``conv2d``. ``--profile`` adds a ``torch.profiler`` table of one update per
variant (top ops by self CPU time). Writes ``benchmarks/out/cnn_speed.{json,md}``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "benchmarks"]
sys.path.insert(0, str(ROOT))

ENV_ID = "reciperl/NavSpikesLidar-v0"
VARIANTS = ("conv2d", "channels_last", "im2col", "compile", "nav-lidar-ppo", "conv2d-zeros", "channels_last-zeros")
DEFAULTS = {"threads": 1, "rounds": 3, "quick": False, "profile": False, "variants": list(VARIANTS), "seed": 0}


def _recipe(variant: str, threads: int, quick: bool):  # noqa: ANN202
    from reciperl.recipe import load_recipe

    over = [f"train.torch_threads={threads}", "train.eval_every=0", "train.checkpoint_every=0"]
    if quick:
        over += ["rollout.num_envs=32", "rollout.steps_per_env=4", "update.epochs=1"]
    if variant == "nav-lidar-ppo":
        return load_recipe("nav-lidar-ppo", over)
    impl = "conv2d" if variant == "compile" else variant.removesuffix("-zeros")
    padding = "zeros" if variant.endswith("-zeros") else "circular"
    return load_recipe("thesis-nav-ppo", over + [f"network.cnn_impl={impl}", f"network.cnn_periodic_padding={padding}"])


def _compile(model) -> None:  # noqa: ANN001
    """torch.compile the update's forward (ActorCritic.forward) and the rollout's CNN (the encoder)."""
    import torch

    model.forward = torch.compile(model.forward)
    enc = model.actor_trunk[0]
    enc.forward = torch.compile(enc.forward)


def _timed(fn, *args):  # noqa: ANN001, ANN002, ANN202
    t0 = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t0, out


class Bench:
    """One variant: its trainer (model, env, storage) and its timings."""

    def __init__(self, variant: str, threads: int, quick: bool, seed: int) -> None:
        import torch

        from reciperl.learn.runner import Trainer

        self.variant = variant
        self.trainer = Trainer(_recipe(variant, threads, quick), ENV_ID, seed=seed, run_dir=None, env_id=ENV_ID)
        self.learner = self.trainer.learner
        if variant == "compile":
            _compile(self.learner.model)
        self.gen = torch.Generator().manual_seed(seed)
        self.times: dict[str, list[float]] = {"update": [], "act": [], "closing": [], "iterate": []}
        # warm-up: one whole iteration (first-call allocations; for ``compile`` the compilation)
        self.warmup_s, _ = _timed(self.trainer.iterate)

    def env_step_s(self, steps: int) -> float:
        import torch

        env = self.trainer.env
        space = env.single_action_space
        acts = [torch.empty((env.num_envs, *space.shape)).uniform_(-1, 1, generator=self.gen) for _ in range(steps)]
        env.step(acts[0])
        t0 = time.perf_counter()
        for a in acts:
            self.trainer.obs = env.step(a)[0]
        return (time.perf_counter() - t0) / steps

    def round(self) -> None:
        import torch

        L, m = self.learner, self.learner.model
        T, N, D = L.steps_per_env, L.num_envs, L.obs_shape[0]
        obs = self.trainer.obs
        with torch.no_grad():
            sample = m.rollout_sampler(self.gen)
            sample(obs)
            t0 = time.perf_counter()
            for _ in range(T):  # what Learner.act does per step, without its storage bookkeeping
                m.update_normalizer(obs)
                sample(obs)
            self.times["act"].append((time.perf_counter() - t0) / T)
            s = L.storage
            t0 = time.perf_counter()
            params, _ = m(s.obs.reshape(T * N, D))
            L.dist.log_prob(params, s.actions.reshape(T * N, *L.dist.action_shape))
            m.value(obs)
            self.times["closing"].append(time.perf_counter() - t0)
        self.times["update"].append(_timed(L.update)[0])

    def iterate(self) -> None:
        self.times["iterate"].append(_timed(self.trainer.iterate)[0])

    def profile(self, top: int = 12) -> str:
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            self.learner.update()
        return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=top)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=DEFAULTS["threads"], help="torch intra-op threads (default 1)")
    p.add_argument("--rounds", type=int, default=DEFAULTS["rounds"], help="interleaved timed rounds per variant")
    p.add_argument("--variants", nargs="+", choices=VARIANTS, default=DEFAULTS["variants"])
    p.add_argument("--seed", type=int, default=DEFAULTS["seed"])
    p.add_argument("--quick", action="store_true", help="32 envs x 4 steps, 1 epoch, 1 round: a smoke test")
    p.add_argument("--profile", action="store_true", help="also print a torch.profiler table of one update per variant")
    p.add_argument("--out", default=None, help="output folder (default benchmarks/out)")
    a = p.parse_args()
    if a.quick:
        a.rounds = 1
    from benchmarks.common import meta, set_threads, write_results

    set_threads(a.threads)
    import torch

    benches: list[Bench] = []
    for v in a.variants:
        print(f"[build] {v} ...", flush=True)
        benches.append(Bench(v, a.threads, a.quick, a.seed))
        print(f"[build] {v}: warm-up iteration {benches[-1].warmup_s:.1f} s", flush=True)
    L0 = benches[0].learner
    T, N = L0.steps_per_env, L0.num_envs
    batch = T * N
    env_s = benches[0].env_step_s(T)
    for r in range(a.rounds):
        for b in benches if r % 2 == 0 else benches[::-1]:  # alternate the order: load drifts hit all alike
            b.round()
            b.iterate()
        print(f"[round {r + 1}/{a.rounds}] done", flush=True)

    med = statistics.median
    base = next((b for b in benches if b.variant == "conv2d"), benches[0])
    base_update = med(base.times["update"])
    base_total = None
    rows = []
    for b in benches:
        up, act, closing, it = (med(b.times[k]) for k in ("update", "act", "closing", "iterate"))
        steps = b.learner.recipe.update.epochs * b.learner.recipe.update.minibatches
        total = T * env_s + T * act + closing + up
        if b is base:
            base_total = total
        rows.append({
            "variant": b.variant,
            "update s/iter": up,
            "update x": up / base_update,
            "per minibatch step ms": 1e3 * up / steps,
            "act ms (N obs)": 1e3 * act,
            "closing fwd s": closing,
            "rollout fwd s/iter": T * act + closing,
            "env s/iter": T * env_s,
            "total s/iter": total,
            "samples/s": batch / total,
            "speed-up": 0.0,
            "iterate() samples/s": batch / it,
            "warm-up s": b.warmup_s,
        })
    for row in rows:
        row["speed-up"] = base_total / row["total s/iter"] if base_total else float("nan")
    notes = [
        f"{N} envs x {T} steps = {batch:,} samples per iteration; {L0.recipe.update.epochs} epochs x "
        f"{L0.recipe.update.minibatches} minibatches; torch threads {torch.get_num_threads()}; medians of {a.rounds} "
        "interleaved round(s)",
        f"env step (the trainer's BatchedNav({N}, obs='lidar'), random actions): {1e3 * env_s:.1f} ms",
        "samples/s = batch / (steps x env step + rollout forward + update); speed-up and 'update x' are relative to conv2d",
        "warm-up s: the first iteration (collect + update); for compile it includes compiling",
        "iterate() samples/s: one real Trainer.iterate() per round (the same pieces, measured together)",
    ]
    cols = list(rows[0])
    write_results("cnn_speed" + ("_quick" if a.quick else ""), "Thesis CNN PPO iteration: conv implementations",
                  rows, cols, meta(a, DEFAULTS), notes, a.out)
    if a.profile:
        for b in benches:
            print(f"\n### torch.profiler: one update, {b.variant}\n\n```\n{b.profile()}\n```", flush=True)


if __name__ == "__main__":
    main()
