"""Per-sample KL divergences KL(π_old ‖ π_new) used by the trust-region ingredients.

All functions return one value per sample (shape = batch shape); callers take the mean
themselves so that the same function serves ESC (mean over the whole batch), per-minibatch
checks and the Fisher-vector product of NPG/TRPO (Schulman et al. 2015, App. C).

Direction matters: every function computes KL(π_old ‖ π_new), i.e. the expectation is
under the *old* (behaviour) policy, which is the direction used by TRPO's constraint
(Schulman et al. 2015, eq. 12), by sipga's ESC and by rsl_rl's adaptive learning rate.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["categorical_kl", "gaussian_kl", "k1_kl", "k3_kl"]


def categorical_kl(logits_old: Tensor, logits_new: Tensor) -> Tensor:
    """Analytic KL(π_old ‖ π_new) of categorical distributions given by logits.

    KL = Σ_a p_old(a) (log p_old(a) − log p_new(a)), summed over the last (action) dim.

    Logits are normalised with ``log_softmax`` here, so unnormalised logits are fine and
    the result is numerically stable (no ``log(softmax)``).  Actions with p_old = 0
    (logit −inf) contribute exactly 0, as in ``torch.distributions.kl_divergence``.
    """
    logp_old = torch.log_softmax(logits_old, dim=-1)
    logp_new = torch.log_softmax(logits_new, dim=-1)
    p_old = logp_old.exp()
    # Mask the p_old = 0 terms: 0 · (−inf − x) would be NaN, but its limit is 0.
    terms = torch.where(p_old > 0, p_old * (logp_old - logp_new), torch.zeros_like(p_old))
    return terms.sum(dim=-1)


def gaussian_kl(mean_old: Tensor, std_old: Tensor, mean_new: Tensor, std_new: Tensor) -> Tensor:
    """Analytic KL(N(μ_old, σ_old²) ‖ N(μ_new, σ_new²)) of diagonal Gaussians.

    Per action dimension (e.g. Bishop, PRML eq. 1.113 specialised to 1-D):
        log(σ_new/σ_old) + (σ_old² + (μ_old − μ_new)²) / (2 σ_new²) − ½,
    summed over the last (action) dim, because a diagonal Gaussian factorises and KL
    is additive over independent factors.

    ``std_*`` may be a state-independent vector of shape ``(act_dim,)``; it is broadcast
    against the means so learned-log-σ and fixed-σ policies need no reshaping.
    """
    mean_old, std_old, mean_new, std_new = torch.broadcast_tensors(mean_old, std_old, mean_new, std_new)
    var_old = std_old.pow(2)
    var_new = std_new.pow(2)
    per_dim = (
        torch.log(std_new) - torch.log(std_old) + (var_old + (mean_old - mean_new).pow(2)) / (2.0 * var_new) - 0.5
    )
    return per_dim.sum(dim=-1)


def k1_kl(logp_old: Tensor, logp_new: Tensor) -> Tensor:
    """Naive per-sample estimator k1 = −log r = log π_old(a) − log π_new(a), a ~ π_old.

    Unbiased for KL(π_old ‖ π_new) but high variance and can be negative per sample
    (Schulman, "Approximating KL divergence", 2020).  This is what CleanRL logs as
    ``old_approx_kl`` and what many PPO-penalty implementations use.
    """
    return logp_old - logp_new


def k3_kl(logp_old: Tensor, logp_new: Tensor) -> Tensor:
    """Per-sample estimator k3 = (r − 1) − log r with r = π_new(a)/π_old(a), a ~ π_old.

    Unbiased for KL(π_old ‖ π_new) (E[r] = 1), lower variance than k1 and non-negative per
    sample because log x ≤ x − 1 (Schulman, "Approximating KL divergence", 2020).  This is
    SB3's ``approx_kl_div``, CleanRL's ``approx_kl`` and skrl's KL for the adaptive LR.
    """
    log_ratio = logp_new - logp_old
    # (exp(x) − 1) − x; expm1 keeps precision when the policies are close (x ≈ 0), which is
    # exactly the regime these estimators are used in.
    return torch.expm1(log_ratio) - log_ratio
