"""Batched rigid-body quadrotor dynamics on torch tensors: IsaacLab's Crazyflie, N drones at once.

The model is the one IsaacLab's ``Isaac-Quadcopter-Direct-v0`` drives through PhysX (``direct/
quadcopter/quadcopter_env.py``): a single rigid body (Crazyflie 2.x,
m = 0.028 kg, J = diag(1.4e-5, 1.4e-5, 2.17e-5) kg·m²) under gravity and a body-frame wrench set
from the action every physics substep,

    a ← clamp(a, −1, 1)
    T = thrust_to_weight · m g · (a₀ + 1) / 2        along body +z   (0 … 1.9 m g; hover at a₀ = 2/1.9 − 1)
    τ = moment_scale · (a₁, a₂, a₃)                  body roll, pitch, yaw moments (N·m)

held for ``decimation`` = 2 substeps of dt = 0.01 s (policy at 50 Hz). No rotor model and no drag by
default, as in IsaacLab; a first-order actuator lag and linear/angular drag are options.

Integration of one substep (all of it batched, no host synchronisation):

- actuator lag (optional): ``ẇ = (w_cmd − w)/τ_m`` discretised exactly for a held command; the
  substep applies the lagged wrench's exact average over the substep, so the impulse is exact.
- translation, semi-implicit Euler: ``v += dt·(R(q)(0, 0, T)/m + F_drag/m − g ẑ)``, then
  ``p += dt·v``, with ``q`` the attitude at the start of the substep.
- rotation, integrator ``"exact"`` (default, needs Jxx = Jyy as the Crazyflie has): Strang splitting
  of Euler's equations ``J ω̇ = τ − ω × Jω``: half a torque kick ``ω += ½dt J⁻¹τ``, then the exact
  torque-free flow of the symmetric top for dt, then the other half kick. The torque-free flow rotates
  (ωx, ωy) by ``(Jzz − Jxx)/Jxx · ωz · dt`` and moves the attitude by two
  exponential maps, ``q ← q ⊗ exp(dt/2 · Jω/Jxx) ⊗ exp(dt/2 · (1 − Jzz/Jxx) ωz ẑ)`` (precession
  about the conserved angular momentum, then spin about the body axis), which is the exact solution,
  so torque-free spin conserves energy and the world-frame angular momentum to round-off at any dt.
  Explicit Euler on ``ω`` instead blows up (energy ×6e3 over 10 s at ωz = 20 rad/s).
  Angular drag, if on, is an exactly solved exponential decay as one more split step.
- rotation, integrator ``"rk4"`` (any diagonal J): classical RK4 on ``ω̇ = J⁻¹(τ − k_ω ω − ω × Jω)``
  with the wrench held, and the attitude by one exponential map ``q ← q ⊗ exp(dt/2 · ω̄)`` with
  ``ω̄`` the mean of the substep's start and end rates.
- ``q`` is renormalised after every substep; the exponential maps are guarded at ``|ω| → 0``.

Implementation: ``step`` runs component-major, on the state packed as one ``[17, N]`` tensor (each
quantity a contiguous row over the envs): on CPU that takes about half the ops of the ``[N, k]``
layout, on long contiguous rows, and under ``torch.compile`` the kernels vectorise over the envs. The
arithmetic is the row-major formulas', expression by expression (only the 3- and 4-vector norms are
written as the square root of the sum of squares). ``rotation_matrix_t`` / ``to_body_t`` /
``body_observation`` / ``heading_cos_sin`` are the same layout for the tasks' observations.

Conventions: positions and linear velocities in the world frame (z up, gravity −z); quaternions
(w, x, y, z), body → world (IsaacLab's ``root_quat_w``); angular velocity in the body frame
(IsaacLab's ``root_ang_vel_b``); body axes x forward, y left, z up (thrust axis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Callable, Sequence

import torch
from torch import Tensor

from reciperl.envs.drones.quaternion import (
    _sinc,
    quat_identity,
    quat_normalize,
    quat_rotate_inverse,
)

#: Crazyflie body-frame linear drag coefficients (N·s/m): suggested values for the option.
CRAZYFLIE_LINEAR_DRAG: tuple[float, float, float] = (5.6e-3, 5.6e-3, 6.2e-3)
#: Suggested actuator time constant (s) for the motor-lag option.
CRAZYFLIE_MOTOR_TIME_CONSTANT: float = 0.03

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical and numerical constants of the quadrotor (SI units). Defaults: IsaacLab's Crazyflie."""

    mass: float = 0.028  # kg; IsaacLab's cf2x asset totals 0.0282, gym-pybullet-drones uses 0.027
    inertia: Vec3 = (1.4e-5, 1.4e-5, 2.17e-5)  # kg·m², principal moments about body x, y, z
    gravity: float = 9.81  # m/s², along world −z
    thrust_to_weight: float = 1.9  # max collective thrust / weight (IsaacLab cfg; the thesis, §4.1.3: "≈ 1.9")
    moment_scale: float | Vec3 = 0.01  # N·m per unit action on roll, pitch, yaw (one value or per axis)
    dt: float = 0.01  # s, physics substep (IsaacLab sim dt = 1/100)
    decimation: int = 2  # physics substeps per policy step (policy at 1 / (dt · decimation) = 50 Hz)
    motor_time_constant: float | None = None  # s, first-order actuator lag; None = instantaneous (IsaacLab)
    linear_drag: Vec3 | None = None  # N·s/m, body-frame F = −k ⊙ v_b; None = no drag (IsaacLab)
    angular_drag: Vec3 | None = None  # N·m·s/rad, body-frame τ = −k ⊙ ω; None = none (IsaacLab)
    integrator: str = "exact"  # rotational integrator: "exact" (needs Jxx == Jyy) or "rk4"
    arm_length: float = 0.0397  # m, rotor hub to centre (cf2x); only for the diagnostic rotor mixer
    rotor_torque_coeff: float = 0.0251  # m, yaw drag torque per newton of rotor thrust (k_m / k_f of cf2x); mixer only
    collision_radius: float = 0.06  # m, sphere used by the tasks' collision checks

    def __post_init__(self) -> None:
        from reciperl.envs.options import check_ranges

        check_ranges(self, {"mass": "> 0", "gravity": ">= 0", "thrust_to_weight": "> 0", "dt": "> 0", "decimation": ">= 1",
                            "arm_length": "> 0", "rotor_torque_coeff": ">= 0", "collision_radius": "> 0"})
        if len(self.inertia) != 3 or min(self.inertia) <= 0:
            raise ValueError("inertia must be three positive principal moments")
        if self.integrator not in ("exact", "rk4"):
            raise ValueError(f"integrator must be 'exact' or 'rk4', not {self.integrator!r}")
        if self.integrator == "exact" and self.inertia[0] != self.inertia[1]:
            raise ValueError("integrator='exact' needs Jxx == Jyy (a symmetric top); use integrator='rk4'")
        if self.motor_time_constant is not None and self.motor_time_constant <= 0:
            raise ValueError("motor_time_constant must be > 0 or None")
        if self.angular_drag is not None and self.integrator == "exact" and self.angular_drag[0] != self.angular_drag[1]:
            raise ValueError("integrator='exact' needs equal x/y angular drag; use integrator='rk4'")
        if not isinstance(self.moment_scale, (int, float)) and len(self.moment_scale) != 3:
            raise ValueError("moment_scale must be a float or three floats")

    @property
    def weight(self) -> float:
        """m g (N)."""
        return self.mass * self.gravity

    @property
    def max_thrust(self) -> float:
        """Collective thrust at a₀ = 1 (N)."""
        return self.thrust_to_weight * self.weight

    @property
    def hover_action(self) -> float:
        """a₀ whose thrust equals the weight: 2 / thrust_to_weight − 1 (≈ 0.0526)."""
        return 2.0 / self.thrust_to_weight - 1.0

    @property
    def moment_scales(self) -> Vec3:
        """Per-axis N·m per unit action."""
        s = self.moment_scale
        return (float(s),) * 3 if isinstance(s, (int, float)) else tuple(float(x) for x in s)  # type: ignore[return-value]

    @property
    def policy_dt(self) -> float:
        """Seconds per ``step``: dt · decimation."""
        return self.dt * self.decimation


