"""Win rates by training stage: the temporal-overfitting signature of a self-play run.

Chapter 5 of "Autonomous Drone Control: A Reinforcement Learning Approach" (Hansen) reads its
win-rate heatmaps (rows: one side's checkpoints, columns: the other side's, both by training stage)
for *temporal overfitting*: IPPO defenders win mostly against attackers of their own training stage
and decline against earlier ones late in training, while S-IPPO's defenders, which also trained
against frozen earlier attackers, keep winning against them. :func:`stage_win_rates` condenses such a
heatmap into three numbers per player group: the mean win rate of row player ``i`` against column
players ``j < i - w`` (earlier), ``|i - j| <= w`` (the same stage) and ``j > i + w`` (later), every
pair weighted equally, for a window of ``w`` chunks (0: only ``j = i`` is the same stage; a window of
10 % of the chunks keeps a checkpoint's near neighbours, which trained against nearly the same
opponent, out of "earlier" and "later"). Row ``i`` and column ``i`` must be the same stage (the two
sides' members of one chunk).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reciperl.selfplay.ratings import MatchResults


@dataclass(frozen=True)
class StageWinRates:
    """Mean win rates of the row players against earlier, same-stage and later column players."""

    earlier: float
    """Mean over pairs ``(i, j)``, ``j < i - window``, of row ``i``'s win rate against column ``j`` (NaN if none)."""
    same: float
    """Mean over pairs ``|i - j| <= window`` (with ``window`` 0: row ``i`` against column ``i``)."""
    later: float
    """Mean over pairs ``j > i + window`` (NaN if none)."""
    pairs: tuple[int, int, int]
    """How many pairs (with games) each mean is over: earlier, same, later."""


def stage_win_rates(results: MatchResults, rows_from: int = 0, draws_as_half: bool = False,
                    window: int = 0) -> StageWinRates:
    """The earlier / same / later win rates of ``results``' row players (by stage) against its column players.

    ``results`` has rows and columns in training order with row ``k`` and column ``k`` of the same
    stage (e.g. ``TournamentResults.defender_view()`` of a run's own populations); only the first
    ``min(rows, cols)`` of each are used (extra members such as scripted controllers come last).
    ``rows_from`` keeps row players from that stage on (e.g. the second half of training).
    ``draws_as_half`` counts a draw as half a win. ``window`` (chunks, >= 0) widens "the same stage" to
    ``|i - j| <= window``.
    """
    if not isinstance(results, MatchResults):
        raise TypeError(f"stage_win_rates needs MatchResults (e.g. TournamentResults.defender_view()), got "
                        f"{type(results).__name__}")
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 0:
        raise ValueError(f"window={window!r} must be a whole number of chunks >= 0")
    n = min(results.shape)
    if not 0 <= rows_from < n:
        raise ValueError(f"rows_from={rows_from} must be in [0, {n}): the results have {n} stages")
    w = results.win_rate(draws_as_half=draws_as_half)[:n, :n]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    keep = (i >= rows_from) & np.isfinite(w)

    def mean(mask: np.ndarray) -> tuple[float, int]:
        m = keep & mask
        return (float(w[m].mean()) if m.any() else float("nan")), int(m.sum())

    (e, ne), (s, ns), (later, nl) = mean(j < i - window), mean(np.abs(i - j) <= window), mean(j > i + window)
    return StageWinRates(e, s, later, (ne, ns, nl))


__all__ = ["StageWinRates", "stage_win_rates"]
