"""The batched quadrotor (IsaacLab's Crazyflie) against closed-form answers and its own invariants."""

import math

import pytest
import torch

from reciperl.envs.drones import (
    QuadrotorDynamics,
    QuadrotorParams,
    QuadrotorState,
    action_to_wrench,
    hover_action,
    rotor_thrusts_from_wrench,
    wrench_from_rotor_thrusts,
    wrench_to_action,
)
from reciperl.envs.drones.quaternion import (
    quat_conjugate,
    quat_exp,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_from_yaw,
    quat_mul,
    quat_rotate,
    quat_rotate_inverse,
    quat_to_rotmat,
    quat_to_rotvec,
    yaw_from_quat,
)

F64 = torch.float64
P = QuadrotorParams()
CUDA = pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA"))


def _rollout(dyn: QuadrotorDynamics, state: QuadrotorState, actions: torch.Tensor) -> QuadrotorState:
    for a in actions:
        state = dyn.step(state, a)
    return state


def _random_actions(steps: int, n: int, scale: float, seed: int, dtype=F64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    a = scale * (2 * torch.rand(steps, n, 4, generator=g, dtype=dtype) - 1)
    a[..., 0] += P.hover_action
    return a


def _rot_energy(s: QuadrotorState, J: torch.Tensor) -> torch.Tensor:
    return 0.5 * (J * s.ang_vel.square()).sum(-1)


def _momentum_world(s: QuadrotorState, J: torch.Tensor) -> torch.Tensor:
    return quat_rotate(s.quat, J * s.ang_vel)


# --------------------------------------------------------------------------- action map
def test_action_map_hand_computed():
    a = torch.tensor([[0.0, 0.5, -0.25, 1.0], [-1.0, 0.0, 0.0, 0.0], [3.0, -2.0, 2.0, -1.5]], dtype=F64)
    w = action_to_wrench(a, P)
    weight = 0.028 * 9.81
    expected = torch.tensor(
        [[1.9 * weight * 0.5, 0.005, -0.0025, 0.01], [0.0, 0.0, 0.0, 0.0], [1.9 * weight, -0.01, 0.01, -0.01]],  # row 3 clamped
        dtype=F64,
    )
    torch.testing.assert_close(w, expected, rtol=0, atol=1e-15)
    torch.testing.assert_close(wrench_to_action(w, P), a.clamp(-1, 1), rtol=0, atol=1e-12)
    assert math.isclose(P.hover_action, 2 / 1.9 - 1) and abs(P.hover_action - 0.0526) < 1e-4
    assert action_to_wrench(hover_action(1, P, dtype=F64), P)[0, 0].item() == pytest.approx(weight, rel=1e-14)


def test_per_axis_moment_scales():
    p = QuadrotorParams(moment_scale=(0.01, 0.02, 0.005))
    w = action_to_wrench(torch.tensor([[0.0, 1.0, 1.0, 1.0]], dtype=F64), p)
    torch.testing.assert_close(w[0, 1:], torch.tensor([0.01, 0.02, 0.005], dtype=F64))


def test_rotor_mixer_round_trip_and_hover():
    w = torch.tensor([[P.weight, 1e-3, -2e-3, 5e-4]], dtype=F64)
    f = rotor_thrusts_from_wrench(w, P)
    torch.testing.assert_close(wrench_from_rotor_thrusts(f, P), w, rtol=0, atol=1e-15)
    hover = rotor_thrusts_from_wrench(torch.tensor([[P.weight, 0, 0, 0]], dtype=F64), P)
    torch.testing.assert_close(hover, torch.full((1, 4), P.weight / 4, dtype=F64))
    # M3/M4 sit on the left (+y): more thrust there rolls the body positively about +x
    assert wrench_from_rotor_thrusts(torch.tensor([[0.0, 0.0, 1.0, 1.0]], dtype=F64), P)[0, 1] > 0


# --------------------------------------------------------------------------- hover, free fall, responses
@pytest.mark.parametrize("dtype,tol", [(F64, 1e-9), (torch.float32, 1e-3)])
def test_hover_holds_altitude_for_10_s(dtype, tol):
    dyn = QuadrotorDynamics(dtype=dtype)
    s = dyn.reset_state(4, pos=[0.0, 0.0, 0.5])
    a = hover_action(4, P, dtype=dtype)
    for _ in range(round(10.0 / P.policy_dt)):  # 500 policy steps
        s = dyn.step(s, a)
    assert (s.pos - torch.tensor([0.0, 0.0, 0.5], dtype=dtype)).abs().max() < tol
    assert s.lin_vel.abs().max() < tol and s.ang_vel.abs().max() == 0


def test_hover_with_motor_lag_and_drag_stays_at_rest():
    dyn = QuadrotorDynamics(QuadrotorParams(motor_time_constant=0.03, linear_drag=(5.6e-3, 5.6e-3, 6.2e-3),
                                            angular_drag=(1e-7, 1e-7, 2e-7)), dtype=F64)
    s = dyn.reset_state(2, pos=[0.0, 0.0, 1.0])
    for _ in range(100):
        s = dyn.step(s, hover_action(2, P, dtype=F64))
    torch.testing.assert_close(s.pos, torch.tensor([[0.0, 0.0, 1.0]] * 2, dtype=F64), rtol=0, atol=1e-10)


def test_free_fall_matches_closed_form():
    dyn = QuadrotorDynamics(dtype=F64)
    z0 = 100.0
    s = dyn.reset_state(1, pos=[0.0, 0.0, z0])
    off = torch.tensor([[-1.0, 0.0, 0.0, 0.0]], dtype=F64)  # zero thrust
    dt, g = P.dt, P.gravity
    for k in range(1, 101):
        s = dyn.step(s, off)
        n = 2 * k  # substeps so far
        t = n * dt
        # semi-implicit Euler: v_n = −g n dt, z_n = z0 − g dt² n(n+1)/2 = z0 − ½ g t² − ½ g t dt
        assert s.pos[0, 2].item() == pytest.approx(z0 - g * dt * dt * n * (n + 1) / 2, abs=1e-10)
        assert abs(s.pos[0, 2].item() - (z0 - 0.5 * g * t * t)) <= 0.5 * g * t * dt + 1e-10
        assert s.lin_vel[0, 2].item() == pytest.approx(-g * t, abs=1e-10)
    assert s.pos[0, :2].abs().max() == 0 and s.lin_vel[0, :2].abs().max() == 0


@pytest.mark.parametrize("a3", [0.5, -1.0])
def test_yaw_torque_gives_tau_over_jzz(a3):
    dyn = QuadrotorDynamics(dtype=F64)
    s = dyn.reset_state(1, pos=[0.0, 0.0, 1.0])
    a = torch.tensor([[P.hover_action, 0.0, 0.0, a3]], dtype=F64)
    alpha = 0.01 * a3 / 2.17e-5  # ω̇z = τz / Jzz (rad/s²)
    for k in range(1, 11):
        s = dyn.step(s, a)
        t = k * P.policy_dt
        assert s.ang_vel[0, 2].item() == pytest.approx(alpha * t, rel=1e-12)
        # Strang splitting integrates a constant torque's yaw angle exactly: ψ = ½ α t²
        psi = 0.5 * alpha * t * t
        wrapped = math.atan2(math.sin(psi), math.cos(psi))
        assert yaw_from_quat(s.quat)[0].item() == pytest.approx(wrapped, abs=1e-9)
    assert s.ang_vel[0, :2].abs().max() == 0
    torch.testing.assert_close(s.pos, torch.tensor([[0.0, 0.0, 1.0]], dtype=F64), rtol=0, atol=1e-12)


def test_roll_and_pitch_signs_tilt_thrust_as_right_handed_rotations():
    dyn = QuadrotorDynamics(dtype=F64)
    s = dyn.reset_state(2, pos=[0.0, 0.0, 1.0])
    a = torch.tensor([[P.hover_action, 0.2, 0.0, 0.0], [P.hover_action, 0.0, 0.2, 0.0]], dtype=F64)
    for _ in range(5):
        s = dyn.step(s, a)
    assert s.ang_vel[0, 0] > 0 and s.ang_vel[1, 1] > 0
    # +roll about x turns body z towards world −y; +pitch about y turns it towards world +x
    assert s.lin_vel[0, 1] < 0 and abs(s.lin_vel[0, 0]) < 1e-12
    assert s.lin_vel[1, 0] > 0 and abs(s.lin_vel[1, 1]) < 1e-12


# --------------------------------------------------------------------------- rotational invariants
def test_torque_free_spin_conserves_energy_and_world_momentum_exactly():
    p = QuadrotorParams(gravity=0.0)
    dyn = QuadrotorDynamics(p, dtype=F64)
    s = dyn.reset_state(3, ang_vel=[[2.0, 1.0, 20.0], [5.0, -3.0, 1.0], [0.3, 0.0, -40.0]],
                        quat=quat_from_axis_angle(torch.tensor([1.0, 2.0, 3.0], dtype=F64), torch.tensor(0.7, dtype=F64)))
    J = torch.tensor(p.inertia, dtype=F64)
    e0, l0 = _rot_energy(s, J), _momentum_world(s, J)
    off = torch.tensor([[-1.0, 0.0, 0.0, 0.0]] * 3, dtype=F64)
    for _ in range(round(10.0 / p.policy_dt)):
        s = dyn.step(s, off)
    torch.testing.assert_close(_rot_energy(s, J), e0, rtol=1e-12, atol=0)  # spec: 1e-3; exact flow: round-off
    torch.testing.assert_close(_momentum_world(s, J), l0, rtol=0, atol=1e-12 * l0.norm().item())
    assert (s.quat.norm(dim=-1) - 1).abs().max() < 1e-14
    # the body rate really precessed (a non-principal spin): (ωx, ωy) rotated, |ωxy| kept
    assert not torch.allclose(s.ang_vel[0, :2], torch.tensor([2.0, 1.0], dtype=F64), atol=1e-3)
    torch.testing.assert_close(s.ang_vel[:, :2].norm(dim=-1), torch.tensor([5**0.5, 34**0.5, 0.3], dtype=F64))


def test_rk4_torque_free_spin_asymmetric_body_within_spec_tolerance():
    p = QuadrotorParams(gravity=0.0, inertia=(1.4e-5, 1.7e-5, 2.17e-5), integrator="rk4")
    dyn = QuadrotorDynamics(p, dtype=F64)
    s = dyn.reset_state(1, ang_vel=[2.0, 1.0, 20.0])
    J = torch.tensor(p.inertia, dtype=F64)
    e0, l0 = _rot_energy(s, J), _momentum_world(s, J)
    off = torch.tensor([[-1.0, 0.0, 0.0, 0.0]], dtype=F64)
    for _ in range(round(10.0 / p.policy_dt)):
        s = dyn.step(s, off)
    assert ((_rot_energy(s, J) / e0 - 1).abs() < 1e-3).all()
    assert ((_momentum_world(s, J) - l0).norm() / l0.norm() < 1e-3).all()


def test_explicit_params_validation():
    with pytest.raises(ValueError):
        QuadrotorParams(inertia=(1.4e-5, 1.7e-5, 2.17e-5))  # "exact" needs Jxx == Jyy
    with pytest.raises(ValueError):
        QuadrotorParams(integrator="euler")


def test_exact_and_rk4_agree_under_torques():
    g = torch.Generator().manual_seed(3)
    s0 = QuadrotorDynamics(dtype=F64).reset_state(4, ang_vel=(torch.rand(4, 3, generator=g, dtype=F64) - 0.5) * 20)
    acts = _random_actions(10, 4, 0.3, seed=4)
    exact = _rollout(QuadrotorDynamics(dtype=F64), s0, acts)
    fine = QuadrotorDynamics(QuadrotorParams(integrator="rk4", dt=0.001, decimation=20), dtype=F64)
    ref = _rollout(fine, s0, acts)
    torch.testing.assert_close(exact.ang_vel, ref.ang_vel, rtol=0, atol=2e-3 * ref.ang_vel.abs().max().item())
    torch.testing.assert_close(exact.quat * torch.sign(exact.quat[:, :1] * ref.quat[:, :1]), ref.quat, rtol=0, atol=2e-3)


def test_quaternion_stays_unit_over_long_random_rollout():
    dyn = QuadrotorDynamics(dtype=torch.float32)
    s = dyn.reset_state(64, pos=[0.0, 0.0, 1.0])
    g = torch.Generator().manual_seed(0)
    for _ in range(1000):  # 20 s of full-range random actions (rates reach hundreds of rad/s)
        s = dyn.step(s, 2 * torch.rand(64, 4, generator=g) - 1)
    assert torch.isfinite(s.as_tensor()).all()
    assert (s.quat.norm(dim=-1) - 1).abs().max() < 1e-6


# --------------------------------------------------------------------------- options
def test_motor_lag_is_exact_first_order():
    tau_m = 0.03
    dyn = QuadrotorDynamics(QuadrotorParams(motor_time_constant=tau_m), dtype=F64)
    s = dyn.reset_state(1, wrench=[0.0, 0.0, 0.0, 0.0])
    cmd = torch.tensor([[1.0, 1.0, -1.0, 0.5]], dtype=F64)
    target = action_to_wrench(cmd, P)
    for k in range(1, 6):
        s = dyn.step(s, cmd)
        t = k * P.policy_dt
        torch.testing.assert_close(s.wrench, target * (1 - math.exp(-t / tau_m)), rtol=1e-12, atol=1e-15)
    # impulse-exact: ωz(t) = (τz/Jzz)(t − τ_m(1 − e^{−t/τ_m})) from rest
    t = 5 * P.policy_dt
    wz = target[0, 3].item() / 2.17e-5 * (t - tau_m * (1 - math.exp(-t / tau_m)))
    assert s.ang_vel[0, 2].item() == pytest.approx(wz, rel=1e-12)


def test_linear_drag_decays_velocity_in_body_axes():
    k = (5.6e-3, 5.6e-3, 6.2e-3)
    dyn = QuadrotorDynamics(QuadrotorParams(linear_drag=k), dtype=F64)
    yaw = torch.tensor([0.0, 1.0], dtype=F64)
    s = dyn.reset_state(2, pos=[0.0, 0.0, 1.0], lin_vel=[1.0, 0.0, 0.0], quat=quat_from_yaw(yaw))
    for _ in range(50):
        s = dyn.step(s, hover_action(2, P, dtype=F64))
    # horizontal drag is isotropic, so heading does not matter: v_n = (1 − dt k/m)^n v_0
    expected = (1 - P.dt * k[0] / P.mass) ** 100
    torch.testing.assert_close(s.lin_vel[:, 0], torch.full((2,), expected, dtype=F64), rtol=1e-12, atol=0)
    assert s.lin_vel[:, 1:].abs().max() < 1e-12


def test_angular_drag_exact_decay_of_spin():
    p = QuadrotorParams(angular_drag=(1e-6, 1e-6, 2e-6))
    dyn = QuadrotorDynamics(p, dtype=F64)
    s = dyn.reset_state(1, ang_vel=[0.0, 0.0, 10.0])
    for _ in range(25):
        s = dyn.step(s, hover_action(1, P, dtype=F64))
    assert s.ang_vel[0, 2].item() == pytest.approx(10.0 * math.exp(-2e-6 / 2.17e-5 * 0.5), rel=1e-12)


# --------------------------------------------------------------------------- batching, dtypes, devices
def test_batch_independence():
    dyn = QuadrotorDynamics(dtype=F64)
    g = torch.Generator().manual_seed(1)
    n = 6
    s0 = dyn.reset_state(n, pos=torch.rand(n, 3, generator=g, dtype=F64),
                         quat=torch.randn(n, 4, generator=g, dtype=F64),
                         ang_vel=torch.randn(n, 3, generator=g, dtype=F64) * 5)
    acts = _random_actions(20, n, 0.5, seed=2)
    batched = _rollout(dyn, s0, acts)
    for i in range(n):
        alone = _rollout(dyn, s0[i : i + 1], acts[:, i : i + 1])
        torch.testing.assert_close(alone.as_tensor(), batched[i : i + 1].as_tensor(), rtol=0, atol=1e-12)
    # perturbing env 0 leaves every other env bit-identical
    acts2 = acts.clone()
    acts2[:, 0] = -acts2[:, 0]
    other = _rollout(dyn, s0, acts2)
    assert not torch.equal(other[0:1].as_tensor(), batched[0:1].as_tensor())
    assert torch.equal(other[1:].as_tensor(), batched[1:].as_tensor())


def test_float32_agrees_with_float64():
    acts = _random_actions(50, 8, 0.2, seed=5)
    d64, d32 = QuadrotorDynamics(dtype=F64), QuadrotorDynamics(dtype=torch.float32)
    s64 = _rollout(d64, d64.reset_state(8, pos=[0.0, 0.0, 1.0]), acts)
    s32 = _rollout(d32, d32.reset_state(8, pos=[0.0, 0.0, 1.0]), acts.float())
    torch.testing.assert_close(s32.pos.double(), s64.pos, rtol=0, atol=1e-4)
    torch.testing.assert_close(s32.quat.double(), s64.quat, rtol=0, atol=1e-4)
    torch.testing.assert_close(s32.ang_vel.double(), s64.ang_vel, rtol=0, atol=1e-3)


@pytest.mark.parametrize("device", ["cpu", CUDA])
@pytest.mark.parametrize("integrator", ["exact", "rk4"])
def test_device_matches_cpu_float64_without_host_syncs(device, integrator):
    p = QuadrotorParams(integrator=integrator, motor_time_constant=0.03, linear_drag=(5.6e-3, 5.6e-3, 6.2e-3))
    acts = _random_actions(25, 16, 0.3, seed=6)
    ref_dyn = QuadrotorDynamics(p, dtype=F64)
    ref = _rollout(ref_dyn, ref_dyn.reset_state(16, pos=[0.0, 0.0, 1.0]), acts)
    dyn = QuadrotorDynamics(p, device=device, dtype=torch.float32)
    s = dyn.reset_state(16, pos=[0.0, 0.0, 1.0])
    acts_dev = acts.to(device=device, dtype=torch.float32)
    s = dyn.step(s, acts_dev[0])  # warms the constant cache (host → device copies) outside the check
    if device == "cuda":
        torch.cuda.set_sync_debug_mode("error")  # any .item()/.cpu()/nonzero in the step raises
    try:
        for a in acts_dev[1:]:
            s = dyn.step(s, a)
    finally:
        if device == "cuda":
            torch.cuda.set_sync_debug_mode("default")
    assert s.device.type == device
    torch.testing.assert_close(s.as_tensor().cpu().double(), ref.as_tensor(), rtol=0, atol=1e-3)


# --------------------------------------------------------------------------- state and quaternion helpers
def test_state_helpers():
    dyn = QuadrotorDynamics(dtype=F64)
    roll90 = quat_from_axis_angle(torch.tensor([1.0, 0.0, 0.0], dtype=F64), torch.tensor(math.pi / 2, dtype=F64))
    s = dyn.reset_state(2, quat=torch.stack((torch.tensor([1.0, 0, 0, 0], dtype=F64), roll90)), lin_vel=[0.0, 0.0, 1.0])
    torch.testing.assert_close(s.projected_gravity(), torch.tensor([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0]], dtype=F64))
    torch.testing.assert_close(s.lin_vel_body(), torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]], dtype=F64))
    torch.testing.assert_close(QuadrotorState.from_tensor(s.as_tensor()).as_tensor(), s.as_tensor())
    fresh = dyn.reset_state(2, pos=[9.0, 9.0, 9.0])
    mixed = s.where(torch.tensor([True, False]), fresh)
    assert mixed.pos[0, 0] == 9.0 and mixed.pos[1, 0] == 0.0 and torch.equal(mixed.quat[1], roll90)


