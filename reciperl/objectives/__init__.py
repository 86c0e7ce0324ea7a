"""Losses to minimise: policy surrogates (:mod:`.policy`) and value losses (:mod:`.value`)."""

from __future__ import annotations

from reciperl.objectives.policy import (
    POLICY_OBJECTIVES,
    AdaptiveKLBeta,
    clipped_surrogate_loss,
    iwpg_loss,
    kl_penalty_loss,
    vanilla_pg_loss,
)
from reciperl.objectives.value import (
    VALUE_LOSSES,
    clipped_value_loss,
    huber_value_loss,
    mse_value_loss,
    value_loss,
)

__all__ = [
    "POLICY_OBJECTIVES",
    "VALUE_LOSSES",
    "AdaptiveKLBeta",
    "clipped_surrogate_loss",
    "clipped_value_loss",
    "huber_value_loss",
    "iwpg_loss",
    "kl_penalty_loss",
    "mse_value_loss",
    "vanilla_pg_loss",
    "value_loss",
]
