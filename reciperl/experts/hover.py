"""The scripted PD position controller of the drone tasks: the hover task's expert and sanity baseline.

It acts on the hover task's 12-value observation (body linear velocity, body angular velocity,
projected gravity, goal in the body frame; ``reciperl/QuadcopterHover-v0``) and returns the
``Box(−1, 1, (4,))`` action of IsaacLab's Crazyflie action map (thrust, roll, pitch, yaw moments).
:func:`hover_expert` wraps it as a named :class:`~reciperl.experts.base.Expert` (``hover-pd``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from reciperl.envs.drones.dynamics import QuadrotorParams
from reciperl.experts.base import Expert


def hover_controller(obs: Tensor, params: QuadrotorParams = QuadrotorParams(), kp: float = 1.5, kd: float = 1.8,
                     k_att: float = 0.3, k_rate: float = 0.035, max_lateral: float = 4.0) -> Tensor:
    """A scripted cascaded PD position controller on the task's own observation (a sanity baseline).

    Outer loop: desired acceleration ``kp·e_b − kd·v_b`` (e_b the goal in the body frame), lateral
    part capped at ``max_lateral`` m/s², plus gravity compensation: the desired specific force.
    Thrust is its component along body z. Inner loop: roll/pitch moments that turn body z towards
    that force (PD on the small-angle tilt error and the body rates), yaw rate damped. Gains are
    sized for this airframe: 0.01 N·m on 1.4e-5 kg·m² is 714 rad/s² per unit action, so k_att = 0.3,
    k_rate = 0.035 give ωn ≈ 15 rad/s with ζ ≈ 0.8, comfortably inside the 50 Hz control rate.
    """
    v_b, w_b, g_b, e_b = obs[:, 0:3], obs[:, 3:6], obs[:, 6:9], obs[:, 9:12]
    acc = kp * e_b - kd * v_b
    lat = torch.linalg.vector_norm(acc[:, :2], dim=-1, keepdim=True)
    acc = torch.cat((acc[:, :2] * (max_lateral / lat.clamp(min=max_lateral)), acc[:, 2:]), -1)
    force = acc - params.gravity * g_b  # desired specific force in the body frame
    a0 = 2 * params.mass * force[:, 2].clamp(min=0.0) / params.max_thrust - 1
    f = force / torch.linalg.vector_norm(force, dim=-1, keepdim=True).clamp(min=1e-6)
    # positive roll turns body z towards −y, positive pitch towards +x (dynamics' sign convention)
    roll = -k_att * f[:, 1] - k_rate * w_b[:, 0]
    pitch = k_att * f[:, 0] - k_rate * w_b[:, 1]
    yaw = -k_rate * w_b[:, 2]
    return torch.stack((a0, roll, pitch, yaw), -1).clamp(-1.0, 1.0)


def hover_expert(params: QuadrotorParams = QuadrotorParams()) -> Expert:
    """:func:`hover_controller` as the ``hover-pd`` expert of ``reciperl/QuadcopterHover-v0``."""
    return Expert(lambda obs: hover_controller(obs, params), "hover-pd",
                  gym.spaces.Box(-np.inf, np.inf, (12,), np.float32), gym.spaces.Box(-1.0, 1.0, (4,), np.float32))


__all__ = ["hover_controller", "hover_expert"]
