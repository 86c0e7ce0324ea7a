"""Self-play: learners for both sides (IPPO, MAPPO, S-IPPO), checkpoint populations, game records, ratings, plots.

``runner``: :class:`SelfPlayRunner` (one learner per side, chunks, frozen-opponent pools; ``reciperl selfplay``).
``population``: a side's chunk checkpoints and scripted members (:class:`Population`).
``stacked``: policies of one architecture evaluated as one batched forward (:class:`StackedPolicies`).
``tournament``: every attacker against every defender, all pairs batched in one env (:func:`play_tournament`).

``ratings``: :class:`MatchResults` (row vs column game counts), sequential Elo (:func:`elo`, mean ±
std over shuffled match orders) and Bradley–Terry maximum likelihood (:func:`bradley_terry`).
``heatmap``: win-rate and variance heatmaps, rating curves and outcome breakdowns (matplotlib).
``stages``: win rates against earlier, same-stage and later opponents (:func:`stage_win_rates`, the
temporal-overfitting signature).
"""

from reciperl.selfplay.heatmap import outcome_breakdown, rating_curve, variance_heatmap, win_rate_heatmap
from reciperl.selfplay.population import Member, Population, PopulationError
from reciperl.selfplay.ratings import BTRatings, EloRatings, MatchResults, Ratings, bradley_terry, elo, elo_sequence
from reciperl.selfplay.stacked import StackedPolicies
from reciperl.selfplay.stages import StageWinRates, stage_win_rates
from reciperl.selfplay.tournament import (Player, TournamentResults, check_players, combine_results, load_results,
                                          play_tournament, resolve_players, save_results)
from reciperl.selfplay.runner import SelfPlayResult, SelfPlayRunner, draw_member, draw_pool_side, finish_selfplay, selfplay

__all__ = [
    "Player",
    "StackedPolicies",
    "StageWinRates",
    "stage_win_rates",
    "TournamentResults",
    "check_players",
    "combine_results",
    "load_results",
    "play_tournament",
    "resolve_players",
    "save_results",
    "Member",
    "Population",
    "PopulationError",
    "SelfPlayResult",
    "SelfPlayRunner",
    "draw_member",
    "draw_pool_side",
    "finish_selfplay",
    "selfplay",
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
