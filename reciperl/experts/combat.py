"""The combat task's scripted attacker and defender as named experts (``combat-attacker``, ``combat-defender``).

The controllers themselves live with the env (:func:`reciperl.envs.drones.combat.attacker_controller`,
:func:`~reciperl.envs.drones.combat.defender_controller`); they act on the global state of the
thesis's eq. 5 (35 values, the env's default ``observation=state``) or on a side's egocentric
observation (21 values, ``observation=egocentric``) and return the ``Box(−1, 1, (4,))`` Crazyflie action.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from reciperl.experts.base import Expert

SIDES = ("attacker", "defender")


def combat_expert(side: str) -> Expert:
    """The scripted controller of ``side`` as an :class:`Expert` named ``combat-<side>``."""
    if side not in SIDES:
        raise ValueError(f"unknown combat side {side!r}; choose attacker or defender")
    from reciperl.envs.drones import combat

    fn = combat.attacker_controller if side == "attacker" else combat.defender_controller
    e = Expert(fn, f"combat-{side}", gym.spaces.Box(-np.inf, np.inf, (combat.STATE_DIM,), np.float32),
               gym.spaces.Box(-1.0, 1.0, (4,), np.float32))
    e.accepted_dims = (combat.STATE_DIM, 21)  # either observation mode
    e.obs_dim = e.accepted_dims  # predict() accepts both widths too
    return e


__all__ = ["SIDES", "combat_expert"]
