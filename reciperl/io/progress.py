"""The one progress display of every long command (train, resume, selfplay, imitate, collect, infoplane,
tournament, tune, sweep run).

On a terminal it is a live tqdm bar (its own rate and ETA, the latest fields and evaluation as the
postfix); anywhere else (a log file, ``nohup``, CI) it is one line every ``interval`` seconds, the
first and the last update always included::

    [CartPole-v1] step 40,960/100,352 (41%) | 9,870 SPS | return 212.4 | 4 s | ETA 6 s | eval 187.0 @ 36,864

The ETA is the elapsed time scaled by the work left over the work done since the display started
(``elapsed * (total - done) / (done - initial)``): a resumed run counts only its own progress. The
latest evaluation stays on every line until a newer one replaces it. The last line (``done ==
total``) drops the ETA. Lines go to stderr by default: stdout keeps the commands' results.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Callable, TextIO


def eta_seconds(elapsed: float, done: float, total: float, initial: float = 0.0) -> float | None:
    """Seconds left at the rate so far: ``elapsed * (total - done) / (done - initial)``; None before any progress."""
    if done <= initial or total <= 0:
        return None
    return max(0.0, elapsed * (total - done) / (done - initial))


def format_seconds(s: float) -> str:
    """``42 s``, ``3 min 20 s``, ``2 h 05 min``: the units a person reads a wait in."""
    s = int(round(s))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {(s % 3600) // 60:02d} min"


class ProgressDisplay:
    """Progress of ``total`` units of work (``unit``: step, round, game, trial, run, episode).

    Args:
        label: what runs, shown in brackets (an env id, ``tournament``, ``tune NAME``).
        total: the units the command will do.
        unit: the unit's name, in the lines and on the bar.
        initial: units done before this display started (a resumed run); the ETA counts from here.
        interval: seconds between two lines outside a terminal (0: a line at every update).
        stream: where it writes (default stderr).
        tty: a live bar (True) or lines (False); default: whether ``stream`` is a terminal.
        clock: the time source (tests pass a fake one).
    """

    def __init__(self, label: str, total: int, unit: str = "step", initial: int = 0, interval: float = 5.0,
                 stream: TextIO | None = None, tty: bool | None = None, clock: Callable[[], float] = time.perf_counter) -> None:
        self.label, self.total, self.unit, self.initial, self.interval = label, int(total), unit, int(initial), interval
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)()) if tty is None else tty
        self.clock = clock
        self.t0 = clock()
        self._last: float | None = None  # when the last line was written (None: none yet)
        self.done = self.initial
        self.evaluation: tuple[float, int] | None = None  # (the latest evaluation's value, at units done)
        self.bar: Any = None
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, initial=self.initial, unit=unit, dynamic_ncols=True, file=self.stream,
                            desc=f"[{label}]")

    def update(self, done: int, fields: dict[str, str] | None = None, evaluation: float | None = None) -> None:
        """``done`` units so far (absolute), the latest ``fields`` and a new evaluation if one just
        happened; writes a line when one is due.

        ``fields``: name -> value as shown, in order (``{"return": "212.4"}`` shows ``return 212.4``);
        an upper-case name is a unit and follows its value (``{"SPS": "9,870"}`` shows ``9,870 SPS``);
        an empty name shows the value alone.
        """
        if evaluation is not None:
            self.evaluation = (float(evaluation), int(done))
        step, self.done = int(done) - self.done, int(done)
        if self.bar is not None:
            post = dict(fields or {})
            if self.evaluation is not None:
                post["eval"] = f"{self.evaluation[0]:.1f}"
            self.bar.update(step)
            self.bar.set_postfix(post, refresh=False)
            return
        now = self.clock()
        if self._last is None or now - self._last >= self.interval or self.done >= self.total:
            self._last = now
            print(self.line(fields, now), file=self.stream, flush=True)

    def line(self, fields: dict[str, str] | None = None, now: float | None = None) -> str:
        """The line outside a terminal: label, units done of total, fields, elapsed, ETA, latest evaluation."""
        now = self.clock() if now is None else now
        elapsed = now - self.t0
        pct = 100 * self.done / max(1, self.total)
        parts = [f"[{self.label}] {self.unit} {self.done:,}/{self.total:,} ({pct:.0f}%)"]
        parts += [(f"{v} {k}" if k.isupper() else f"{k} {v}") if k else v for k, v in (fields or {}).items()]
        parts.append(format_seconds(elapsed))
        eta = eta_seconds(elapsed, self.done, self.total, self.initial)
        if eta is not None and self.done < self.total:
            parts.append(f"ETA {format_seconds(eta)}")
        if self.evaluation is not None:
            parts.append(f"eval {self.evaluation[0]:.1f} @ {self.evaluation[1]:,}")
        return " | ".join(parts)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


__all__ = ["ProgressDisplay", "eta_seconds", "format_seconds"]
