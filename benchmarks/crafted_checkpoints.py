"""Count the crafted-checkpoint corpus's outcomes: clean (one ``error:`` line), tracebacks, silent accepts.

The corpus is the one of ``tests/io/test_crafted_checkpoints.py`` (checkpoints with a valid SHA-256
and wrong contents, through every loader of every learner kind); this script runs every case of it
outside pytest and classifies each, so the same corpus can be counted on any checkout::

    python -m benchmarks.crafted_checkpoints --show          # this code, from the repository root

    # an older reciperl on today's corpus: a copy of this script run from outside the repository
    cp benchmarks/crafted_checkpoints.py /tmp/count.py && cd /tmp && \
        PYTHONPATH=/path/to/older/checkout python /tmp/count.py --tests /path/to/this/tests/io/test_crafted_checkpoints.py

(as a module: ``benchmarks/profile.py`` would shadow the standard library's ``profile`` for a script
run from that folder). ``--tests`` names the corpus file, by default this checkout's. Prints the
counts for the 180-case corpus and for the other 270 loader x kind cases.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import shutil
import sys
import tempfile
import time
from pathlib import Path


class _Capture:
    """What pytest's ``capsys`` gives the corpus's helpers: ``readouterr().err``."""

    def __init__(self) -> None:
        self.err = io.StringIO()

    def readouterr(self):  # noqa: ANN201
        out = type("Captured", (), {"err": self.err.getvalue(), "out": ""})()
        self.err.seek(0)
        self.err.truncate()
        return out


def classify(t, loader: str, kind: str, mutation: str, workspace: Path) -> tuple[str, str]:  # noqa: ANN001 - the corpus module
    run = workspace / kind
    path = t._checkpoint(run, loader, kind)
    original = path.read_bytes()
    cap = _Capture()
    try:
        t._craft(path, mutation)
        with contextlib.redirect_stderr(cap.err), contextlib.redirect_stdout(io.StringIO()):
            try:
                outcome, err = t._run_loader(loader, kind, run, workspace / "out", cap)
            except BaseException as e:  # noqa: BLE001 - a traceback is what is counted
                return "traceback", f"{type(e).__name__}: {' '.join(str(e).split())[:160]}"
    finally:
        path.write_bytes(original)
    if outcome == "accepted":
        return "silent accept", ""
    return ("clean" if t._one_clear_line(err) else "not one line"), err.strip().replace("\n", " | ")[:160]


def main() -> int:
    p = argparse.ArgumentParser()
    here = Path(__file__).resolve().parent.parent / "tests" / "io" / "test_crafted_checkpoints.py"
    p.add_argument("--tests", default=str(here), help="the corpus file (default: this checkout's)")
    p.add_argument("--show", action="store_true", help="print every case that is not clean")
    a = p.parse_args()
    import torch

    torch.set_num_threads(1)
    spec = importlib.util.spec_from_file_location("crafted_corpus", a.tests)
    t = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(t)  # type: ignore[union-attr]
    t0 = time.perf_counter()
    root = Path(tempfile.mkdtemp(prefix="crafted-"))
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        runs = t._build(root / "runs")
    work = root / "work"
    for kind, run in runs.items():
        shutil.copytree(run, work / kind)
    counts: dict[str, dict[str, int]] = {"corpus (180)": {}, "other pairs (270)": {}}
    for group, paths in (("corpus (180)", t.FAST_PATHS), ("other pairs (270)", t.SLOW_PATHS)):
        for loader, kind in paths:
            for m in t.MUTATIONS:
                outcome, msg = classify(t, loader, kind, m, work)
                counts[group][outcome] = counts[group].get(outcome, 0) + 1
                if a.show and outcome != "clean":
                    print(f"{outcome:14s} {loader}-{kind}-{m}: {msg}")
    shutil.rmtree(root, ignore_errors=True)
    for group, c in counts.items():
        print(f"{group}: tried {sum(c.values())}, clean {c.get('clean', 0)}, not one line {c.get('not one line', 0)}, "
              f"tracebacks {c.get('traceback', 0)}, silent accepts {c.get('silent accept', 0)}")
    print(f"wall time {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
