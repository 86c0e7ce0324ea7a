"""Result types shared by the mutual-information estimators of :mod:`reciperl.analysis`.

A bare number hides the artefacts that make Information-Plane plots misleading ("Analysis of the
Information Plane for Deep Reinforcement Learning Using Proximal Policy Optimization"): a KSG
estimate of a deterministic relation saturates at ψ(N) − ψ(k+1), estimates can be slightly negative,
and a discrete variable breaks the estimator's assumptions. :class:`MIEstimate` carries the number
together with what is needed to judge it: N, k, the saturation ceiling, a shuffle-test interval and
flags.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: a value at or above this fraction of the ceiling is flagged ``"saturated"``
SATURATION_FRACTION = 0.98


class DegenerateInputWarning(UserWarning):
    """An estimator was given input that violates its assumptions (a discrete or constant variable).

    A class of its own so that a training loop calling the estimators after every optimiser step can
    silence or escalate exactly these warnings with :func:`warnings.filterwarnings`.
    """


@dataclass(frozen=True)
class MIEstimate:
    """A mutual-information estimate together with the numbers needed to judge it."""

    value: float
    """The estimate, in bits for ``base=2``, nats for ``base=e`` (units of ``log(base)``)."""
    n: int
    """Number of samples N the estimate was computed from (after any dropped samples)."""
    k: int
    """Number of nearest neighbours (0 for estimators that use none, such as binning)."""
    base: float
    """Logarithm base of ``value``, ``ceiling`` and ``null``."""
    ceiling: float
    """Largest value the estimator can return at this N and k (KSG: ψ(N) − ψ(k+1)), in ``base``."""
    null: tuple[float, float] | None = None
    """Shuffle-test interval (low, high quantile of estimates with y permuted), or None if not run."""
    flags: tuple[str, ...] = ()
    """Warnings about the estimate: "constant_x", "discrete_y", "saturated", "negative", ...."""

    def __float__(self) -> float:
        return float(self.value)

    @property
    def significant(self) -> bool | None:
        """Whether ``value`` lies above the shuffle-test interval; None when no shuffle test was run."""
        return None if self.null is None else bool(self.value > self.null[1])


def finish_flags(value: float, ceiling: float, flags: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Append the value-dependent flags ("saturated", "negative") to the input flags, without repeats.

    Why a fraction of the ceiling: with the 1e-10 noise of KSG a deterministic relation lands on the
    ceiling exactly, but a nearly deterministic one (a tanh layer of a 4-D input at N=64) sits just
    below it and is just as uninformative about compression.
    """
    out = list(dict.fromkeys(flags))
    if ceiling > 0 and value >= SATURATION_FRACTION * ceiling and "saturated" not in out:
        out.append("saturated")
    if value < 0 and "negative" not in out:
        out.append("negative")
    return tuple(out)


def to_base(nats: float, base: float) -> float:
    """Convert a value in nats to ``log(base)`` units (base e returns it unchanged)."""
    if base <= 0 or base == 1:
        raise ValueError(f"base must be positive and not 1, got {base}")
    return nats / math.log(base)
