"""V-trace off-policy correction (Espeholt et al. 2018, IMPALA, §4.1 eq. 1 and appendix)."""

from __future__ import annotations

import torch
from torch import Tensor

from reciperl.estimators.gae import check_inputs, episode_boundaries, not_mask


@torch.no_grad()  # targets only
def vtrace(rewards: Tensor, values: Tensor, next_values: Tensor, terminated: Tensor, dones: Tensor,
           log_rhos: Tensor, gamma: float, rho_bar: float = 1.0, c_bar: float = 1.0,
           lam: float = 1.0) -> tuple[Tensor, Tensor]:
    r"""V-trace value targets :math:`v_s` and policy-gradient advantages.

    Espeholt et al. 2018, eq. 1:
    :math:`v_s = V(x_s) + \sum_{t\ge s} \gamma^{t-s} (\prod_{i=s}^{t-1} c_i)\,\delta_t V`, with
    :math:`\delta_t V = \rho_t (r_t + \gamma V(x_{t+1}) - V(x_t))`, :math:`\rho_t = \min(\bar\rho,
    \pi/\mu)` and :math:`c_i = \lambda \min(\bar c, \pi/\mu)` (the λ of appendix "V-trace with
    λ"). Computed by the backward recursion

    .. math::
        v_s - V(x_s) = \delta_s V + \gamma c_s (1-\mathrm{done}_s)\,(v_{s+1} - V(x_{s+1})),

    where ``(1-done)`` stops the trace at every episode boundary and :math:`V(x_{s+1})` is
    ``next_values[s]`` (so terminals give 0, truncations V(final obs), the rollout cut V(obs_T)).

    Policy-gradient advantage (IMPALA §4.2):
    :math:`\rho_s (r_s + \gamma(1-\mathrm{term}_s) v'_{s+1} - V(x_s))` with
    :math:`v'_{s+1} = v_{s+1}` inside an episode and ``next_values[s]`` at a boundary/rollout end.
    The policy-gradient ρ uses the same clip ``rho_bar``.

    On-policy (``log_rhos = 0``) with ρ̄, c̄ ≥ 1, ``vs`` equals the GAE(λ) returns (the λ-return;
    IMPALA remark after eq. 1 gives the λ = 1 case, the n-step Bellman target). The pg advantage is
    ``δ_t + γ(vs_{t+1} − V(x_{t+1}))``, which equals the GAE advantage only for λ = 1 (for λ < 1 the
    first step is not discounted by λ).

    Args:
        log_rhos: ``[T, N]`` log importance ratios ``log π(a|s) − log μ(a|s)``.
        rho_bar: ρ̄ (clip of ρ; sets the fixed point the targets converge to).
        c_bar: c̄ (clip of the traces; sets the contraction speed / variance).
        lam: trace λ multiplying c.

    Returns:
        ``(pg_advantages, vs)``.
    """
    check_inputs(rewards, values, next_values, terminated, dones)
    if log_rhos.shape != rewards.shape:
        raise ValueError(f"log_rhos has shape {tuple(log_rhos.shape)}, expected "
                         f"{tuple(rewards.shape)}")
    rhos = torch.exp(log_rhos.to(rewards.dtype))
    clipped_rhos = torch.clamp(rhos, max=rho_bar)
    cs = lam * torch.clamp(rhos, max=c_bar)
    not_term = not_mask(terminated, rewards)
    not_done = not_mask(episode_boundaries(terminated, dones), rewards)

    deltas = clipped_rhos * (rewards + gamma * not_term * next_values - values)
    T = rewards.shape[0]
    # acc[t] = v_t - V(x_t); acc[T] = 0 because v_T := V(obs_T), which is already in delta_{T-1}.
    acc = torch.empty_like(rewards)
    running = torch.zeros_like(rewards[0])
    # next_acc[t] = (1-done_t) * acc[t+1]: the part of v'_{t+1} beyond V(x_{t+1}) for the pg target.
    next_acc = torch.empty_like(rewards)
    for t in range(T - 1, -1, -1):
        carried = not_done[t] * running
        next_acc[t] = carried
        running = deltas[t] + gamma * cs[t] * carried
        acc[t] = running
    vs = values + acc
    # v'_{t+1} = V(x_{t+1}) + (1-done_t) acc_{t+1}: equals vs[t+1] inside an episode (where the runner
    # guarantees next_values[t] == values[t+1]) and next_values[t] at a boundary or the rollout end.
    vs_next = next_values + next_acc
    pg_advantages = clipped_rhos * (rewards + gamma * not_term * vs_next - values)
    return pg_advantages, vs
