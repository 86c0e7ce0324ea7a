"""DAgger's mixing schedules: β_i, the probability that the expert acts in round i.

Ross, Gordon & Bagnell 2011 ("A Reduction of Imitation Learning and Structured Prediction to
No-Regret Online Learning", algorithm 3.1) run π_i = β_i π* + (1 − β_i) π̂_i in round i. Round 0 here is
their first iteration, the expert alone (β = 1, unless ``imitation.expert_round`` is off); for i ≥ 1:

- ``first``: β_i = 0 (their simplest choice, β_1 = 1 and 0 afterwards),
- ``linear``: β_i = max(0, 1 − i / R) (ramped down to 0 over R = ``imitation.beta_rounds`` rounds),
- ``exponential``: β_i = p^i (their β_i = p^(i−1) counted from their round 1 = our round 0),
- ``constant``: β_i = ``imitation.beta_value`` (0: the learner always acts, teacher–student distillation).
"""

from __future__ import annotations

from reciperl.recipe.config import BETA_SCHEDULES, ImitationConfig


def beta_schedule(kind: str, i: int, rounds: int = 5, p: float = 0.5, value: float = 0.5) -> float:
    """β of round ``i`` ≥ 1 under schedule ``kind`` (round 0 is the expert's: 1)."""
    if kind not in BETA_SCHEDULES:
        raise ValueError(f"unknown beta schedule {kind!r}; choose one of {', '.join(BETA_SCHEDULES)}")
    if i < 0:
        raise ValueError(f"round index must be >= 0 (got {i})")
    if i == 0:
        return 1.0
    if kind == "first":
        return 0.0
    if kind == "linear":
        return max(0.0, 1.0 - i / rounds)
    if kind == "exponential":
        return float(p**i)
    return float(value)


def round_beta(cfg: ImitationConfig, i: int) -> float:
    """β of round ``i`` for an imitation section (round 0: 1 when ``expert_round``, else the schedule's β_1)."""
    if i == 0 and not cfg.expert_round:
        return beta_schedule(cfg.beta, 1, cfg.beta_rounds, cfg.beta_p, cfg.beta_value)
    return beta_schedule(cfg.beta, i, cfg.beta_rounds, cfg.beta_p, cfg.beta_value)


__all__ = ["beta_schedule", "round_beta"]
