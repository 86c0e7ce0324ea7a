"""Run the three benchmarks with their default arguments, in sequence, and write ``summary.md``.

    python benchmarks/run_all.py            # the protocol (tens of minutes on 2 cores)
    python benchmarks/run_all.py --smoke    # tiny budgets, to check that everything runs

Each benchmark runs in its own fresh Python process (one after the other, never in parallel).
``benchmarks/out/summary.md`` holds the exact commands and every table, ready for BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import subprocess
import sys
import time
from pathlib import Path

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]
sys.path.insert(0, os.path.dirname(_HERE))

from benchmarks import common as C  # noqa: E402

#: (name, script, default arguments written out in full, tiny smoke arguments)
BENCHMARKS = [
    ("cartpole_sb3", "benchmarks/cartpole_sb3.py", ["--steps", "100000", "--seeds", "0", "1", "2", "--threads", "1", "--eval-episodes", "20"],
     ["--steps", "4096", "--seeds", "0", "--eval-episodes", "5"]),
    ("hopper_sb3", "benchmarks/hopper_sb3.py", ["--steps", "100000", "--seeds", "0", "1", "2", "--threads", "1", "--eval-episodes", "10"],
     ["--steps", "4096", "--seeds", "0", "--eval-episodes", "3"]),
    ("profile", "benchmarks/profile.py", ["--envs", "CartPole-v1", "Hopper-v5", "--steps", "100000", "--seed", "0", "--threads", "1"],
     ["--steps", "4096"]),
]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="tiny budgets: checks that the scripts run, measures nothing")
    p.add_argument("--only", nargs="+", choices=[b[0] for b in BENCHMARKS], help="run a subset")
    p.add_argument("--out", default=None, help="output folder (default benchmarks/out)")
    args = p.parse_args(argv)
    C.require_sb3()
    out = Path(args.out) if args.out else C.OUT_DIR
    out.mkdir(parents=True, exist_ok=True)
    sections, commands, failed = [], [], []
    t_all = time.perf_counter()
    for name, script, full, smoke in BENCHMARKS:
        if args.only and name not in args.only:
            continue
        extra = (smoke if args.smoke else full) + (["--out", str(out)] if args.out else [])
        cmd = [sys.executable, script, *extra]
        shown = "python " + " ".join([script, *extra])
        commands.append(shown)
        print(f"\n===== {shown}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call(cmd, cwd=C.ROOT)
        took = time.perf_counter() - t0
        md = out / f"{name}.md"
        if rc != 0:
            failed.append(name)
            sections.append(f"### {name}\n\n**FAILED (exit {rc}) after {took:.0f} s** -- see the console output.\n")
        elif md.exists():
            sections.append(md.read_text() + f"\n_(took {took:.0f} s)_\n")
    total = time.perf_counter() - t_all
    v, m = C.versions(), C.machine()
    head = ["# reciperl vs Stable-Baselines3: speed and returns", ""]
    if args.smoke:
        head += ["**SMOKE RUN (tiny budgets): these numbers check that the scripts run; they are not results.**", ""]
    head += [
        f"Generated {dt.datetime.now().isoformat(timespec='seconds')} by `python benchmarks/run_all.py"
        + (" --smoke" if args.smoke else "") + f"` in {total / 60:.1f} min.",
        "",
        f"Machine: {m['cpu']}, {m['cpu_count']} logical CPUs, {m['platform']}; "
        + ", ".join(f"{k} {val}" for k, val in v.items()) + ".",
        "",
        "Protocol: both libraries in the same process per benchmark, same torch thread count (`--threads`), "
        "an untimed warm-up run of each first, libraries alternating per seed, training wall time only "
        "(construction and evaluation excluded), deterministic evaluation with the same seeds and protocol "
        "for both. The benchmarks ran one after another; other load on the machine affects both libraries alike "
        "but not the absolute numbers. See `benchmarks/README.md`.",
        "",
        "Commands (from the repository root, in this order):",
        "",
        "```bash",
        *commands,
        "```",
        "",
    ]
    text = "\n".join(head) + "\n" + "\n".join(sections)
    (out / "summary.md").write_text(text)
    print(f"\n[written] {out / 'summary.md'}" + (f"; FAILED: {', '.join(failed)}" if failed else ""), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
