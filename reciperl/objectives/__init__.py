"""Losses to minimise: policy surrogates (:mod:`.policy`) and value losses (:mod:`.value`)."""

from __future__ import annotations

from reciperl.objectives.policy import (
    POLICY_OBJECTIVES,
    SURROGATES,
    AdaptiveKLBeta,
    SurrogateInputs,
    clipped_surrogate_loss,
    iwpg_loss,
    kl_penalty_loss,
    register_objective,
    vanilla_pg_loss,
)
from reciperl.objectives.value import (
    VALUE_LOSS_FNS,
    VALUE_LOSSES,
    ValueInputs,
    clipped_value_loss,
    huber_value_loss,
    mse_value_loss,
    register_value_loss,
    value_loss,
)

__all__ = [
    "POLICY_OBJECTIVES",
    "SURROGATES",
    "VALUE_LOSS_FNS",
    "VALUE_LOSSES",
    "AdaptiveKLBeta",
    "SurrogateInputs",
    "ValueInputs",
    "clipped_surrogate_loss",
    "clipped_value_loss",
    "huber_value_loss",
    "iwpg_loss",
    "kl_penalty_loss",
    "mse_value_loss",
    "register_objective",
    "register_value_loss",
    "vanilla_pg_loss",
    "value_loss",
]