@dataclass
class QuadrotorState:
    """Batched quadrotor state; every field is ``[N, k]`` on one device and dtype.

    ``wrench`` is the wrench acting on the body, (T, τx, τy, τz) in N and N·m, body frame: the
    actuator state when the motor lag is on, otherwise the last applied command (for logging).
    """

    pos: Tensor  # [N, 3] world-frame position of the centre of mass (m)
    lin_vel: Tensor  # [N, 3] world-frame linear velocity (m/s)
    quat: Tensor  # [N, 4] orientation, (w, x, y, z), body → world
    ang_vel: Tensor  # [N, 3] body-frame angular velocity (rad/s)
    wrench: Tensor  # [N, 4] (collective thrust, roll, pitch, yaw moments), body frame

    #: width of ``as_tensor``'s packing
    SIZE = 17

    @property
    def num_envs(self) -> int:
        return self.pos.shape[0]

    @property
    def device(self) -> torch.device:
        return self.pos.device

    @property
    def dtype(self) -> torch.dtype:
        return self.pos.dtype

    def _map(self, fn) -> QuadrotorState:
        return QuadrotorState(*(fn(getattr(self, f.name)) for f in fields(self)))

    def clone(self) -> QuadrotorState:
        return self._map(lambda t: t.clone())

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> QuadrotorState:
        return self._map(lambda t: t.to(device=device, dtype=dtype))

    def __getitem__(self, index) -> QuadrotorState:
        """Select envs (slice, index tensor or bool mask) from every field."""
        return self._map(lambda t: t[index])

    def where(self, mask: Tensor, other: QuadrotorState) -> QuadrotorState:
        """Per env: ``other`` where ``mask [N]`` is true, else ``self`` (branch-free auto-reset)."""
        m = mask.reshape(-1, 1)
        return QuadrotorState(*(torch.where(m, getattr(other, f.name), getattr(self, f.name)) for f in fields(self)))

    def as_tensor(self) -> Tensor:
        """Pack into ``[N, 17]``: pos, lin_vel, quat, ang_vel, wrench (for checkpoints and logs)."""
        return torch.cat((self.pos, self.lin_vel, self.quat, self.ang_vel, self.wrench), -1)

    def finite(self) -> Tensor:
        """``[N]`` bool: every value of the env's state is finite, ``isfinite(as_tensor()).all(-1)``.

        Computed as ``(x·0).sum(-1) == 0`` (x·0 is ±0 for finite x and NaN for ±inf and NaN, so the
        result is the same), ~5× cheaper on CPU than ``isfinite(...).all(-1)`` over 17 values per row.
        """
        return (self.as_tensor() * 0).sum(-1) == 0

    @classmethod
    def from_tensor(cls, x: Tensor) -> QuadrotorState:
        """Inverse of ``as_tensor``."""
        return cls(*(t.clone() for t in x.split((3, 3, 4, 3, 4), -1)))

    def lin_vel_body(self) -> Tensor:
        """Linear velocity in the body frame ``R(q)ᵀ v`` (IsaacLab's ``root_lin_vel_b``)."""
        return quat_rotate_inverse(self.quat, self.lin_vel)

    def projected_gravity(self) -> Tensor:
        """Gravity direction in the body frame ``R(q)ᵀ (0, 0, −1)`` (IsaacLab's ``projected_gravity_b``)."""
        # = −(third row of R) = −(2(xz − wy), 2(yz + wx), 1 − 2(x² + y²))
        w, x, y, z = self.quat.unbind(-1)
        return torch.stack((2 * (w * y - x * z), -2 * (y * z + w * x), 2 * (x * x + y * y) - 1), -1)


