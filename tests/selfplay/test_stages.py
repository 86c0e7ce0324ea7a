"""Win rates by training stage, by hand."""

import math

import numpy as np
import pytest

from reciperl.selfplay.ratings import MatchResults
from reciperl.selfplay.stages import stage_win_rates


def _results(wins: list[list[int]], losses: list[list[int]], draws: list[list[int]] | None = None) -> MatchResults:
    n, m = len(wins), len(wins[0])
    return MatchResults(tuple(f"d{k}" for k in range(n)), tuple(f"a{k}" for k in range(m)), np.array(wins),
                        np.array(losses), np.zeros((n, m), int) if draws is None else np.array(draws))


def test_three_stages_by_hand():
    # row win rates (4 games per pair):   a0    a1    a2
    #                               d0   1/4   0/4   2/4
    #                               d1   3/4   2/4   0/4
    #                               d2   4/4   1/4   3/4
    wins = [[1, 0, 2], [3, 2, 0], [4, 1, 3]]
    res = _results(wins, [[4 - w for w in r] for r in wins])
    s = stage_win_rates(res)
    assert s.earlier == pytest.approx((3 / 4 + 4 / 4 + 1 / 4) / 3)
    assert s.same == pytest.approx((1 / 4 + 2 / 4 + 3 / 4) / 3)
    assert s.later == pytest.approx((0 / 4 + 2 / 4 + 0 / 4) / 3)
    assert s.pairs == (3, 3, 3)
    late = stage_win_rates(res, rows_from=2)  # the last defender only
    assert (late.earlier, late.same) == (pytest.approx(5 / 8), pytest.approx(3 / 4))
    assert math.isnan(late.later) and late.pairs == (2, 1, 0)


def test_window_widens_the_same_stage_by_hand():
    # 4 x 4, one game per pair; row win (1) / loss (0):  a0 a1 a2 a3
    #                                               d0  1  0  0  1
    #                                               d1  1  1  0  0
    #                                               d2  0  1  1  0
    #                                               d3  1  1  0  1
    wins = [[1, 0, 0, 1], [1, 1, 0, 0], [0, 1, 1, 0], [1, 1, 0, 1]]
    res = _results(wins, [[1 - w for w in r] for r in wins])
    s = stage_win_rates(res, window=1)
    # earlier (j < i - 1): (2,0) (3,0) (3,1) -> 0, 1, 1
    assert s.earlier == pytest.approx(2 / 3) and s.pairs[0] == 3
    # same (|i - j| <= 1): 4 diagonal + 6 neighbours: 1+1+1+1 + (0,1)=0 (1,0)=1 (1,2)=0 (2,1)=1 (2,3)=0 (3,2)=0
    assert s.same == pytest.approx(6 / 10) and s.pairs[1] == 10
    # later (j > i + 1): (0,2) (0,3) (1,3) -> 0, 1, 0
    assert s.later == pytest.approx(1 / 3) and s.pairs[2] == 3
    assert stage_win_rates(res, window=3).pairs == (0, 16, 0)
    assert stage_win_rates(res, window=0) == stage_win_rates(res)


def test_draws_extra_columns_and_empty_pairs():
    # 2 defenders x 3 columns (the last one a scripted extra, ignored); pair (d1, a0) never played
    res = _results([[1, 0, 5], [0, 1, 5]], [[1, 2, 0], [0, 0, 0]], [[0, 2, 0], [0, 1, 0]])
    s = stage_win_rates(res)
    assert s.pairs == (0, 2, 1) and math.isnan(s.earlier)
    assert s.same == pytest.approx((1 / 2 + 1 / 2) / 2)
    assert stage_win_rates(res, draws_as_half=True).later == pytest.approx((0 + 0.5 * 2) / 4)


def test_bad_input():
    res = _results([[1]], [[0]])
    with pytest.raises(ValueError, match="rows_from"):
        stage_win_rates(res, rows_from=1)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="window"):
            stage_win_rates(res, window=bad)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="MatchResults"):
        stage_win_rates(np.ones((2, 2)))  # type: ignore[arg-type]