def test_quaternion_helpers():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(32, 4, generator=g, dtype=F64)
    q = q / q.norm(dim=-1, keepdim=True)
    v = torch.randn(32, 3, generator=g, dtype=F64)
    R = quat_to_rotmat(q)
    torch.testing.assert_close(quat_rotate(q, v), (R @ v[..., None])[..., 0])
    torch.testing.assert_close(quat_rotate_inverse(q, quat_rotate(q, v)), v)
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3, dtype=F64).expand(32, 3, 3))
    # composition: rotating by a ⊗ b is rotating by b, then by a
    a, b = q[:16], q[16:]
    torch.testing.assert_close(quat_rotate(quat_mul(a, b), v[:16]), quat_rotate(a, quat_rotate(b, v[:16])))
    torch.testing.assert_close(quat_mul(q, quat_conjugate(q)), torch.tensor([1.0, 0, 0, 0], dtype=F64).expand(32, 4))
    # rotation vectors round-trip, including ~0 and near π
    r = torch.randn(32, 3, generator=g, dtype=F64)
    r = torch.cat((r, torch.zeros(1, 3, dtype=F64), torch.tensor([[1e-9, 0, 0], [0, 0, math.pi - 1e-6]], dtype=F64)))
    norm = r.norm(dim=-1, keepdim=True)
    short_way = torch.where(norm > math.pi, r - 2 * math.pi * r / norm, r)  # all |r| < 2π here
    torch.testing.assert_close(quat_to_rotvec(quat_from_rotvec(r)), short_way, atol=1e-6, rtol=1e-6)
    axis, ang = torch.tensor([0.0, 0.0, 1.0], dtype=F64), torch.tensor(0.3, dtype=F64)
    torch.testing.assert_close(quat_from_axis_angle(axis, ang), quat_from_yaw(ang))
    assert yaw_from_quat(quat_from_yaw(torch.tensor(2.5, dtype=F64))).item() == pytest.approx(2.5)
    # the exp map is finite with a finite gradient at zero rate
    w = torch.zeros(1, 3, dtype=F64, requires_grad=True)
    quat_exp(w).sum().backward()
    assert torch.isfinite(w.grad).all()
    torch.testing.assert_close(quat_exp(torch.zeros(1, 3, dtype=F64)), torch.tensor([[1.0, 0, 0, 0]], dtype=F64))