# R(q) from P = 2·(xx, xy, xz, yy, yz, zz, wx, wy, wz) of a unit q: entry (i, j) = base + sA·P[a] + sB·P[b]
_PA, _PB = (1, 1, 1, 2, 2, 3, 0, 0, 0), (1, 2, 3, 2, 3, 3, 1, 2, 3)  # q rows (w, x, y, z) of each product
_ROT_A = (3, 1, 2, 1, 0, 4, 2, 4, 0)
_ROT_SA = (-1.0, 1.0, 1.0, 1.0, -1.0, 1.0, 1.0, 1.0, -1.0)
_ROT_B = (5, 8, 7, 8, 5, 6, 7, 6, 3)
_ROT_SB = (-1.0, -1.0, 1.0, 1.0, -1.0, -1.0, -1.0, 1.0, -1.0)
_ROT_BASE = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
_ROT_TABLES: dict[tuple[torch.device, torch.dtype], tuple[Tensor, ...]] = {}


def _rot_tables(device: torch.device, dtype: torch.dtype) -> tuple[Tensor, ...]:
    key = (device, dtype)
    t = _ROT_TABLES.get(key)
    if t is None:
        def idx(x):
            return torch.tensor(x, device=device)

        def col(x):
            return torch.tensor(x, device=device, dtype=dtype)[:, None]

        t = _ROT_TABLES[key] = (idx(_PA), idx(_PB), idx(_ROT_A), col(_ROT_SA), idx(_ROT_B), col(_ROT_SB), col(_ROT_BASE))
    return t


