"""Optimisation ingredients: optimisers, LR/noise schedules, KL-adaptive LR, gradient clipping."""

from .factory import OPTIMIZERS, make_optimizer
from .grad_clip import GRAD_CLIP_SCOPES, clip_gradients, grad_norm
from .schedules import (
    KL_ADAPTIVE_VARIANTS,
    LR_SCHEDULES,
    KLAdaptiveLR,
    annealed_std,
    get_lr,
    linear_schedule,
    set_lr,
)

__all__ = [
    "OPTIMIZERS",
    "make_optimizer",
    "GRAD_CLIP_SCOPES",
    "clip_gradients",
    "grad_norm",
    "LR_SCHEDULES",
    "KL_ADAPTIVE_VARIANTS",
    "KLAdaptiveLR",
    "linear_schedule",
    "annealed_std",
    "set_lr",
    "get_lr",
]
