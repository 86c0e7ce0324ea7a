"""Ratings of checkpoint populations: game records, sequential Elo and Bradley–Terry.

A population evaluation plays every row player (e.g. the attacker checkpoints) against every column
player (the defender checkpoints). :class:`MatchResults` keeps the counts per pair: wins of the row
player, wins of the column player and draws. Row and column players are different players (an
attacker checkpoint and a defender checkpoint of the same training step are two players), and both
ratings below rate all of them in **one pool**: a game is always row vs column, so rows are compared
with each other only through the columns they played.

- :func:`elo`: sequential Elo as in chapter 5 of the thesis "Autonomous Drone Control: A
  Reinforcement Learning Approach" (Hansen) (from A. Elo, "The Rating of Chessplayers, Past and
  Present"): ``E_A = 1 / (1 + 10^((R_B − R_A) / 400))``, after each game ``R_A ← R_A + K (S_A − E_A)``,
  ``R_B ← R_B − K (S_A − E_A)`` with ``S ∈ {1, ½, 0}``. The result depends on the order of the games,
  so the games are shuffled and replayed ``permutations`` times (the thesis averages 8 orders; more
  give a steadier mean) and the mean and standard deviation over the orders are reported. All orders
  run at once: ratings are a ``[permutations, players]`` array and each of the sequential updates is
  a handful of numpy operations on ``permutations``-long vectors.
- :func:`bradley_terry`: the order-free maximum-likelihood model ``P(i beats j) = γ_i / (γ_i + γ_j)``
  fitted with the MM iteration of D. R. Hunter, "MM algorithms for generalized Bradley–Terry models"
  (2004), eq. 3: ``γ_i ← W_i / Σ_j N_ij / (γ_i + γ_j)``; rating ``400 log10 γ`` (the Elo scale:
  400 points = 10:1 odds). Bootstrap intervals resample each pair's games.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

_ELO_BLOCK = 128  # match orders replayed together by elo()
_KEYS = ("row_names", "col_names", "wins_row", "wins_col", "draws")


def _one_line(msg: str) -> str:
    return " ".join(msg.split())


# ---------------------------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class MatchResults:
    """Game counts of every (row player, column player) pair: row wins, column wins, draws."""

    row_names: tuple[str, ...]
    """Row players in display order (e.g. attacker checkpoints by training step)."""
    col_names: tuple[str, ...]
    """Column players in display order (e.g. defender checkpoints by training step)."""
    wins_row: np.ndarray
    """int64 ``[rows, cols]``: games of pair (i, j) won by row player i (read-only)."""
    wins_col: np.ndarray
    """int64 ``[rows, cols]``: games of pair (i, j) won by column player j (read-only)."""
    draws: np.ndarray
    """int64 ``[rows, cols]``: drawn games of pair (i, j) (read-only)."""

    def __post_init__(self) -> None:
        rows, cols = tuple(map(str, self.row_names)), tuple(map(str, self.col_names))
        for side, names in (("row_names", rows), ("col_names", cols)):
            if not names:
                raise ValueError(f"MatchResults.{side} is empty: give at least one player per side")
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise ValueError(f"MatchResults.{side} repeats {', '.join(map(repr, dup))}: give each player one name")
        both = sorted(set(rows) & set(cols))
        if both:
            raise ValueError(_one_line(f"MatchResults: {', '.join(map(repr, both))} named on both sides; row and column "
                                       "players are different players (rated in one pool), so give them distinct names, "
                                       "e.g. 'attacker/<step>' and 'defender/<step>'"))
        arrays = {}
        for name in ("wins_row", "wins_col", "draws"):
            a = np.asarray(getattr(self, name))
            if a.shape != (len(rows), len(cols)):
                raise ValueError(_one_line(f"MatchResults.{name} has shape {a.shape} but there are {len(rows)} row and "
                                           f"{len(cols)} column names: give one count per (row, column) pair, shape "
                                           f"({len(rows)}, {len(cols)})"))
            if a.dtype.kind not in "iub":
                if a.dtype.kind != "f" or not np.all(np.isfinite(a)) or not np.array_equal(a, np.round(a)):
                    raise ValueError(f"MatchResults.{name} must hold whole game counts, got dtype {a.dtype}")
            if (a < 0).any():
                raise ValueError(f"MatchResults.{name} has negative counts: counts of games are >= 0")
            a = a.astype(np.int64, copy=True)
            a.setflags(write=False)  # frozen: the counts cannot change under a rating computed from them
            arrays[name] = a
        if sum(int(a.sum()) for a in arrays.values()) == 0:
            raise ValueError("MatchResults holds no games (every count is 0): play at least one game before rating or plotting")
        object.__setattr__(self, "row_names", rows)
        object.__setattr__(self, "col_names", cols)
        for k, a in arrays.items():
            object.__setattr__(self, k, a)

    # ---------------------------------------------------------------- views
    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return len(self.row_names), len(self.col_names)

    @property
    def players(self) -> tuple[str, ...]:
        """The rating pool: row players, then column players."""
        return self.row_names + self.col_names

    @property
    def game_counts(self) -> np.ndarray:
        """int64 ``[rows, cols]``: games per pair."""
        return self.wins_row + self.wins_col + self.draws

    @property
    def total_games(self) -> int:
        return int(self.game_counts.sum())

    def games(self, i: int, j: int) -> int:
        """Games between row player ``i`` and column player ``j``."""
        return int(self.wins_row[i, j] + self.wins_col[i, j] + self.draws[i, j])

    def win_rate(self, draws_as_half: bool = False) -> np.ndarray:
        """float64 ``[rows, cols]``: fraction of pair (i, j)'s games won by row player i (NaN where no games).

        ``draws_as_half`` counts a draw as half a win (the row player's mean score) instead of as no win.
        """
        n = self.game_counts
        w = self.wins_row + (0.5 * self.draws if draws_as_half else 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, w / np.maximum(n, 1), np.nan)

    def matches(self) -> Iterator[tuple[str, str, float]]:
        """Every game exactly once as ``(row player, column player, row player's score ∈ {1, 0.5, 0})``.

        Pairs in row-major order; within a pair the row player's wins, then the draws, then its losses.
        """
        for i, r in enumerate(self.row_names):
            for j, c in enumerate(self.col_names):
                for score, k in ((1.0, self.wins_row[i, j]), (0.5, self.draws[i, j]), (0.0, self.wins_col[i, j])):
                    for _ in range(int(k)):
                        yield r, c, score

    def match_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The games of :meth:`matches` as arrays, in the same order: row-player pool index ``[M]``,
        column-player pool index ``[M]`` (offset by the number of rows) and the row player's score ``[M]``."""
        n_rows = len(self.row_names)
        counts = np.stack((self.wins_row, self.draws, self.wins_col), -1).reshape(-1)  # [(i, j, outcome)]
        i, j, o = np.unravel_index(np.arange(counts.size), self.wins_row.shape + (3,))
        rep = np.repeat
        return rep(i, counts), rep(j, counts) + n_rows, rep(np.array([1.0, 0.5, 0.0])[o], counts)

    # ---------------------------------------------------------------- (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        """JSON-able: names as lists, counts as nested lists of ints."""
        return {"row_names": list(self.row_names), "col_names": list(self.col_names),
                "wins_row": self.wins_row.tolist(), "wins_col": self.wins_col.tolist(), "draws": self.draws.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MatchResults:
        """The inverse of :meth:`to_dict`; unknown or missing keys are a ``ValueError``."""
        if not isinstance(d, dict):
            raise ValueError(f"MatchResults.from_dict needs a dict with keys {', '.join(_KEYS)}, got {type(d).__name__}")
        unknown = sorted(set(d) - set(_KEYS))
        if unknown:
            raise ValueError(f"MatchResults.from_dict: unknown keys {', '.join(map(repr, unknown))}; "
                             f"the keys are {', '.join(_KEYS)}")
        missing = [k for k in _KEYS if k not in d]
        if missing:
            raise ValueError(f"MatchResults.from_dict: missing keys {', '.join(missing)}; the keys are {', '.join(_KEYS)}")
        return cls(tuple(d["row_names"]), tuple(d["col_names"]), np.asarray(d["wins_row"]), np.asarray(d["wins_col"]),
                   np.asarray(d["draws"]))

    @classmethod
    def from_matches(cls, row_names: Sequence[str], col_names: Sequence[str],
                     games: Iterable[tuple[str, str, float]]) -> MatchResults:
        """Counts from individual games ``(row player, column player, row player's score ∈ {1, 0.5, 0})``."""
        ri = {n: k for k, n in enumerate(row_names)}
        ci = {n: k for k, n in enumerate(col_names)}
        counts = np.zeros((3, len(ri), len(ci)), np.int64)  # wins_row, wins_col, draws
        slot = {1.0: 0, 0.0: 1, 0.5: 2}
        for r, c, s in games:
            if r not in ri or c not in ci:
                bad = r if r not in ri else c
                raise ValueError(f"MatchResults.from_matches: game of unknown player {bad!r}; list it in row_names or col_names")
            if float(s) not in slot:
                raise ValueError(f"MatchResults.from_matches: score {s!r} is not 1 (row win), 0.5 (draw) or 0 (column win)")
            counts[slot[float(s)], ri[r], ci[c]] += 1
        return cls(tuple(row_names), tuple(col_names), counts[0], counts[1], counts[2])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MatchResults):
            return NotImplemented
        return (self.row_names == other.row_names and self.col_names == other.col_names
                and all(np.array_equal(getattr(self, k), getattr(other, k)) for k in ("wins_row", "wins_col", "draws")))

    __hash__ = None  # type: ignore[assignment]  # mutable-looking arrays: not hashable


def _check_results(results: Any, where: str) -> MatchResults:
    if not isinstance(results, MatchResults):
        raise ValueError(f"{where} needs a MatchResults (build one with MatchResults(...) or MatchResults.from_dict), "
                         f"got {type(results).__name__}")
    return results


# ---------------------------------------------------------------------------------------------- ratings
@dataclass(frozen=True, eq=False)
class Ratings:
    """Ratings of one pool of players (row players first, then column players)."""

    players: tuple[str, ...]
    """The pool: row players, then column players (``MatchResults.players``)."""
    rating: np.ndarray
    """float64 ``[players]``: the point rating (Elo: mean over the match orders; Bradley–Terry: the fit)."""
    std: np.ndarray
    """float64 ``[players]``: spread (Elo: std over the orders; Bradley–Terry: bootstrap std, NaN without bootstrap)."""
    n_rows: int
    """How many of ``players`` are row players."""

    def __getitem__(self, name: str) -> float:
        try:
            return float(self.rating[self.players.index(name)])
        except ValueError:
            raise KeyError(f"no player {name!r} in these ratings") from None

    def side(self, which: str) -> tuple[np.ndarray, np.ndarray]:
        """``(rating, std)`` of the ``"row"`` or ``"col"`` players, in their results order (e.g. by training step)."""
        if which not in ("row", "col"):
            raise ValueError(f"side must be 'row' or 'col', not {which!r}")
        s = slice(0, self.n_rows) if which == "row" else slice(self.n_rows, None)
        return self.rating[s], self.std[s]

    def as_dict(self) -> dict[str, tuple[float, float]]:
        """``{player: (rating, std)}``."""
        return {p: (float(r), float(s)) for p, r, s in zip(self.players, self.rating, self.std)}


@dataclass(frozen=True, eq=False)
class EloRatings(Ratings):
    """Sequential Elo over shuffled match orders (mean ± std across the orders)."""

    samples: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """float64 ``[permutations, players]``: the final ratings of each match order."""
    k: float = 32.0
    """The K factor of ``R ← R + K (S − E)``."""
    initial: float = 1500.0
    """Every player's rating before its first game."""

    @property
    def permutations(self) -> int:
        return int(self.samples.shape[0])


def elo_sequence(players: Sequence[str], games: Iterable[tuple[str, str, float]], k: float = 32.0,
                 initial: float = 1500.0) -> dict[str, float]:
    """Elo ratings after playing ``games`` ``(A, B, S_A)`` in the given order (one order; the reference loop).

    ``E_A = 1 / (1 + 10^((R_B − R_A) / 400))``, ``R_A += K (S_A − E_A)``, ``R_B −= K (S_A − E_A)``.
    """
    r = {p: float(initial) for p in players}
    for a, b, s in games:
        if a not in r or b not in r:
            raise ValueError(f"elo_sequence: game of unknown player {a if a not in r else b!r}; list it in players")
        e = 1.0 / (1.0 + 10.0 ** ((r[b] - r[a]) / 400.0))
        d = k * (float(s) - e)
        r[a] += d
        r[b] -= d
    return r


def elo(results: MatchResults, k: float = 32.0, initial: float = 1500.0, permutations: int = 100, seed: int = 0,
        generator: np.random.Generator | None = None, shuffle: bool = True) -> EloRatings:
    """Sequential Elo of every player of ``results``, mean ± std over ``permutations`` shuffled match orders.

    Each order is one ``numpy.random.Generator`` permutation of all games (``generator``, or
    ``default_rng(seed)``); ``shuffle=False`` plays the games once in :meth:`MatchResults.matches`
    order (``permutations`` must then be 1). Vectorised across the orders, 128 at a time: ratings
    are an ``[orders, players]`` array (flattened), and game ``t`` of every order is one gather, one
    expected score and two scatters on ``orders``-long vectors (no two orders touch the same entry,
    so the scatters are plain assignments). 50,000 games × 100 orders take about a second on one CPU
    core; memory is about 20 bytes per game and order of a block.
    """
    results = _check_results(results, "elo")
    if not (k > 0 and math.isfinite(k)):
        raise ValueError(f"elo: k must be a positive number, got {k!r}")
    if permutations < 1:
        raise ValueError(f"elo: permutations must be >= 1, got {permutations!r}")
    if not shuffle and permutations != 1:
        raise ValueError("elo: shuffle=False replays one fixed order; pass permutations=1")
    a_idx, b_idx, score = results.match_arrays()
    m, p = a_idx.size, len(results.players)
    rng = generator if generator is not None else np.random.default_rng(seed)
    c = math.log(10.0) / 400.0  # 10^(x/400) = exp(c·x)
    blocks = []
    for start in range(0, permutations, _ELO_BLOCK):  # blocks of orders bound the memory (~20 bytes per game and order)
        nb = min(_ELO_BLOCK, permutations - start)
        if shuffle:
            order = rng.permuted(np.broadcast_to(np.arange(m, dtype=np.int64), (nb, m)), axis=1)
        else:
            order = np.arange(m, dtype=np.int64)[None]
        # game-major layouts: step t reads one contiguous row of each ([M, orders]); flat indices into
        # the [orders · players] ratings
        base = (np.arange(nb, dtype=np.int64) * p)[:, None]
        fa = np.ascontiguousarray((a_idx[order] + base).T)  # intp: numpy would convert int32 indices every step
        fb = np.ascontiguousarray((b_idx[order] + base).T)
        sc = np.ascontiguousarray(score[order].T.astype(np.float32))  # 0, 0.5, 1 are exact in float32
        del order
        r = np.full(nb * p, float(initial))
        for t in range(m):
            ia, ib = fa[t], fb[t]
            ra, rb = r[ia], r[ib]
            d = k * (sc[t] - 1.0 / (1.0 + np.exp(c * (rb - ra))))
            r[ia] = ra + d
            r[ib] = rb - d
        blocks.append(r.reshape(nb, p))
    samples = np.concatenate(blocks)
    std = samples.std(0, ddof=1) if permutations > 1 else np.zeros(p)
    return EloRatings(results.players, samples.mean(0), std, len(results.row_names), samples, float(k), float(initial))


# ---------------------------------------------------------------------------------------------- Bradley–Terry
@dataclass(frozen=True, eq=False)
class BTRatings(Ratings):
    """Bradley–Terry maximum-likelihood ratings (Hunter's MM), with bootstrap spread when asked."""

    gamma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """float64 ``[players]``: the strengths γ (geometric mean 1), ``P(i beats j) = γ_i / (γ_i + γ_j)``."""
    ci_low: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """float64 ``[players]``: lower bootstrap percentile of the rating (NaN without bootstrap)."""
    ci_high: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """float64 ``[players]``: upper bootstrap percentile of the rating (NaN without bootstrap)."""
    samples: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """float64 ``[bootstrap, players]``: the ratings of each bootstrap resample (empty without bootstrap)."""
    smoothing: float = 0.01
    """Added to every win count of every pair that can meet (both directions)."""
    iterations: int = 0
    """MM iterations the fit took."""
    converged: bool = True
    """Whether the fit met ``tol`` within the iteration limit."""


def _pairs_from_results(results: MatchResults) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every (row, column) pair: pool indices i, j, i's wins, j's wins, draws (all ``[rows · cols]``)."""
    nr, nc = results.shape
    i, j = np.meshgrid(np.arange(nr), np.arange(nc) + nr, indexing="ij")
    return (nr + nc, i.ravel(), j.ravel(), results.wins_row.ravel().astype(float), results.wins_col.ravel().astype(float),
            results.draws.ravel().astype(float))


def _pairs_from_matrix(w: np.ndarray) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every unordered pair i < j of a square win matrix ``w[i, j]`` (wins of i over j; no draws)."""
    p = w.shape[0]
    i, j = np.triu_indices(p, 1)
    return p, i, j, w[i, j].astype(float), w[j, i].astype(float), np.zeros(i.size)


def _strongly_connected(win: np.ndarray) -> bool:
    """Whether every player reaches every other along "beat" edges (Hunter's condition for a finite MLE)."""
    adj = win > 0
    for a in (adj, adj.T):
        seen = np.zeros(len(a), bool)
        seen[0] = True
        frontier = seen.copy()
        while frontier.any():
            frontier = a[frontier].any(0) & ~seen
            seen |= frontier
        if not seen.all():
            return False
    return True


def _mm_fit(p: int, i: np.ndarray, j: np.ndarray, wi: np.ndarray, wj: np.ndarray, dr: np.ndarray, smoothing: float,
            iterations: int, tol: float, init: np.ndarray | None = None) -> tuple[np.ndarray, int, bool]:
    """Hunter's MM on one set of pair counts; returns (γ with geometric mean 1, iterations, converged)."""
    win = np.zeros((p, p))
    # a draw is half a win to each side; smoothing on every win count of every pair that can meet
    np.add.at(win, (i, j), wi + 0.5 * dr + smoothing)
    np.add.at(win, (j, i), wj + 0.5 * dr + smoothing)
    n = win + win.T  # N_ij: games between i and j
    w_tot = win.sum(1)  # W_i
    if smoothing == 0 and not _strongly_connected(win):
        raise ValueError(_one_line("bradley_terry: with smoothing=0 the maximum-likelihood ratings do not exist (some "
                                   "players never lose, never win, or a group never beats another); use smoothing > 0"))
    if (w_tot <= 0).any():
        raise ValueError("bradley_terry: a player has no games; give every player at least one game or smoothing > 0")
    g = np.ones(p) if init is None else init.copy()
    for it in range(1, iterations + 1):
        g_new = w_tot / (n / (g[:, None] + g[None, :])).sum(1)  # Hunter (2004) eq. 3
        g_new /= np.exp(np.log(g_new).mean())  # γ is defined up to a factor: pin the geometric mean to 1
        delta = np.abs(np.log(g_new) - np.log(g)).max()
        g = g_new
        if delta < tol:
            return g, it, True
    return g, iterations, False


def bradley_terry(results: MatchResults | np.ndarray | Sequence[Sequence[float]], smoothing: float = 0.01,
                  iterations: int = 100_000, tol: float = 1e-10, bootstrap: int = 0, seed: int = 0, ci: float = 0.95,
                  center: float = 1500.0, anchor: str | None = None, players: Sequence[str] | None = None) -> BTRatings:
    """Bradley–Terry maximum-likelihood ratings of every player (Hunter's MM), optionally bootstrapped.

    ``results`` is a :class:`MatchResults` (row vs column games; all players in one pool) or a square
    win matrix ``w[i, j]`` = wins of player i over player j (a round robin; ``players`` names them,
    default ``"0" … "P−1"``). A draw counts half a win to each side; ``smoothing`` is added to every
    win count of every pair that can meet (every row–column pair; every i ≠ j of a matrix), which keeps
    the ratings finite when a player never loses or never wins. The MM update
    ``γ_i ← W_i / Σ_j N_ij / (γ_i + γ_j)`` (``W_i`` the smoothed wins, ``N_ij`` the smoothed games of
    the pair) stops when no ``log γ`` moves by more than ``tol``.

    Ratings are ``400 log10 γ`` shifted so that their mean over all players is ``center`` (or, with
    ``anchor``, that player's rating is ``center``). ``bootstrap = B > 0`` refits ``B`` resamples, each
    pair's games drawn multinomially from its own (win, draw, loss) frequencies with its own number of
    games (``numpy`` ``default_rng(seed)``), and reports their standard deviation and the central
    ``ci`` percentile interval, normalised the same way.
    """
    if isinstance(results, MatchResults):
        if players is not None:
            raise ValueError("bradley_terry: players names a win matrix's players; a MatchResults has its own names")
        names = results.players
        n_rows = len(results.row_names)
        pairs = _pairs_from_results(results)
    else:
        w = np.asarray(results, dtype=float)
        if w.ndim != 2 or w.shape[0] != w.shape[1] or w.shape[0] < 2:
            raise ValueError(f"bradley_terry: a win matrix must be square [P, P] with P >= 2, got shape {w.shape}")
        if not np.all(np.isfinite(w)) or (w < 0).any() or np.diag(w).any():
            raise ValueError("bradley_terry: a win matrix needs finite counts >= 0 and a zero diagonal (no self-play)")
        if w.sum() == 0:
            raise ValueError("bradley_terry: the win matrix holds no games: play at least one game before rating")
        names = tuple(str(x) for x in (players if players is not None else range(w.shape[0])))
        if len(names) != w.shape[0] or len(set(names)) != len(names):
            raise ValueError(f"bradley_terry: players must name each of the {w.shape[0]} players once, got {len(names)} names")
        n_rows = len(names)
        pairs = _pairs_from_matrix(w)
    if not (smoothing >= 0 and math.isfinite(smoothing)):
        raise ValueError(f"bradley_terry: smoothing must be >= 0, got {smoothing!r}")
    if bootstrap < 0:
        raise ValueError(f"bradley_terry: bootstrap must be 0 (off) or a number of resamples, got {bootstrap!r}")
    if not 0 < ci < 1:
        raise ValueError(f"bradley_terry: ci must lie in (0, 1), got {ci!r}")
    if anchor is not None and anchor not in names:
        raise ValueError(f"bradley_terry: anchor {anchor!r} is not a player; the players are {', '.join(names[:6])}, ...")

    def to_rating(g: np.ndarray) -> np.ndarray:
        r = 400.0 * np.log10(g)
        ref = r[names.index(anchor)] if anchor is not None else r.mean()
        return r - ref + center

    p, i, j, wi, wj, dr = pairs
    gamma, its, ok = _mm_fit(p, i, j, wi, wj, dr, smoothing, iterations, tol)
    if not ok:
        warnings.warn(f"bradley_terry: MM did not reach tol={tol:g} in {iterations} iterations", RuntimeWarning, stacklevel=2)
    rating = to_rating(gamma)
    nan = np.full(p, np.nan)
    if bootstrap == 0:
        return BTRatings(names, rating, nan, n_rows, gamma, nan.copy(), nan.copy(), np.zeros((0, p)), float(smoothing), its, ok)
    rng = np.random.default_rng(seed)
    n_pair = (wi + wj + dr).astype(np.int64)
    probs = np.stack((wi, wj, dr), -1) / np.maximum(n_pair, 1)[:, None]
    probs[n_pair == 0] = 1.0 / 3.0  # no games: nothing to draw (n = 0), any valid probabilities
    samples = np.empty((bootstrap, p))
    for b in range(bootstrap):
        x = rng.multinomial(n_pair, probs).astype(float)  # [pairs, (i wins, j wins, draws)]
        g, _, _ = _mm_fit(p, i, j, x[:, 0], x[:, 1], x[:, 2], smoothing, iterations, tol, init=gamma)
        samples[b] = to_rating(g)
    lo, hi = np.percentile(samples, [50 * (1 - ci), 50 * (1 + ci)], axis=0)
    return BTRatings(names, rating, samples.std(0, ddof=1) if bootstrap > 1 else np.zeros(p), n_rows, gamma, lo, hi,
                     samples, float(smoothing), its, ok)


__all__ = ["BTRatings", "EloRatings", "MatchResults", "Ratings", "bradley_terry", "elo", "elo_sequence"]