def rotation_matrix_t(q_t: Tensor) -> Tensor:
    """``R(q)`` of unit quaternions given component-major, ``q_t [4, M]`` (rows w, x, y, z) → ``[3, 3, M]`` (i, j).

    Component-major (each entry a contiguous ``[M]`` row) with the nine entries built by a handful of
    row gathers: on CPU far fewer and cheaper ops than rotating ``[M, 3]`` vectors one by one.
    """
    pa, pb, ia, sa, ib, sb, base = _rot_tables(q_t.device, q_t.dtype)
    p2 = q_t.index_select(0, pa) * (2 * q_t).index_select(0, pb)
    return (base + sa * p2.index_select(0, ia) + sb * p2.index_select(0, ib)).view(3, 3, q_t.shape[-1])


def to_body_t(rot: Tensor, world: Tensor) -> Tensor:
    """``R(q)ᵀ v`` for component-major world vectors ``world [K, 3, M]`` and ``rot = rotation_matrix_t(q) [3, 3, M]``."""
    return world[:, 0:1] * rot[0] + world[:, 1:2] * rot[1] + world[:, 2:3] * rot[2]


def body_observation(state: QuadrotorState, goal: Tensor, append_pos: bool = False,
                     return_rot: bool = False) -> Tensor | tuple[Tensor, Tensor]:
    """``[N, 12]``: body linear velocity ``R(q)ᵀv``, body angular velocity, projected gravity ``R(q)ᵀ(0, 0, −1)``
    and the goal in the body frame ``R(q)ᵀ(goal − p)`` (Task 0's observation); ``append_pos``: then the
    world position, ``[N, 15]`` (Task A's base). ``return_rot``: also ``R(q)`` component-major ``[3, 3, N]``.

    Component-major: ~1.6× cheaper eager on CPU than ``quat_rotate_inverse`` twice and
    ``projected_gravity`` (the values agree to float round-off).
    """
    n = state.pos.shape[0]
    x = torch.cat((state.lin_vel.t(), (goal - state.pos).t(), state.quat.t()))  # [10, N]
    rot = rotation_matrix_t(x[6:10])
    body = to_body_t(rot, x[0:6].view(2, 3, n))
    rows = (body[0], state.ang_vel.t(), -rot[2], body[1]) + ((state.pos.t(),) if append_pos else ())  # g_b = −R[2, :]
    obs = torch.cat(rows).t().contiguous()
    return (obs, rot) if return_rot else obs


def heading_cos_sin(rot: Tensor) -> tuple[Tensor, Tensor]:
    """``cos ψ``, ``sin ψ`` of the heading ψ (``yaw_from_quat``: the angle of body x projected on the ground)
    from ``R(q)`` component-major ``[3, 3, M]`` → two ``[M]``; ``(1, 0)`` when body x is vertical (atan2(0, 0) = 0).

    ``(R₀₀, R₁₀) / ‖(R₀₀, R₁₀)‖`` = ``(cos, sin)(atan2(R₁₀, R₀₀))``: a few multiplications instead of
    ``atan2``, ``cos`` and ``sin``.
    """
    x, y = rot[0, 0], rot[1, 0]
    h = (x * x + y * y).sqrt()
    ok = h > 0
    return torch.where(ok, x / h, 1.0), torch.where(ok, y / h, 0.0)


def action_to_wrench(action: Tensor, params: QuadrotorParams) -> Tensor:
    """IsaacLab's action map: ``a [N, 4]`` (clamped to [−1, 1]) → body wrench ``[N, 4]`` = (T, τx, τy, τz).

    ``T = thrust_to_weight · m g · (a₀ + 1)/2`` (N), ``τ = moment_scale ⊙ a[1:4]`` (N·m);
    ``_pre_physics_step`` of IsaacLab's ``QuadcopterEnv``.
    """
    a = action.clamp(-1.0, 1.0)
    sx, sy, sz = params.moment_scales
    return torch.stack((params.max_thrust * 0.5 * (a[..., 0] + 1.0), sx * a[..., 1], sy * a[..., 2], sz * a[..., 3]), -1)


