"""Trust-region ingredients: KL measures, KL early stopping (ESC), NPG and TRPO.

``TRUST_REGIONS`` (:mod:`.registry`) is the trust-region registry of ``trust_region.kind``: ``none``,
KL early stopping (first-order steps checked against a KL target), the natural-gradient step and
TRPO's line search on top of it.
"""

from .conjugate_gradient import conjugate_gradient
from .early_stop import EARLY_STOP_SCOPES, KLEarlyStop
from .kl import categorical_kl, gaussian_kl, k1_kl, k3_kl
from .natural import (
    fisher_vector_product,
    flat_grad,
    flat_params,
    make_fvp,
    natural_gradient_step,
    set_flat_params,
)
from .registry import TRUST_REGIONS, PolicyStepInputs, TrustRegion, register_trust_region
from .trpo import backtracking_line_search, trpo_step

#: KL estimators early stopping can read: the analytic KL of the two distributions, or the k3 sample estimate.
KL_ESTIMATORS: tuple[str, ...] = ("analytic", "k3")

__all__ = [
    "TRUST_REGIONS",
    "PolicyStepInputs",
    "TrustRegion",
    "register_trust_region",
    "KL_ESTIMATORS",
    "categorical_kl",
    "gaussian_kl",
    "k1_kl",
    "k3_kl",
    "KLEarlyStop",
    "EARLY_STOP_SCOPES",
    "conjugate_gradient",
    "flat_params",
    "set_flat_params",
    "flat_grad",
    "make_fvp",
    "fisher_vector_product",
    "natural_gradient_step",
    "backtracking_line_search",
    "trpo_step",
]
