"""KL-based early stopping of the policy updates of one iteration.

Three anchors implement "stop when the policy moved too far" at different places in the
update loop; :class:`KLEarlyStop` exposes each as a ``scope``:

* ``"step"`` – sipga's ESC (early-stopping criterion): after *every* policy gradient step,
  compute the analytic KL(π_old ‖ π_new) averaged over the *whole batch* and stop this
  iteration's policy updates when it exceeds ``target_kl`` (threshold 1.0).
* ``"minibatch"`` – Stable-Baselines3 PPO: the k3 estimate on the current minibatch is
  compared with ``1.5 · target_kl`` before the step; the loop breaks when exceeded.
* ``"epoch"`` – CleanRL PPO: the (k3) KL of the last minibatch is checked at the end of
  each epoch against ``target_kl``.

The class only decides; which KL (analytic / k3, batch / minibatch) to feed it is the
caller's job, so the same object serves all three loops.
"""

from __future__ import annotations

import math

__all__ = ["KLEarlyStop", "EARLY_STOP_SCOPES"]

#: Places in the update loop where a KL check can happen.
EARLY_STOP_SCOPES: tuple[str, ...] = ("step", "minibatch", "epoch")


class KLEarlyStop:
    """Decide whether to stop the policy updates of the current iteration.

    Args:
        target_kl: the KL budget δ (> 0). sipga's ESC uses 0.01.
        scope: where the check applies: ``"step"`` (sipga ESC), ``"minibatch"`` (SB3) or
            ``"epoch"`` (CleanRL).
        threshold: multiplier of ``target_kl``; stop when ``kl > threshold · target_kl``.
            1.0 for sipga and CleanRL, 1.5 for SB3 (see :meth:`sb3`).
    """

    def __init__(self, target_kl: float, scope: str = "step", threshold: float = 1.0) -> None:
        if not (isinstance(target_kl, (int, float)) and math.isfinite(target_kl) and target_kl > 0):
            raise ValueError(
                f"KLEarlyStop: target_kl must be a finite number > 0, got {target_kl!r}; "
                "to disable KL early stopping, do not create a KLEarlyStop at all"
            )
        if scope not in EARLY_STOP_SCOPES:
            raise ValueError(f"KLEarlyStop: unknown scope {scope!r}; valid scopes are {EARLY_STOP_SCOPES}")
        if not (math.isfinite(threshold) and threshold > 0):
            raise ValueError(f"KLEarlyStop: threshold must be a finite number > 0, got {threshold!r}")
        self.target_kl = float(target_kl)
        self.scope = scope
        self.threshold = float(threshold)

    # Factories for the anchors' variants, so presets do not repeat magic numbers.
    @classmethod
    def sipga(cls, target_kl: float = 0.01) -> "KLEarlyStop":
        """sipga ESC: after each full-batch policy step, analytic KL vs ``target_kl``."""
        return cls(target_kl, scope="step", threshold=1.0)

    @classmethod
    def sb3(cls, target_kl: float) -> "KLEarlyStop":
        """SB3 PPO: per minibatch, k3 KL vs ``1.5 · target_kl``."""
        return cls(target_kl, scope="minibatch", threshold=1.5)

    @classmethod
    def cleanrl(cls, target_kl: float) -> "KLEarlyStop":
        """CleanRL PPO: at the end of each epoch, k3 KL vs ``target_kl``."""
        return cls(target_kl, scope="epoch", threshold=1.0)

    @property
    def limit(self) -> float:
        """The KL value above which :meth:`should_stop` fires: ``threshold · target_kl``."""
        return self.threshold * self.target_kl

    def should_stop(self, kl: float, at: str) -> bool:
        """Return True iff ``at == self.scope`` and ``kl > threshold · target_kl``.

        ``at`` says where the caller is in the loop; a check at another place returns
        False, so a generic loop can call this at every step, minibatch and epoch end and
        only the configured scope ever fires.  A NaN KL counts as exceeding the limit
        (a diverged policy must not keep updating); +inf exceeds it anyway.
        """
        if at not in EARLY_STOP_SCOPES:
            raise ValueError(f"KLEarlyStop.should_stop: unknown at={at!r}; valid values are {EARLY_STOP_SCOPES}")
        if at != self.scope:
            return False
        kl = float(kl)
        if math.isnan(kl):
            return True
        return kl > self.limit

    def __repr__(self) -> str:
        return f"KLEarlyStop(target_kl={self.target_kl}, scope={self.scope!r}, threshold={self.threshold})"