def wrench_to_action(wrench: Tensor, params: QuadrotorParams) -> Tensor:
    """Inverse of ``action_to_wrench`` (unclamped: wrenches outside the actuator range map outside [−1, 1])."""
    sx, sy, sz = params.moment_scales
    w = wrench.unbind(-1)
    return torch.stack((2.0 * w[0] / params.max_thrust - 1.0, w[1] / sx, w[2] / sy, w[3] / sz), -1)


def hover_action(n: int, params: QuadrotorParams, device: torch.device | str | None = None,
                 dtype: torch.dtype | None = None) -> Tensor:
    """``[n, 4]`` actions (2/1.9 − 1, 0, 0, 0) whose thrust balances gravity."""
    a = torch.zeros(n, 4, device=device, dtype=dtype)
    a[:, 0] = params.hover_action
    return a


# Crazyflie 2.x "X" layout (Bitcraze): M1 front-right, M2 back-right, M3 back-left, M4 front-left;
# M1 and M3 spin clockwise seen from above, so their reaction torque yaws the body counter-clockwise (+z).
_ROTOR_X = (1.0, -1.0, -1.0, 1.0)
_ROTOR_Y = (-1.0, -1.0, 1.0, 1.0)
_ROTOR_YAW = (1.0, -1.0, 1.0, -1.0)


def wrench_from_rotor_thrusts(f: Tensor, params: QuadrotorParams) -> Tensor:
    """Diagnostic X-mixer: rotor thrusts ``f [N, 4]`` (M1…M4, N) → body wrench (T, τx, τy, τz).

    Not used by the dynamics (IsaacLab applies the wrench directly); it shows what the rotors would
    have to do, e.g. that IsaacLab's 0.01 N·m moments exceed a real Crazyflie's roll authority.
    """
    d = params.arm_length / math.sqrt(2.0)
    c = params.rotor_torque_coeff
    fs = f.unbind(-1)
    T = fs[0] + fs[1] + fs[2] + fs[3]
    tx = d * sum(yi * fi for yi, fi in zip(_ROTOR_Y, fs))  # τ = r × (0, 0, f) → (y f, −x f, 0)
    ty = -d * sum(xi * fi for xi, fi in zip(_ROTOR_X, fs))
    tz = c * sum(si * fi for si, fi in zip(_ROTOR_YAW, fs))
    return torch.stack((T, tx, ty, tz), -1)


def rotor_thrusts_from_wrench(wrench: Tensor, params: QuadrotorParams) -> Tensor:
    """Inverse of ``wrench_from_rotor_thrusts`` (the mixer's rows are orthogonal, so it is its scaled transpose)."""
    d = params.arm_length / math.sqrt(2.0)
    c = params.rotor_torque_coeff
    T, tx, ty, tz = wrench.unbind(-1)
    return torch.stack(
        [T / 4 + _ROTOR_Y[i] * tx / (4 * d) - _ROTOR_X[i] * ty / (4 * d) + _ROTOR_YAW[i] * tz / (4 * c) for i in range(4)], -1
    )


def _as_rows(x: Tensor | Sequence[float] | None, n: int, width: int, default: Callable[[], Tensor],
             device: torch.device, dtype: torch.dtype) -> Tensor:
    """``x`` as a new ``[n, width]`` tensor (one ``[width]`` row is repeated); ``default()`` when ``x`` is None."""
    if x is None:
        return default()
    t = torch.as_tensor(x, device=device, dtype=dtype)
    return t.expand(n, width).clone()


