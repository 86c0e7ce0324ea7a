"""benchmarks/infoplane_phases.py: the phase definitions, on a hand-made table."""

from __future__ import annotations

import numpy as np

from benchmarks.infoplane_phases import classify, spans


def _table() -> dict[str, np.ndarray]:
    e = np.arange(490, dtype=float)
    before = e < 190
    t = {"global_epoch": e,
         # I(X;h2): 3.0 during updates 1–3, 2.0 from epoch 190 on (a fall of 1.0 in span 1, 0 in span 2)
         "mi_X_h2": np.where(e < 30, 3.0, np.where(before, 2.5, 2.0)),
         # I(h2;Ŷ): flat until the last 20 epochs, then +0.5 (fitting in span 2)
         "mi_h2_Yhat": np.where(e >= 470, 1.5, 1.0),
         # the control moves by 0.2 in span 1 and not at all in span 2
         "mi_X_Y": np.where(e < 30, 0.7, 0.5),
         # the shuffle null: 0.1 wide for I(X;h2), 0.6 wide for I(h2;Ŷ) (NaN where not measured)
         "null_lo_X_h2": np.where(e % 10 == 0, -0.05, np.nan), "null_hi_X_h2": np.where(e % 10 == 0, 0.05, np.nan),
         "null_lo_h2_Yhat": np.where(e % 10 == 0, -0.3, np.nan), "null_hi_h2_Yhat": np.where(e % 10 == 0, 0.3, np.nan)}
    return t


def test_spans_are_window_means():
    t = _table()
    assert spans(t, "", "X_h2") == (-1.0, 0.0)  # mean of epochs 0–29 → 190–209 → 470–489
    assert spans(t, "", "h2_Yhat") == (0.0, 0.5)


def test_a_change_counts_beyond_the_control_and_the_null():
    t = _table()
    c = classify(t, "", "h2", "Yhat")
    assert c["order"] == "compression → none"  # +0.5 is below the 0.6-wide null of I(h2;Ŷ)
    assert np.allclose(c["control"], (-0.2, 0.0)) and np.allclose(c["null"], (0.1, 0.6))
    t["null_lo_h2_Yhat"], t["null_hi_h2_Yhat"] = t["null_lo_X_h2"], t["null_hi_X_h2"]
    assert classify(t, "", "h2", "Yhat")["order"] == "compression → fitting"
    t["mi_X_Y"] = np.where(t["global_epoch"] < 30, 1.9, 0.5)  # the control falls by 1.4: more than I(X;h2)
    assert classify(t, "", "h2", "Yhat")["order"] == "none → fitting"
