"""Learning-rate and exploration-noise schedules.

* LR annealing (sipga: policy optimiser only; CleanRL: all) – :func:`linear_schedule`.
* Exploration-noise annealing (sipga: σ = 0.3(1 − epoch/epochs) + 0.2) – :func:`annealed_std`.
* KL-adaptive LR (rsl_rl per minibatch with analytic KL; skrl per epoch with k3) –
  :class:`KLAdaptiveLR`.

The schedule registry :data:`LR_SCHEDULES` maps ``lr.schedule`` to an :class:`LRSchedule`: a
per-iteration rate, a KL-driven rule the update loop applies as a hook, or neither;
:func:`register_schedule` adds one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

import torch

__all__ = [
    "LR_SCHEDULES",
    "LRSchedule",
    "register_schedule",
    "KL_ADAPTIVE_VARIANTS",
    "linear_schedule",
    "annealed_std",
    "KLAdaptiveLR",
    "set_lr",
    "get_lr",
]


def _check_progress(progress: float) -> float:
    progress = float(progress)
    if math.isnan(progress):
        raise ValueError("progress is NaN")
    # Clamp: loops often evaluate progress one iteration past the end (or at −ε from
    # float arithmetic); the schedule's endpoint is the meaningful value there.
    return min(max(progress, 0.0), 1.0)


def linear_schedule(initial: float, final: float, progress: float) -> float:
    """Linear interpolation: ``initial`` at progress 0, ``final`` at progress 1.

    ``initial + (final − initial) · progress``, with progress clamped to [0, 1].
    LR annealing to 0 (sipga, CleanRL's ``frac = 1 − (update−1)/num_updates``) is
    ``linear_schedule(lr, 0.0, progress)``.
    """
    p = _check_progress(progress)
    return float(initial) + (float(final) - float(initial)) * p


def annealed_std(progress: float, start: float = 0.5, end: float = 0.2) -> float:
    """Exploration σ annealed linearly from ``start`` to ``end``.

    Generalises sipga's σ = 0.3·(1 − epoch/epochs) + 0.2 as
    ``end + (start − end)·(1 − progress)``; the defaults reproduce it exactly.
    """
    p = _check_progress(progress)
    return float(end) + (float(start) - float(end)) * (1.0 - p)


#: Variants of the KL-adaptive learning rate.
KL_ADAPTIVE_VARIANTS: tuple[str, ...] = ("rsl_rl", "skrl")

# Per-variant defaults: (lr_min, lr_max, where the rule is applied, which KL it expects).
_VARIANT_DEFAULTS = {
    "rsl_rl": {"lr_min": 1e-5, "lr_max": 1e-2, "scope": "minibatch", "estimator": "analytic"},
    "skrl": {"lr_min": 1e-6, "lr_max": 1e-2, "scope": "epoch", "estimator": "k3"},
}


class KLAdaptiveLR:
    """Adapt the learning rate so that the measured KL stays near ``target_kl``.

    Both variants use the same rule with ``kl_factor = 2`` and ``factor = 1.5``:

    * ``kl > kl_factor · target``  →  ``lr = max(lr / factor, lr_min)``
    * ``kl < target / kl_factor``  →  ``lr = min(lr · factor, lr_max)``
    * otherwise unchanged.

    They differ in where and with what they are applied (exposed as ``scope`` and
    ``estimator`` for the caller):

    * ``"rsl_rl"`` – rsl_rl PPO: after each minibatch, analytic KL(π_old ‖ π_new);
      the increase additionally requires ``kl > 0`` (rsl_rl's ``0.0 < kl < target/2``),
      bounds 1e-5 / 1e-2.
    * ``"skrl"`` – skrl's ``KLAdaptiveLR`` scheduler: once per epoch, k3 estimate;
      bounds 1e-6 / 1e-2.

    The object is stateless: :meth:`step` maps (kl, current lr) to the new lr, and the
    current lr lives in the optimiser (see :func:`set_lr`), so checkpoints need only the
    optimiser's state.
    """

    def __init__(
        self,
        variant: str,
        target_kl: float,
        lr_min: Optional[float] = None,
        lr_max: Optional[float] = None,
        factor: float = 1.5,
        kl_factor: float = 2.0,
    ) -> None:
        if variant not in _VARIANT_DEFAULTS:
            raise ValueError(f"KLAdaptiveLR: unknown variant {variant!r}; valid variants are {KL_ADAPTIVE_VARIANTS}")
        if not (math.isfinite(target_kl) and target_kl > 0):
            raise ValueError(f"KLAdaptiveLR: target_kl must be a finite number > 0, got {target_kl!r}")
        defaults = _VARIANT_DEFAULTS[variant]
        lr_min = defaults["lr_min"] if lr_min is None else float(lr_min)
        lr_max = defaults["lr_max"] if lr_max is None else float(lr_max)
        if not (0 <= lr_min <= lr_max):
            raise ValueError(f"KLAdaptiveLR: need 0 <= lr_min <= lr_max, got lr_min={lr_min}, lr_max={lr_max}")
        if not factor > 1.0:
            raise ValueError(f"KLAdaptiveLR: factor must be > 1, got {factor}")
        if not kl_factor > 1.0:
            raise ValueError(f"KLAdaptiveLR: kl_factor must be > 1, got {kl_factor}")
        self.variant = variant
        self.target_kl = float(target_kl)
        self.lr_min = lr_min
        self.lr_max = lr_max
        self.factor = float(factor)
        self.kl_factor = float(kl_factor)
        #: where the caller should apply :meth:`step`: "minibatch" (rsl_rl) or "epoch" (skrl).
        self.scope: str = defaults["scope"]
        #: which KL the variant is defined with: "analytic" (rsl_rl) or "k3" (skrl).
        self.estimator: str = defaults["estimator"]

    @classmethod
    def rsl_rl(cls, target_kl: float = 0.01, **kwargs) -> "KLAdaptiveLR":
        """rsl_rl's rule (defaults: desired_kl 0.01, bounds 1e-5 / 1e-2)."""
        return cls("rsl_rl", target_kl, **kwargs)

    @classmethod
    def skrl(cls, target_kl: float = 0.008, **kwargs) -> "KLAdaptiveLR":
        """skrl's ``KLAdaptiveLR`` (defaults: kl_threshold 0.008, bounds 1e-6 / 1e-2)."""
        return cls("skrl", target_kl, **kwargs)

    def step(self, kl: float, lr: float) -> float:
        """Return the new learning rate given the measured ``kl`` and the current ``lr``.

        A NaN KL leaves the lr unchanged (both references compare with ``>``/``<``, which
        are False for NaN); the KL early stop or divergence checks handle that case.
        """
        kl = float(kl)
        lr = float(lr)
        if kl > self.target_kl * self.kl_factor:
            return max(lr / self.factor, self.lr_min)
        if kl < self.target_kl / self.kl_factor:
            # rsl_rl only raises the lr on a strictly positive KL (a zero KL usually means
            # the policy did not move because of something else, e.g. zero advantages).
            if self.variant == "rsl_rl" and not kl > 0.0:
                return lr
            return min(lr * self.factor, self.lr_max)
        return lr

    def __repr__(self) -> str:
        return (
            f"KLAdaptiveLR(variant={self.variant!r}, target_kl={self.target_kl}, lr_min={self.lr_min}, "
            f"lr_max={self.lr_max}, factor={self.factor}, kl_factor={self.kl_factor})"
        )


@dataclass(frozen=True)
class LRSchedule:
    """One ``lr.schedule``: how the policy optimiser's learning rate moves during training."""

    #: ``(initial, final, progress) -> lr`` set before every iteration; None leaves the rate alone
    per_iteration: Optional[Callable[[float, float, float], float]] = None
    #: ``(lr.kl_variant, lr.kl_target) -> rule`` the update loop's KL hooks apply; None = no KL hook
    kl_rule: Optional[Callable[[str, float], KLAdaptiveLR]] = None


#: The schedule registry: ``lr.schedule`` -> :class:`LRSchedule`. A new schedule is its function, one
#: :func:`register_schedule` call (or entry here) and its test; the recipe's choices read this dict.
LR_SCHEDULES: dict[str, LRSchedule] = {
    "constant": LRSchedule(),
    "linear": LRSchedule(per_iteration=linear_schedule),
    "kl_adaptive": LRSchedule(kl_rule=KLAdaptiveLR),
}


def register_schedule(name: str, schedule: LRSchedule) -> None:
    """Make ``schedule`` the learning-rate schedule ``lr.schedule=name`` (the recipe accepts the name from now on).

    Raises:
        ValueError: if ``name`` is taken.
    """
    if name in LR_SCHEDULES:
        raise ValueError(f"lr schedule {name!r} is already registered; pick another name or del LR_SCHEDULES[{name!r}] first")
    LR_SCHEDULES[name] = schedule


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    """Set the learning rate of every parameter group of ``optimizer`` to ``lr``."""
    for group in optimizer.param_groups:
        group["lr"] = float(lr)


def get_lr(optimizer: torch.optim.Optimizer) -> float:
    """Learning rate of the first parameter group (all groups share it in reciperl)."""
    return float(optimizer.param_groups[0]["lr"])
