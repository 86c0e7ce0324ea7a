"""Game records, sequential Elo (hand-computed updates, order dependence) and Bradley–Terry."""

import json
import math
import time

import numpy as np
import pytest

from reciperl.selfplay import BTRatings, EloRatings, MatchResults, bradley_terry, elo, elo_sequence


def _results():
    # two attackers (rows) against three defenders (columns)
    return MatchResults(("a0", "a1"), ("d0", "d1", "d2"),
                        wins_row=[[2, 0, 1], [0, 3, 0]], wins_col=[[1, 1, 0], [2, 0, 0]], draws=[[0, 1, 0], [1, 0, 0]])


def _expected(ra, rb):
    return 1 / (1 + 10 ** ((rb - ra) / 400))


# ---------------------------------------------------------------------------------------------- MatchResults
def test_match_results_counts_views_and_json_round_trip():
    r = _results()
    assert r.shape == (2, 3) and r.players == ("a0", "a1", "d0", "d1", "d2")
    assert r.games(0, 0) == 3 and r.games(0, 1) == 2 and r.games(1, 2) == 0 and r.total_games == 12
    assert r.wins_row.dtype == np.int64 and not r.wins_row.flags.writeable
    rate = r.win_rate()
    assert rate[0, 0] == pytest.approx(2 / 3) and rate[0, 1] == 0 and math.isnan(rate[1, 2])
    assert r.win_rate(draws_as_half=True)[0, 1] == pytest.approx(0.25)
    d = json.loads(json.dumps(r.to_dict()))
    assert MatchResults.from_dict(d) == r


def test_matches_yields_every_game_once():
    r = _results()
    games = list(r.matches())
    assert len(games) == r.total_games
    assert games[:3] == [("a0", "d0", 1.0), ("a0", "d0", 1.0), ("a0", "d0", 0.0)]
    assert MatchResults.from_matches(r.row_names, r.col_names, games) == r
    a, b, s = r.match_arrays()
    names = r.players
    assert [(names[i], names[j], x) for i, j, x in zip(a, b, s)] == games


