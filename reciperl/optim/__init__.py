"""Optimisation ingredients: optimisers, LR/noise schedules, KL-adaptive LR, gradient clipping."""

from .factory import OPTIMIZERS, OptimizerSettings, make_optimizer, register_optimizer
from .grad_clip import GRAD_CLIP_SCOPES, clip_gradients, grad_norm
from .schedules import (
    KL_ADAPTIVE_VARIANTS,
    LR_SCHEDULES,
    KLAdaptiveLR,
    LRSchedule,
    annealed_std,
    get_lr,
    linear_schedule,
    register_schedule,
    set_lr,
)

__all__ = [
    "OPTIMIZERS",
    "OptimizerSettings",
    "make_optimizer",
    "register_optimizer",
    "GRAD_CLIP_SCOPES",
    "clip_gradients",
    "grad_norm",
    "LR_SCHEDULES",
    "KL_ADAPTIVE_VARIANTS",
    "KLAdaptiveLR",
    "LRSchedule",
    "register_schedule",
    "linear_schedule",
    "annealed_std",
    "set_lr",
    "get_lr",
]