def test_state_finite_equals_isfinite_all():
    s = QuadrotorDynamics().reset_state(6, pos=[0.0, 0.0, 1.0])
    s.pos[1, 0] = float("nan")
    s.quat[2, 3] = float("inf")
    s.wrench[3, 1] = -float("inf")
    s.lin_vel[4, 2] = 3e38  # finite however large (x·0 is 0)
    assert torch.equal(s.finite(), torch.isfinite(s.as_tensor()).all(-1))
    assert s.finite().tolist() == [True, False, False, False, True, True]


def test_component_major_rotation_and_body_observation():
    from reciperl.envs.drones.dynamics import body_observation, rotation_matrix_t, to_body_t

    g = torch.Generator().manual_seed(0)
    q = torch.randn(32, 4, generator=g, dtype=F64)
    q = q / q.norm(dim=-1, keepdim=True)
    v = torch.randn(32, 3, generator=g, dtype=F64)
    rot = rotation_matrix_t(q.t().contiguous())
    torch.testing.assert_close(rot.permute(2, 0, 1), quat_to_rotmat(q))
    torch.testing.assert_close(to_body_t(rot, v.t()[None])[0].t(), quat_rotate_inverse(q, v))
    s = QuadrotorDynamics(dtype=F64).reset_state(32, quat=q, lin_vel=v, ang_vel=v.flip(-1), pos=v * 2)
    goal = torch.randn(32, 3, generator=g, dtype=F64)
    ref = torch.cat((s.lin_vel_body(), s.ang_vel, s.projected_gravity(), quat_rotate_inverse(s.quat, goal - s.pos), s.pos), -1)
    torch.testing.assert_close(body_observation(s, goal, append_pos=True), ref)
    torch.testing.assert_close(body_observation(s, goal), ref[:, :12])