class QuadrotorDynamics:
    """Steps batches of ``QuadrotorState`` under IsaacLab's action map; stateless apart from constants.

    ``step`` advances one policy step (``decimation`` substeps with the action held, as IsaacLab's
    ``_pre_physics_step`` sets the wrench once and ``_apply_action`` reapplies it every substep).
    Any state dtype and device work; constant tensors are cached per (device, dtype).
    """

    def __init__(self, params: QuadrotorParams = QuadrotorParams(), device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32) -> None:
        self.params = params
        self.device = torch.device(device)
        self.dtype = dtype
        self._cache: dict[tuple[torch.device, torch.dtype], dict[str, Tensor]] = {}
        p = params
        # python-float constants of the exact actuator lag: decay over a substep and the average of
        # the decaying part over it (so the applied impulse is the exact integral of the lagged wrench)
        if p.motor_time_constant is not None:
            r = p.dt / p.motor_time_constant
            self._lag_decay = math.exp(-r)
            self._lag_mean = -math.expm1(-r) / r
        self._gyro = (p.inertia[2] - p.inertia[0]) / p.inertia[0]  # (Jzz − Jxx)/Jxx
        self._consts(self.device, dtype)  # filled now, so a torch.compile'd step only reads the cache

    def with_params(self, **changes) -> QuadrotorDynamics:
        """A copy with some parameters replaced (``dataclasses.replace`` on the params)."""
        return QuadrotorDynamics(replace(self.params, **changes), self.device, self.dtype)

    def _consts(self, device: torch.device, dtype: torch.dtype) -> dict[str, Tensor]:
        """Constant tensors of the component-major step, per (device, dtype): columns ``[k, 1]`` and row indices."""
        key = (device, dtype)
        c = self._cache.get(key)
        if c is None:
            p = self.params

            def col(x: Sequence[float]) -> Tensor:
                return torch.tensor(x, device=device, dtype=dtype)[:, None]

            def idx(x: Sequence[int]) -> Tensor:
                return torch.tensor(x, device=device)

            J = col(p.inertia)
            sx, sy, sz = p.moment_scales
            ratio = p.inertia[2] / p.inertia[0]
            c = {
                "J": J, "J_inv": 1.0 / J, "g": col((0.0, 0.0, -p.gravity)),
                # action map (a + (1, 0, 0, 0)) ⊙ (T_max / 2, sx, sy, sz): T = T_max/2 · (a₀ + 1), τ = s ⊙ a
                "act_off": col((1.0, 0.0, 0.0, 0.0)), "act_scale": col((p.max_thrust * 0.5, sx, sy, sz)),
                # R(q) ẑ = base + f ⊙ (A + s ⊙ B), A = (xz, yz, xx), B = (wy, wx, yy)
                "bz_a": idx((1, 2, 1)), "bz_a2": idx((3, 3, 1)), "bz_b": idx((0, 0, 2)), "bz_b2": idx((2, 1, 2)),
                "bz_s": col((1.0, -1.0, 1.0)), "bz_f": col((2.0, 2.0, -2.0)), "bz_base": col((0.0, 0.0, 1.0)),
                # Hamilton product a ⊗ b = a_w b + a_x P_x b + a_y P_y b + a_z P_z b, P_k b rows of (b, −b)
                "qm_x": idx((5, 0, 7, 2)), "qm_y": idx((6, 3, 0, 5)), "qm_z": idx((7, 6, 1, 0)),
                # q ⊗ (c, 0, 0, s) = c q + s (−z, y, −x, w)
                "spin_perm": idx((3, 2, 1, 0)), "spin_sign": col((-1.0, 1.0, -1.0, 1.0)),
                "prec": col((1.0, 1.0, ratio)),  # L_b / Jxx = (ωx, ωy, Jzz/Jxx ωz)
                "cross_a": idx((1, 2, 0)), "cross_b": idx((2, 0, 1)),
            }
            if p.linear_drag is not None:
                c["k_v"] = col(p.linear_drag)
            if p.angular_drag is not None:
                k_w = col(p.angular_drag)
                c["k_w"] = k_w
                c["w_decay"] = torch.exp(-k_w / J * p.dt)  # exact decay of ω̇ = −k/J ω over dt
            self._cache[key] = c
        return c

    # ---------------------------------------------------------------------------------------------
    def reset_state(
        self,
        n: int,
        pos: Tensor | Sequence[float] | None = None,
        quat: Tensor | Sequence[float] | None = None,
        lin_vel: Tensor | Sequence[float] | None = None,
        ang_vel: Tensor | Sequence[float] | None = None,
        wrench: Tensor | Sequence[float] | None = None,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> QuadrotorState:
        """``n`` drones at rest, level, at the origin, unless given (``[n, k]`` or one ``[k]`` row for all).

        The actuator ``wrench`` starts at hover thrust (m g, 0, 0, 0), so a lagged drone reset at rest
        with the hover action stays at rest.
        """
        dev = torch.device(device) if device is not None else self.device
        dt = dtype or self.dtype

        def zeros3() -> Tensor:
            return torch.zeros(n, 3, device=dev, dtype=dt)

        def hover_wrench() -> Tensor:
            w0 = torch.zeros(n, 4, device=dev, dtype=dt)
            w0[:, 0] = self.params.weight
            return w0

        # the defaults are built only where no value is given (a reset is a few small ops; this halves them)
        q = _as_rows(quat, n, 4, lambda: quat_identity(n, device=dev, dtype=dt), dev, dt)
        return QuadrotorState(
            pos=_as_rows(pos, n, 3, zeros3, dev, dt),
            lin_vel=_as_rows(lin_vel, n, 3, zeros3, dev, dt),
            quat=quat_normalize(q),
            ang_vel=_as_rows(ang_vel, n, 3, zeros3, dev, dt),
            wrench=_as_rows(wrench, n, 4, hover_wrench, dev, dt),
        )

    def action_to_wrench(self, action: Tensor) -> Tensor:
        return action_to_wrench(action, self.params)

    # The step runs component-major: the state as one [17, N] tensor (rows pos 0:3, lin_vel 3:6, quat 6:10,
    # ang_vel 10:13, wrench 13:17), each quantity a contiguous [N] row. On CPU this needs about half the ops
    # of the [N, k] layout (whole quaternion products and rotations are a few row gathers) and each op runs
    # on long contiguous rows; under torch.compile the kernels vectorise over the envs. The arithmetic is
    # the same expression for expression, bar the 3- and 4-vector norms (sqrt of the sum of squares).
    @staticmethod
    def _pack(state: QuadrotorState) -> Tensor:
        return torch.cat((state.pos.t(), state.lin_vel.t(), state.quat.t(), state.ang_vel.t(), state.wrench.t()))

    @staticmethod
    def _unpack(x: Tensor) -> QuadrotorState:
        return QuadrotorState(*(x[i:j].t().contiguous() for i, j in ((0, 3), (3, 6), (6, 10), (10, 13), (13, 17))))

    def step(self, state: QuadrotorState, action: Tensor) -> QuadrotorState:
        """One policy step: ``action [N, 4]`` in [−1, 1] (clamped) held for ``decimation`` substeps."""
        c = self._consts(state.device, state.dtype)
        a = action.to(device=state.device, dtype=state.dtype).clamp(-1.0, 1.0).t()
        cmd = (a + c["act_off"]) * c["act_scale"]  # action_to_wrench, component-major [4, N]
        x = self._pack(state)
        for _ in range(self.params.decimation):
            x = self._substep_t(x, cmd, c)
        return self._unpack(x)

    def substep(self, state: QuadrotorState, wrench_cmd: Tensor) -> QuadrotorState:
        """One physics substep of dt under the commanded body wrench ``[N, 4]`` = (T, τx, τy, τz)."""
        c = self._consts(state.device, state.dtype)
        return self._unpack(self._substep_t(self._pack(state), wrench_cmd.t(), c))

    def _substep_t(self, x: Tensor, wrench_cmd: Tensor, c: dict[str, Tensor]) -> Tensor:
        """``substep`` on the component-major state ``x [17, N]`` and command ``[4, N]``."""
        p = self.params
        dt = p.dt

        # actuator: exact first-order lag for a command held over the substep
        if p.motor_time_constant is not None:
            gap = x[13:17] - wrench_cmd
            applied = wrench_cmd + self._lag_mean * gap
            wrench_next = wrench_cmd + self._lag_decay * gap
        else:
            applied = wrench_next = wrench_cmd
        thrust, torque = applied[0:1], applied[1:4]

        # translation: semi-implicit Euler with the attitude at the start of the substep
        q = x[6:10]
        body_z = c["bz_base"] + c["bz_f"] * (q.index_select(0, c["bz_a"]) * q.index_select(0, c["bz_a2"])
                                             + c["bz_s"] * (q.index_select(0, c["bz_b"]) * q.index_select(0, c["bz_b2"])))
        force = thrust * body_z  # R(q) (0, 0, T)
        if p.linear_drag is not None:
            rot = rotation_matrix_t(q)
            f_b = -c["k_v"] * to_body_t(rot, x[None, 3:6])[0]  # body-frame drag −k ⊙ R(q)ᵀ v
            force = force + rot[:, 0] * f_b[0:1] + rot[:, 1] * f_b[1:2] + rot[:, 2] * f_b[2:3]
        lin_vel = x[3:6] + dt * (force / p.mass + c["g"])
        pos = x[0:3] + dt * lin_vel

        # rotation
        if p.integrator == "exact":
            quat, ang_vel = self._rotate_exact(q, x[10:13], torque, c)
        else:
            quat, ang_vel = self._rotate_rk4(q, x[10:13], torque, c)
        quat = quat / quat.square().sum(0, keepdim=True).sqrt()  # renormalise
        return torch.cat((pos, lin_vel, quat, ang_vel, wrench_next))

    def _rotate_exact(self, q: Tensor, omega: Tensor, torque: Tensor, c: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Strang splitting: half kick, exact torque-free symmetric-top flow (+ exact drag decay), half kick."""
        p = self.params
        dt = p.dt
        half_kick = 0.5 * dt * torque * c["J_inv"]
        omega = omega + half_kick
        wz = omega[2:3]
        # attitude: precession about the (conserved) angular momentum L = Jω, then body spin about z:
        # R(t) = R₀ exp(t [L_b/Jxx]×) exp(t (1 − Jzz/Jxx) ωz [ẑ]×), the exact free symmetric top
        ratio = p.inertia[2] / p.inertia[0]
        q = _quat_mul_t(q, _quat_exp_t(0.5 * dt * (omega * c["prec"])), c)
        s = 0.5 * dt * ((1.0 - ratio) * wz)  # the spin's exp((0, 0, s)) = (cos|s|, 0, 0, sinc|s| · s)
        theta = s.abs()
        q = torch.cos(theta) * q + (_sinc(theta) * s) * (q.index_select(0, c["spin_perm"]) * c["spin_sign"])
        # body rate: (ωx, ωy) rotates by (Jzz − Jxx)/Jxx · ωz · dt, ωz is constant
        ang = self._gyro * wz * dt
        ca, sa = torch.cos(ang), torch.sin(ang)
        wx, wy = omega[0:1], omega[1:2]
        omega = torch.cat((ca * wx - sa * wy, sa * wx + ca * wy, wz))
        if p.angular_drag is not None:
            # ω̇ = −(k/J) ω solved exactly as its own split step; with kx = ky it commutes with the
            # (ωx, ωy) rotation, so the splitting error is only through ωz's decay (first order in k)
            omega = omega * c["w_decay"]
        return q, omega + half_kick

    def _rotate_rk4(self, q: Tensor, omega: Tensor, torque: Tensor, c: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """RK4 on Euler's equations with the torque held; attitude by one exp map with the mean rate."""
        dt = self.params.dt
        J, J_inv = c["J"], c["J_inv"]
        k_w = c.get("k_w")
        ia, ib = c["cross_a"], c["cross_b"]

        def f(w: Tensor) -> Tensor:
            jw = J * w
            cross = w.index_select(0, ia) * jw.index_select(0, ib) - w.index_select(0, ib) * jw.index_select(0, ia)
            tau = torque - cross
            if k_w is not None:
                tau = tau - k_w * w
            return tau * J_inv

        k1 = f(omega)
        k2 = f(omega + 0.5 * dt * k1)
        k3 = f(omega + 0.5 * dt * k2)
        k4 = f(omega + dt * k3)
        omega_next = omega + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        q = _quat_mul_t(q, _quat_exp_t(0.25 * dt * (omega + omega_next)), c)
        return q, omega_next


def _quat_exp_t(v: Tensor) -> Tensor:
    """``quat_exp`` component-major: ``v [3, N]`` → ``[4, N]`` = (cos|v|, sinc|v| · v)."""
    theta = v.square().sum(0, keepdim=True).sqrt()
    return torch.cat((torch.cos(theta), _sinc(theta) * v))


def _quat_mul_t(a: Tensor, b: Tensor, c: dict[str, Tensor]) -> Tensor:
    """Hamilton product ``a ⊗ b`` of component-major quaternions ``[4, N]`` (``quat_mul``'s sums, in its order)."""
    bb = torch.cat((b, -b))
    return a[0:1] * b + a[1:2] * bb.index_select(0, c["qm_x"]) + a[2:3] * bb.index_select(0, c["qm_y"]) \
        + a[3:4] * bb.index_select(0, c["qm_z"])
