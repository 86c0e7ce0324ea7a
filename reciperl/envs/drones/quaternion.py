"""Batched unit-quaternion helpers on torch tensors, order (w, x, y, z).

Conventions (IsaacLab's ``root_quat_w`` convention, Hamilton product):

- ``q`` ``[..., 4]`` = (w, x, y, z), w the scalar part; Hamilton algebra (i² = j² = k² = ijk = −1).
- ``q`` is the orientation of the body in the world: it maps body-frame vectors to world-frame
  vectors, ``v_w = q ⊗ (0, v_b) ⊗ q*  = R(q) v_b``.
- Composition ``q_a ⊗ q_b`` applies ``q_b`` first, in the frame that ``q_a`` produces; so a rotation
  ``dq`` expressed in the *body* frame is applied on the right, ``q ← q ⊗ dq``.
- ``q`` and ``−q`` are the same rotation; nothing here canonicalises the sign.

All functions broadcast over leading dimensions, never leave the tensor's device and never
synchronise with the host, so they run unchanged on CUDA and under ``torch.compile``.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Below this angle the sinc-type factors switch to their Taylor series; at 1e-2 the first neglected
# term (θ⁶/5040) is ~2e-16, below float64 round-off, and the guarded branch never divides by ~0.
_SMALL_ANGLE = 1e-2


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a ⊗ b`` of ``[..., 4]`` (w, x, y, z) quaternions."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        -1,
    )


def quat_conjugate(q: Tensor) -> Tensor:
    """``q*`` = (w, −x, −y, −z); the inverse of a unit quaternion."""
    return torch.cat((q[..., :1], -q[..., 1:]), -1)


def quat_normalize(q: Tensor) -> Tensor:
    """``q / |q|``: pulls integrated quaternions back onto the unit sphere."""
    return q / q.norm(dim=-1, keepdim=True)


def quat_identity(*shape: int, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> Tensor:
    """Identity quaternions (1, 0, 0, 0) of shape ``[*shape, 4]``."""
    q = torch.zeros(*shape, 4, device=device, dtype=dtype)
    q[..., 0] = 1.0
    return q


def quat_to_rotmat(q: Tensor) -> Tensor:
    """Rotation matrix ``R(q)`` ``[..., 3, 3]`` (body → world) of a unit quaternion."""
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return torch.stack(
        (
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ),
        -1,
    ).reshape(q.shape[:-1] + (3, 3))


def quat_rotate(q: Tensor, v: Tensor) -> Tensor:
    """``R(q) v``: a body-frame vector ``v [..., 3]`` expressed in the world frame.

    Uses ``v + 2w (u × v) + 2 u × (u × v)`` with ``u`` = (x, y, z), cheaper than building ``R``.
    """
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


def quat_rotate_inverse(q: Tensor, v: Tensor) -> Tensor:
    """``R(q)ᵀ v``: a world-frame vector ``v [..., 3]`` expressed in the body frame."""
    return quat_rotate(quat_conjugate(q), v)


def _sinc(theta: Tensor) -> Tensor:
    """``sin θ / θ`` with a Taylor branch near 0 (finite values and gradients at θ = 0)."""
    small = theta < _SMALL_ANGLE
    safe = torch.where(small, torch.ones_like(theta), theta)
    t2 = theta * theta
    return torch.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, torch.sin(safe) / safe)


def quat_exp(v: Tensor) -> Tensor:
    """Quaternion exponential of the pure quaternion (0, v), ``v [..., 3]``: (cos|v|, sinc|v| · v).

    ``exp((0, v))`` is the unit quaternion of a rotation by angle ``2|v|`` about ``v / |v|``; so the
    attitude update for a body rate ``ω`` held over ``dt`` is ``q ⊗ quat_exp(ω dt / 2)``. Exact for
    any angle (no small-angle approximation) and guarded at ``|v| → 0``.
    """
    theta = v.norm(dim=-1, keepdim=True)
    return torch.cat((torch.cos(theta), _sinc(theta) * v), -1)


def quat_from_rotvec(r: Tensor) -> Tensor:
    """Unit quaternion of the rotation vector ``r [..., 3]`` (angle ``|r|`` about ``r / |r|``)."""
    return quat_exp(0.5 * r)


def quat_from_axis_angle(axis: Tensor, angle: Tensor) -> Tensor:
    """Rotation by ``angle [...]`` (radians, right-handed) about ``axis [..., 3]`` (normalised here)."""
    axis = axis / axis.norm(dim=-1, keepdim=True)
    half = 0.5 * angle.unsqueeze(-1)
    return torch.cat((torch.cos(half), torch.sin(half) * axis), -1)


def quat_from_yaw(yaw: Tensor) -> Tensor:
    """Level orientation with heading ``yaw [...]`` (radians, about world +z, counter-clockwise from above)."""
    half = 0.5 * yaw
    zero = torch.zeros_like(half)
    return torch.stack((torch.cos(half), zero, zero, torch.sin(half)), -1)


def quat_to_rotvec(q: Tensor) -> Tensor:
    """Rotation vector (angle · axis, angle in [0, π]) of a unit quaternion; inverse of ``quat_from_rotvec``."""
    q = torch.where(q[..., :1] < 0, -q, q)  # the short way round: angle ≤ π
    w, u = q[..., :1], q[..., 1:]
    s = u.norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, w)
    # angle / sin(angle/2) = 2 · (θ/2) / sin(θ/2); its Taylor branch avoids 0/0 at the identity
    return u * (2.0 / _sinc(0.5 * angle))


def yaw_from_quat(q: Tensor) -> Tensor:
    """Heading angle (ZYX Euler yaw) in (−π, π] of a unit quaternion."""
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