def test_match_results_errors_name_the_fix():
    with pytest.raises(ValueError, match="no games"):
        MatchResults(("a",), ("b",), [[0]], [[0]], [[0]])
    with pytest.raises(ValueError, match=r"shape \(2, 3\) but there are 1 row and 3 column names"):
        MatchResults(("a",), ("x", "y", "z"), np.ones((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="distinct names"):
        MatchResults(("p",), ("p",), [[1]], [[0]], [[0]])
    with pytest.raises(ValueError, match="repeats 'a'"):
        MatchResults(("a", "a"), ("b",), [[1], [1]], [[0], [0]], [[0], [0]])
    with pytest.raises(ValueError, match="negative"):
        MatchResults(("a",), ("b",), [[-1]], [[2]], [[0]])
    with pytest.raises(ValueError, match="whole game counts"):
        MatchResults(("a",), ("b",), [[0.5]], [[0]], [[0]])
    d = _results().to_dict()
    with pytest.raises(ValueError, match="unknown keys 'wins'; the keys are row_names"):
        MatchResults.from_dict({**d, "wins": 1})
    d.pop("draws")
    with pytest.raises(ValueError, match="missing keys draws"):
        MatchResults.from_dict(d)
    with pytest.raises(ValueError, match="unknown player 'zz'"):
        MatchResults.from_matches(("a",), ("b",), [("zz", "b", 1.0)])
    with pytest.raises(ValueError, match="needs a MatchResults"):
        elo({"row_names": []})


# ---------------------------------------------------------------------------------------------- Elo
def test_one_win_from_1500_each_with_k_32_gives_1516_and_1484():
    r = MatchResults(("A",), ("B",), [[1]], [[0]], [[0]])
    e = elo(r, permutations=1)
    assert isinstance(e, EloRatings) and e.players == ("A", "B")
    assert e["A"] == pytest.approx(1516.0) and e["B"] == pytest.approx(1484.0)
    assert e.permutations == 1 and np.all(e.std == 0)
    # a draw between equals changes nothing
    assert elo(MatchResults(("A",), ("B",), [[0]], [[0]], [[1]]), permutations=3).rating == pytest.approx([1500, 1500])


def test_a_two_game_sequence_by_hand_and_its_order_dependence():
    # A beats B (1516 / 1484), then B beats A: E_B = 1 / (1 + 10^(32/400)) = 0.454078
    e_b = 1 / (1 + 10 ** (32 / 400))
    assert e_b == pytest.approx(0.454078, abs=1e-6)
    b = 1484 + 32 * (1 - e_b)
    a = 1516 - 32 * (1 - e_b)
    got = elo_sequence(["A", "B"], [("A", "B", 1.0), ("B", "A", 1.0)])
    assert got["A"] == pytest.approx(a) and got["B"] == pytest.approx(b)
    assert got["A"] == pytest.approx(1498.5305, abs=1e-4)
    # the other order gives the mirror image: sequential Elo depends on the order
    rev = elo_sequence(["A", "B"], [("B", "A", 1.0), ("A", "B", 1.0)])
    assert rev["A"] == pytest.approx(b) and rev["B"] == pytest.approx(a)
    # shuffled orders: the mean sits between the two, the std shows the order dependence
    r = MatchResults(("A",), ("B",), [[1]], [[1]], [[0]])
    e = elo(r, permutations=400, seed=0)
    assert set(np.round(e.samples[:, 0], 6)) == {round(a, 6), round(b, 6)}
    assert abs(e["A"] - 1500) < 0.5 and e.std[0] == pytest.approx(abs(b - 1500), rel=0.05)
    assert np.allclose(e.samples.sum(1), 3000)  # every update is zero-sum


def test_vectorised_elo_equals_the_reference_loop_for_each_order():
    r = _results()
    e = elo(r, k=24.0, initial=1200.0, permutations=7, seed=3)
    games = list(r.matches())
    m = len(games)
    order = np.random.default_rng(3).permuted(np.broadcast_to(np.arange(m), (7, m)), axis=1)
    for p in range(7):
        ref = elo_sequence(r.players, [games[t] for t in order[p]], k=24.0, initial=1200.0)
        assert np.allclose(e.samples[p], [ref[n] for n in r.players])
    assert np.allclose(e.rating, e.samples.mean(0)) and np.allclose(e.std, e.samples.std(0, ddof=1))
    # the given order once
    once = elo(r, permutations=1, shuffle=False)
    ref = elo_sequence(r.players, games)
    assert np.allclose(once.rating, [ref[n] for n in r.players])
    with pytest.raises(ValueError, match="permutations=1"):
        elo(r, permutations=5, shuffle=False)
    # the same seed gives the same numbers, a given generator is used as is
    assert np.array_equal(elo(r, seed=9).samples, elo(r, seed=9).samples)
    assert np.array_equal(elo(r, generator=np.random.default_rng(9)).samples, elo(r, seed=9).samples)


def test_elo_sides_and_the_stronger_player_rates_higher():
    r = MatchResults(("strong", "weak"), ("d",), [[9], [1]], [[1], [9]], [[0], [0]])
    e = elo(r, permutations=50)
    rows, rows_std = e.side("row")
    assert rows[0] > 1500 > rows[1] and rows_std.shape == (2,)
    assert e.side("col")[0].shape == (1,) and e.as_dict()["strong"][0] == pytest.approx(e["strong"])


def test_elo_50000_games_100_orders_in_seconds():
    rng = np.random.default_rng(0)
    w = rng.integers(0, 6, (100, 100))
    r = MatchResults(tuple(f"a{i}" for i in range(100)), tuple(f"d{j}" for j in range(100)), w, 5 - w,
                     np.zeros((100, 100), int))
    assert r.total_games == 50_000
    t = time.perf_counter()
    e = elo(r, permutations=100)
    dt = time.perf_counter() - t
    assert e.samples.shape == (100, 200) and np.allclose(e.samples.sum(1), 200 * 1500)
    assert dt < 20, f"{dt:.1f} s"  # ~1 s on one CPU core


# ---------------------------------------------------------------------------------------------- Bradley–Terry
def test_bradley_terry_on_the_three_player_win_matrix():
    w = [[0, 4, 2], [1, 0, 2], [3, 3, 0]]
    bt = bradley_terry(w)
    assert isinstance(bt, BTRatings) and bt.converged and bt.players == ("0", "1", "2")
    r0, r1, r2 = bt.rating
    assert r0 == pytest.approx(r2, abs=1e-6) and r0 > r1 + 100
    assert bt.rating.mean() == pytest.approx(1500)
    # the fit satisfies the likelihood equations W_i = Σ_j N_ij γ_i / (γ_i + γ_j) (smoothed counts)
    ws = np.asarray(w, float) + 0.01 * (1 - np.eye(3))
    n, g = ws + ws.T, bt.gamma
    assert np.allclose(ws.sum(1), (n * g[:, None] / (g[:, None] + g[None, :])).sum(1), atol=1e-8)
    # unsmoothed: the exact MLE, still r0 = r2 > r1
    exact = bradley_terry(w, smoothing=0)
    assert exact.rating[0] == pytest.approx(exact.rating[2], abs=1e-6) and exact.rating[0] > exact.rating[1]


def test_bradley_terry_of_match_results_pools_both_sides():
    r = MatchResults(("a0", "a1"), ("d0", "d1"), [[8, 6], [2, 1]], [[2, 4], [8, 9]], [[0, 0], [0, 0]])
    bt = bradley_terry(r, anchor="d0")
    assert bt.players == ("a0", "a1", "d0", "d1") and bt["d0"] == pytest.approx(1500)
    assert bt["a0"] > bt["a1"] and bt["d0"] < bt["d1"]
    rows, std = bt.side("row")
    assert np.array_equal(rows, bt.rating[:2]) and np.isnan(std).all()
    # a draw is half a win to each side: one draw equals one win each
    d = bradley_terry(MatchResults(("a",), ("b",), [[3]], [[1]], [[2]]), smoothing=0)
    w = bradley_terry(MatchResults(("a",), ("b",), [[4]], [[2]], [[0]]), smoothing=0)
    assert np.allclose(d.rating, w.rating)
    # 4 wins of 6 (draws as halves): 400 log10(2) apart
    assert d["a"] - d["b"] == pytest.approx(400 * math.log10(2), abs=1e-6)


def test_bradley_terry_bootstrap_interval():
    r = MatchResults(("a0", "a1"), ("d0", "d1"), [[8, 6], [2, 1]], [[2, 4], [8, 9]], [[0, 0], [0, 0]])
    bt = bradley_terry(r, bootstrap=100, seed=1)
    assert bt.samples.shape == (100, 4) and (bt.std > 0).all()
    assert (bt.ci_low < bt.rating).all() and (bt.rating < bt.ci_high).all()
    assert np.allclose(bt.samples.mean(1), 1500)  # each resample normalised the same way
    again = bradley_terry(r, bootstrap=100, seed=1)
    assert np.array_equal(again.samples, bt.samples)


def test_bradley_terry_errors():
    with pytest.raises(ValueError, match="square"):
        bradley_terry([[0, 1, 2]])
    with pytest.raises(ValueError, match="no games"):
        bradley_terry([[0, 0], [0, 0]])
    with pytest.raises(ValueError, match="zero diagonal"):
        bradley_terry([[1, 1], [1, 0]])
    with pytest.raises(ValueError, match="smoothing > 0"):
        bradley_terry([[0, 3], [0, 0]], smoothing=0)  # player 1 never wins: no finite MLE
    with pytest.raises(ValueError, match="anchor 'x'"):
        bradley_terry(_results(), anchor="x")
    with pytest.raises(ValueError, match="name each of the 2"):
        bradley_terry([[0, 1], [1, 0]], players=["a"])
