"""The hover task's expert: its scripted PD position controller as the named ``hover-pd`` expert.

The controller itself, :func:`~reciperl.envs.drones.hover.hover_controller`, lives with the env (as
the combat scripts do), because the combat env's scripted sides fly it and an env imports nothing
from ``reciperl.experts``; it is re-exported here under its old path. It acts on the hover task's
12-value observation (body linear velocity, body angular velocity, projected gravity, goal in the
body frame; ``reciperl/QuadcopterHover-v0``) and returns the ``Box(−1, 1, (4,))`` action of
IsaacLab's Crazyflie action map (thrust, roll, pitch, yaw moments). :func:`hover_expert` wraps it as
a named :class:`~reciperl.experts.base.Expert` (``hover-pd``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from reciperl.envs.drones.dynamics import QuadrotorParams
from reciperl.envs.drones.hover import hover_controller
from reciperl.experts.base import Expert


def hover_expert(params: QuadrotorParams = QuadrotorParams()) -> Expert:
    """:func:`hover_controller` as the ``hover-pd`` expert of ``reciperl/QuadcopterHover-v0``."""
    return Expert(lambda obs: hover_controller(obs, params), "hover-pd",
                  gym.spaces.Box(-np.inf, np.inf, (12,), np.float32), gym.spaces.Box(-1.0, 1.0, (4,), np.float32))


__all__ = ["hover_controller", "hover_expert"]
