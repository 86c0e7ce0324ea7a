"""benchmarks/nav_gamble.py: the idealised flights' returns against closed forms."""

import math

import pytest

from benchmarks.nav_gamble import flight_value


def test_hover_and_an_immediate_crash_are_closed_forms():
    # hovering 8.2 m out: the same distance reward every step, a geometric series over 500 steps
    r = (15 * (1 - math.tanh(8.2 / 5)) + 15 * (1 - math.tanh(8.2 / 0.8))) * 0.02
    g = 0.99
    assert flight_value(0.0, g, -10.0, 1.0) == pytest.approx(r * (1 - g**500) / (1 - g), rel=1e-12)
    assert flight_value(2.0, g, -10.0, 1.0, crash_at=0) == -10.0  # a crash on the first step: the penalty alone
    # the progress term adds w times the distance closed, discounted: at most w x 8.2 m
    gain = flight_value(2.0, g, -10.0, 1.0) - flight_value(2.0, g, -10.0, 0.0)
    assert 0 < gain < 8.2
