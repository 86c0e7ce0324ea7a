"""Self-play evaluation of checkpoint populations: game records, ratings and their plots.

``ratings``: :class:`MatchResults` (row vs column game counts), sequential Elo (:func:`elo`, mean ±
std over shuffled match orders) and Bradley–Terry maximum likelihood (:func:`bradley_terry`).
``heatmap``: win-rate and variance heatmaps, rating curves and outcome breakdowns (matplotlib).
"""

from reciperl.selfplay.heatmap import outcome_breakdown, rating_curve, variance_heatmap, win_rate_heatmap
from reciperl.selfplay.ratings import BTRatings, EloRatings, MatchResults, Ratings, bradley_terry, elo, elo_sequence

__all__ = [
    "BTRatings",
    "EloRatings",
    "MatchResults",
    "Ratings",
    "bradley_terry",
    "elo",
    "elo_sequence",
    "outcome_breakdown",
    "rating_curve",
    "variance_heatmap",
    "win_rate_heatmap",
]
