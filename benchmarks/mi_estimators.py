"""Cost of the mutual-information estimators of :mod:`reciperl.analysis`.

    python benchmarks/mi_estimators.py                 # mi_pairs at N=64, mi at N=2000 and 20000
    python benchmarks/mi_estimators.py --large 0       # skip the slow N=20000 row

Row 1 is the Information-Plane workload after every optimiser step: a 64-sample minibatch with
X (4-D observation), h1, h2 (32-neuron tanh layers), Ŷ (2 logits), Y and Y_C (0/1 labels), and the 12
pairs (a, b) with a in [X, h1, h2] and b after a in [X, h1, h2, Ŷ, Y, Y_C], through ``mi_pairs``.
The other rows time ``mi`` on a 1-D correlated Gaussian pair with the torch and the k-d tree backend
(the latter needs scipy). Reports the best of ``--repeats`` timings (ms per call) at the given torch
thread count.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings
from collections.abc import Callable

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

import torch

from reciperl.analysis import DegenerateInputWarning, mi, mi_pairs


def best_ms(fn: Callable[[], object], calls: int, repeats: int) -> float:
    fn()  # warm-up: first-call costs stay out of the figure
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls)
    return 1e3 * best


def infoplane_batch(n: int, seed: int = 0) -> tuple[dict[str, torch.Tensor], list[tuple[str, str]]]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 4, generator=g) * torch.tensor([0.1, 0.5, 0.05, 0.5])
    h1 = torch.tanh(x @ torch.randn(4, 32, generator=g) * 3)
    h2 = torch.tanh(h1 @ torch.randn(32, 32, generator=g) / 4)
    logits = h2 @ torch.randn(32, 2, generator=g)
    variables = {"X": x, "h1": h1, "h2": h2, "Yhat": logits,
                 "Y": (logits[:, 1] > logits[:, 0]).float(), "Y_C": (x[:, 2] + 0.3 * x[:, 3] > 0).float()}
    names = list(variables)
    pairs = [(a, b) for i, a in enumerate(names[:3]) for b in names[i + 1:]]
    return variables, pairs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--repeats", type=int, default=5, help="timings per row; the best is reported")
    p.add_argument("--batch", type=int, default=64, help="minibatch size N for mi_pairs")
    p.add_argument("--medium", type=int, default=2000, help="N for the first mi row")
    p.add_argument("--large", type=int, default=20000, help="N for the second mi row (0: skip)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    warnings.simplefilter("ignore", DegenerateInputWarning)  # Y and Y_C are labels, on purpose

    variables, pairs = infoplane_batch(a.batch)
    rows = [(f"mi_pairs, {len(pairs)} pairs", a.batch, "torch",
             best_ms(lambda: mi_pairs(variables, pairs), 200, a.repeats))]
    try:
        import scipy.spatial  # noqa: F401
        methods = ["torch", "kdtree"]
    except ImportError:
        methods = ["torch"]
        print("scipy is not installed: no k-d tree rows (pip install scipy)")
    for n in (a.medium, a.large):
        if n <= 0:
            continue
        g = torch.Generator().manual_seed(1)
        z = torch.randn(n, 2, generator=g, dtype=torch.float64)
        x, y = z[:, 0], 0.8 * z[:, 0] + 0.6 * z[:, 1]
        for m in methods:
            calls = 3 if n <= 5000 else 1
            repeats = a.repeats if n <= 5000 else 1
            rows.append((f"mi 1-D vs 1-D = {mi(x, y, method=m):.3f} bits", n, m,
                         best_ms(lambda x=x, y=y, m=m: mi(x, y, method=m), calls, repeats)))

    print(f"\nCommand: `python benchmarks/mi_estimators.py {' '.join(argv if argv is not None else sys.argv[1:])}`"
          f" (torch {torch.__version__}, {a.threads} thread(s))\n")
    print("| call | N | backend | ms/call |\n|---|---|---|---|")
    for name, n, m, ms in rows:
        print(f"| {name} | {n} | {m} | {ms:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
