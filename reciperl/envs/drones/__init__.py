"""Drone environments: a batched torch quadrotor (IsaacLab's Crazyflie) and, on top of it, the tasks.

``dynamics`` holds the rigid-body model and IsaacLab's action map, ``quaternion`` the (w, x, y, z)
helpers it uses. ``hover`` (Task 0) is IsaacLab's hover task; ``nav`` (Task A) and ``combat`` (Task B)
are the tasks of chapters 4 and 5 of the thesis *Autonomous Drone Control: A Reinforcement Learning
Approach*.
"""

from reciperl.envs.drones import quaternion
from reciperl.envs.drones.dynamics import (
    CRAZYFLIE_LINEAR_DRAG,
    CRAZYFLIE_MOTOR_TIME_CONSTANT,
    QuadrotorDynamics,
    QuadrotorParams,
    QuadrotorState,
    action_to_wrench,
    hover_action,
    rotor_thrusts_from_wrench,
    wrench_from_rotor_thrusts,
    wrench_to_action,
)

__all__ = [
    "CRAZYFLIE_LINEAR_DRAG",
    "CRAZYFLIE_MOTOR_TIME_CONSTANT",
    "QuadrotorDynamics",
    "QuadrotorParams",
    "QuadrotorState",
    "action_to_wrench",
    "hover_action",
    "quaternion",
    "rotor_thrusts_from_wrench",
    "wrench_from_rotor_thrusts",
    "wrench_to_action",
]
