"""The one progress display: the lines outside a terminal (every few seconds, ETA, latest evaluation) and the bar."""

from __future__ import annotations

import io

from reciperl.io.progress import ProgressDisplay, eta_seconds, format_seconds


class Clock:
    """A fake time source the test moves by hand."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_eta_is_the_elapsed_time_scaled_by_the_work_left():
    assert eta_seconds(10.0, 25, 100) == 30.0  # 25 units in 10 s: 75 left take 30 s
    assert eta_seconds(10.0, 60, 100, initial=50) == 40.0  # a resumed run: 10 units in 10 s, 40 left
    assert eta_seconds(5.0, 50, 100, initial=50) is None  # no progress yet: no estimate
    assert eta_seconds(3.0, 100, 100) == 0.0


def test_seconds_read_as_a_person_reads_a_wait():
    assert [format_seconds(s) for s in (4.4, 59.6, 200, 7500)] == ["4 s", "1 min 00 s", "3 min 20 s", "2 h 05 min"]


def test_outside_a_terminal_one_line_every_interval_with_eta_and_the_latest_evaluation():
    out, clock = io.StringIO(), Clock()
    d = ProgressDisplay("CartPole-v1", 1000, "step", interval=5.0, stream=out, tty=False, clock=clock)
    clock.t += 2.0
    d.update(100, {"SPS": "50", "return": "20.0"})  # the first update always writes
    clock.t += 2.0
    d.update(200, {"SPS": "50", "return": "25.0"}, evaluation=31.5)  # 2 s after the last line: none
    clock.t += 4.0
    d.update(400, {"SPS": "50", "return": "40.0"})  # 6 s after: a line, the evaluation of step 200 on it
    clock.t += 1.0
    d.update(1000, {"SPS": "60", "return": "90.0"})  # the end always writes, without an ETA
    assert out.getvalue().splitlines() == [
        "[CartPole-v1] step 100/1,000 (10%) | 50 SPS | return 20.0 | 2 s | ETA 18 s",
        "[CartPole-v1] step 400/1,000 (40%) | 50 SPS | return 40.0 | 8 s | ETA 12 s | eval 31.5 @ 200",
        "[CartPole-v1] step 1,000/1,000 (100%) | 60 SPS | return 90.0 | 9 s | eval 31.5 @ 200",
    ]


def test_interval_zero_writes_every_update_and_a_resumed_run_counts_its_own_rate():
    out, clock = io.StringIO(), Clock()
    d = ProgressDisplay("tune s", 4, "trial", initial=2, interval=0.0, stream=out, tty=False, clock=clock)
    clock.t += 30.0
    d.update(3, {"": "#2 complete: 0.50 (best 0.70)"})
    assert out.getvalue() == "[tune s] trial 3/4 (75%) | #2 complete: 0.50 (best 0.70) | 30 s | ETA 30 s\n"


def test_on_a_terminal_a_bar_with_the_evaluation_in_its_postfix():
    out = io.StringIO()
    d = ProgressDisplay("CartPole-v1", 1000, "step", stream=out, tty=True)
    d.update(500, {"SPS": "50"}, evaluation=42.0)
    assert d.bar is not None and d.bar.n == 500 and d.bar.total == 1000
    assert d.bar.postfix == "SPS=50, eval=42.0"
    d.close()
    assert "500/1000" in out.getvalue() and d.bar is None
