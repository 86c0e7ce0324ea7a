"""The LQR balance controller for CartPole: the reference expert of imitation and the Information Plane.

Gymnasium's CartPole-v1 (``reciperl/CartPole-v1`` is its batched twin) integrates

    temp = (F + m_p l θ̇² sin θ) / m_t,
    θ̈ = (g sin θ − cos θ · temp) / (l (4/3 − m_p cos² θ / m_t)),
    ẍ = temp − m_p l θ̈ cos θ / m_t,

with m_c = 1, m_p = 0.1, m_t = 1.1, half-length l = 0.5 and g = 9.8. At the upright state
(θ = θ̇ = 0, sin θ ≈ θ, cos θ ≈ 1, θ̇² ≈ 0) with ``den = l (4/3 − m_p / m_t)`` this is ``ẋ = A x + B F``
for x = (x, ẋ, θ, θ̇):

    A[0, 1] = A[2, 3] = 1,  A[1, 2] = −m_p l g / (m_t den),  A[3, 2] = g / den,
    B[1] = 1/m_t + m_p l / (m_t² den),  B[3] = −1 / (m_t den).

The controller minimises ∫ xᵀQx + uᵀRu with Q = 5·I, R = 1: u = −Kx with K = R⁻¹BᵀP and P the
stabilising solution of the continuous algebraic Riccati equation AᵀP + PA − PBR⁻¹BᵀP + Q = 0,
solved here from the stable invariant subspace of the Hamiltonian matrix (Laub's method), so no
dependency beyond numpy is needed. The discrete action is 1 (push right) when u > 0, else 0.

Variants (:func:`cartpole_lqr_gain`):

- ``"exact"`` (default): the linearisation above with Gymnasium's g = 9.8,
  K ≈ (−2.236, −4.333, −40.96, −10.71).
- ``"paper"``: the controller the code of "Analysis of the Information Plane for Deep Reinforcement
  Learning Using Proximal Policy Optimization" used: g = 10 and an approximate model,
  A[1, 2] = A[3, 2] = g / den, B[1] = 1/m_t, B[3] = −1/den (the other entries as above),
  K ≈ (−2.236, −3.531, −52.05, −10.34).

Both balance the pole for the full 500 steps of CartPole-v1 (tests/experts/test_lqr.py checks 100
of 100 seeds in Gymnasium and on the twin).
"""

from __future__ import annotations

from functools import lru_cache

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.experts.base import Expert

#: the model variants of :func:`cartpole_lqr_gain`
LQR_VARIANTS = ("exact", "paper")


def cartpole_linearisation(variant: str = "exact") -> tuple[np.ndarray, np.ndarray]:
    """(A [4, 4], B [4, 1]) of CartPole at the upright state (see the module docstring)."""
    if variant not in LQR_VARIANTS:
        raise ValueError(f"unknown CartPole LQR variant {variant!r}; choose one of {', '.join(LQR_VARIANTS)}")
    m_c, m_p, length = 1.0, 0.1, 0.5
    m_t = m_c + m_p
    den = length * (4.0 / 3.0 - m_p / m_t)
    A = np.zeros((4, 4))
    B = np.zeros((4, 1))
    A[0, 1] = A[2, 3] = 1.0
    if variant == "exact":
        g = 9.8
        A[3, 2] = g / den
        A[1, 2] = -m_p * length * A[3, 2] / m_t  # ẍ = temp − m_p l θ̈ / m_t with θ̈'s θ-term
        B[3, 0] = -1.0 / (m_t * den)
        B[1, 0] = 1.0 / m_t + m_p * length / (m_t * m_t * den)
    else:
        g = 10.0
        A[1, 2] = A[3, 2] = g / den
        B[1, 0] = 1.0 / m_t
        B[3, 0] = -1.0 / den
    return A, B


def solve_continuous_are(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The stabilising solution P of AᵀP + PA − PBR⁻¹BᵀP + Q = 0 (Laub 1979, "A Schur method for
    solving algebraic Riccati equations", with an eigen- instead of a Schur basis: fine for small,
    well-conditioned systems such as this 4×4 one).

    The Hamiltonian H = [[A, −BR⁻¹Bᵀ], [−Q, −Aᵀ]] has n eigenvalues in each half plane; with
    [U₁; U₂] spanning the stable ones, P = U₂U₁⁻¹.
    """
    n = A.shape[0]
    G = B @ np.linalg.solve(R, B.T)
    H = np.block([[A, -G], [-Q, -A.T]])
    w, V = np.linalg.eig(H)
    stable = V[:, w.real < 0]
    if stable.shape[1] != n:
        raise np.linalg.LinAlgError("the Hamiltonian has eigenvalues on the imaginary axis: no stabilising solution")
    P = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return (P + P.T) / 2  # symmetric up to round-off


@lru_cache(maxsize=None)
def _gain(variant: str, q: float, r: float) -> tuple[float, ...]:
    A, B = cartpole_linearisation(variant)
    R = np.array([[r]])
    P = solve_continuous_are(A, B, q * np.eye(4), R)
    return tuple(float(v) for v in np.linalg.solve(R, B.T @ P).ravel())


def cartpole_lqr_gain(variant: str = "exact", q: float = 5.0, r: float = 1.0) -> np.ndarray:
    """K [4] of the CartPole LQR controller (u = −Kx), for Q = q·I and R = r."""
    if not (q > 0 and r > 0):
        raise ValueError(f"the LQR weights must be positive (got q={q}, r={r})")
    return np.array(_gain(variant, float(q), float(r)))


class CartPoleLQR(Expert):
    """The LQR controller as a :class:`~reciperl.policies.Policy` of CartPole-v1: observations
    ``[B, 4]`` (x, ẋ, θ, θ̇) → discrete actions ``[B]`` (1 if −Kx > 0). One matrix-vector product labels
    a whole batch; the decision is made in float64 so a label never depends on the input's dtype."""

    def __init__(self, variant: str = "exact", q: float = 5.0, r: float = 1.0) -> None:
        self.variant = variant
        self.gain = cartpole_lqr_gain(variant, q, r)
        self._k = torch.as_tensor(self.gain, dtype=torch.float64)
        high = np.array([4.8, np.finfo(np.float32).max, 0.41887903, np.finfo(np.float32).max], dtype=np.float32)
        super().__init__(self.act, name="lqr" if variant == "exact" else f"lqr-{variant}",
                         observation_space=gym.spaces.Box(-high, high, dtype=np.float32),
                         action_space=gym.spaces.Discrete(2))

    def force(self, obs: Tensor) -> Tensor:
        """u = −Kx [B] (float64): the continuous control the discrete action is the sign of."""
        return -(obs.to(torch.float64) @ self._k.to(obs.device))

    def act(self, obs: Tensor) -> Tensor:
        return (self.force(obs) > 0).to(torch.int64)


__all__ = ["LQR_VARIANTS", "CartPoleLQR", "cartpole_linearisation", "cartpole_lqr_gain", "solve_continuous_are"]
