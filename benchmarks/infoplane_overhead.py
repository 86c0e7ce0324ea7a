"""Wall time of an Information Plane run against the same run without the recorder, side by side.

    python benchmarks/infoplane_overhead.py --steps 100000 --seed 0

Both runs are ``reciperl.analysis.infoplane.run_infoplane`` with the ``infoplane-ppo`` recipe on
Gymnasium's CartPole-v1 (``--twin``: on the batched twin), 1 torch thread, a run directory each
(metrics, checkpoint): (1) without the recorder and without the test stage; (2) with the recorder
(the default estimator, the paper's NPEET KSG on raw values, k = 3, a 16-permutation shuffle test
per update, a 512-state probe per update) and the 100-episode Fibonacci-seed test stage before
every collection (``--test-every N``: every N-th). Figures are not drawn (they are made after training). ``--repeats 2`` runs the
pair twice in ABBA order to cancel drift in the machine's load. Prints both wall times and process
CPU times (the latter unaffected by other processes on a shared machine), their ratios and the
recorder's cost per optimiser step, and checks that both runs end with bit-identical weights.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))


def _run(record: bool, steps: int, seed: int, root: str, tag: str, probe: int, test_stage: bool, twin: bool = False,
         test_every: int = 1) -> dict:
    from reciperl.analysis.infoplane import run_infoplane

    t0, c0 = time.perf_counter(), time.process_time()
    res = run_infoplane(steps=steps, seed=seed, runs_dir=root, name=tag, record=record, test_stage=record and test_stage,
                        probe=probe, figures=False, twin=twin, test_every=test_every)
    total, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = {"wall": res.wall_time, "total": total, "cpu": cpu, "weights": {k: v.clone() for k, v in res.trainer.model.state_dict().items()}}
    if res.recorder is not None:
        m = res.recorder.meta()
        out.update(recorder_s=m["recorder_seconds"], probe_s=m["probe_seconds"], ms_per_step=m["ms_per_step"],
                   steps_measured=m["optimizer_steps_measured"], rows=len(res.recorder.rows))
    if res.test_stage is not None:
        out["test_stage_s"] = res.test_stage.seconds
    return out


def main(argv: list[str] | None = None) -> int:
    import torch

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=1, help="pairs of runs (ABBA order from the second on)")
    p.add_argument("--probe", type=int, default=512)
    p.add_argument("--no-test-stage", action="store_true")
    p.add_argument("--twin", action="store_true", help="train on the batched twin reciperl/CartPole-v1")
    p.add_argument("--test-every", type=int, default=1, help="test stage before every N-th collection (default 1)")
    a = p.parse_args(argv)
    root = tempfile.mkdtemp(prefix="infoplane_overhead_")
    _run(False, 2048, a.seed, root, "warmup", 0, False)  # imports and first-call costs
    base, rec = [], []
    for i in range(a.repeats):
        order = (False, True) if i % 2 == 0 else (True, False)
        for record in order:
            r = _run(record, a.steps, a.seed, root, f"{'rec' if record else 'base'}{i}", a.probe, not a.no_test_stage, a.twin, a.test_every)
            (rec if record else base).append(r)
    same = all(torch.equal(b["weights"][k], r["weights"][k]) for b in base for r in rec for k in b["weights"])
    wb = sum(b["wall"] for b in base) / len(base)
    wr = sum(r["wall"] for r in rec) / len(rec)
    r0 = rec[-1]
    try:
        load = os.getloadavg()
    except OSError:  # pragma: no cover
        load = (float("nan"),) * 3
    print(f"Command: `python benchmarks/infoplane_overhead.py --steps {a.steps} --seed {a.seed} --repeats {a.repeats}"
          f"{' --twin' if a.twin else ''}{f' --test-every {a.test_every}' if a.test_every != 1 else ''}`\n")
    print("| run | wall s (training loop) | CPU s of the process (whole run) |\n|---|---|---|")
    for i, b in enumerate(base):
        print(f"| without recorder #{i} | {b['wall']:.1f} | {b['cpu']:.1f} |")
    for i, r in enumerate(rec):
        print(f"| with recorder + test stage #{i} | {r['wall']:.1f} | {r['cpu']:.1f} |")
    cb = sum(b["cpu"] for b in base) / len(base)
    cr = sum(r["cpu"] for r in rec) / len(rec)
    print(f"\nratio (mean recorded / mean baseline): wall {wr / wb:.2f}x, CPU time {cr / cb:.2f}x  (target <= 2.5x; "
          "CPU time does not count the time other processes hold the cores)")
    print(f"recorder: {r0['recorder_s']:.1f} s over {r0['steps_measured']:,} optimiser steps = "
          f"{r0['ms_per_step']:.2f} ms/step (probe excluded), probe {r0['probe_s']:.1f} s, "
          f"test stage {r0.get('test_stage_s', 0.0):.1f} s, {r0['rows']} rows")
    print(f"final weights bit-identical with and without the recorder: {same}")
    print(f"load average at the end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (on {os.cpu_count()} cores)")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
