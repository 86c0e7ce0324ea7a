"""The combat task's scripted controllers as named experts.

=============================  ==========  ==================================================================
name                           plays       what
=============================  ==========  ==================================================================
``combat-attacker``            attacker    flies straight at the target (``attacker_controller``, 6 m/s² lateral)
``combat-defender``            defender    pursues the attacker (``defender_controller``, 10 m/s² lateral)
``combat-defender-balanced``   defender    the same pursuit at the attacker script's 6 m/s² lateral limit
``combat-hover``               either      hovers at its spawn (``hover_in_place_controller``): a motionless opponent
=============================  ==========  ==================================================================

The controllers themselves live with the env (:mod:`reciperl.envs.drones.combat`); they act on the
global state of the thesis's eq. 5 (35 values, the env's default ``observation=state``) or on a side's
egocentric observation (21 values, ``observation=egocentric``) and return the ``Box(−1, 1, (4,))``
Crazyflie action. ``combat-hover`` plays either side, so on the 35-value state it needs to be told
which drone is its own: :func:`combat_builtin` with ``side`` (the ``env.opponent`` resolver passes
it); without a side it takes the egocentric observation only.
"""

from __future__ import annotations

from typing import Callable

import gymnasium as gym
import numpy as np
from torch import Tensor

from reciperl.experts.base import Expert, ExpertError

SIDES = ("attacker", "defender")

#: the combat game's built-in controllers: name -> (the sides it can play, one-line description)
COMBAT_BUILTINS: dict[str, tuple[tuple[str, ...], str]] = {
    "combat-attacker": (("attacker",), "scripted attacker of the combat task"),
    "combat-defender": (("defender",), "scripted defender of the combat task"),
    "combat-defender-balanced": (("defender",), "scripted defender of the combat task at the attacker's 6 m/s2 lateral limit"),
    "combat-hover": (SIDES, "either side of the combat task hovering at its spawn (a motionless opponent)"),
}


def _controller(name: str, side: str | None) -> Callable[[Tensor], Tensor]:
    from reciperl.envs.drones import combat

    if name == "combat-attacker":
        return combat.attacker_controller
    if name == "combat-defender":
        return combat.defender_controller
    if name == "combat-defender-balanced":
        return combat.balanced_defender_controller
    if side is not None:
        return lambda obs: combat.hover_in_place_controller(obs, side)

    def hover(obs: Tensor) -> Tensor:
        if obs.shape[-1] != combat.OBS_DIM:
            raise ExpertError(f"combat-hover plays either side, so on the {obs.shape[-1]}-value global state it needs its "
                              f"side: use env.opponent=builtin:combat-hover (which passes it) or "
                              f"reciperl.experts.combat.combat_builtin('combat-hover', side)")
        return combat.hover_in_place_controller(obs, "attacker")  # egocentric: the same law for either side

    return hover


def combat_builtin(name: str, side: str | None = None) -> Expert:
    """The combat controller ``name`` (``COMBAT_BUILTINS``) as an :class:`Expert`, playing ``side`` if given.

    A name that cannot play ``side`` is refused in one line naming the ones that can.
    """
    if name not in COMBAT_BUILTINS:
        raise ExpertError(f"unknown combat controller {name!r}; the combat game's built-in controllers: {builtin_names()}")
    sides = COMBAT_BUILTINS[name][0]
    if side is not None and side not in sides:
        if side not in SIDES:
            raise ValueError(f"unknown combat side {side!r}; choose attacker or defender")
        can = ", ".join(f"builtin:{n}" for n, (s, _) in COMBAT_BUILTINS.items() if side in s)
        raise ExpertError(f"builtin:{name} plays the {' or '.join(sides)}, not the {side}; the {side}'s built-in "
                          f"controllers: {can}")
    from reciperl.envs.drones import combat

    dims = (combat.STATE_DIM, combat.OBS_DIM) if (len(sides) == 1 or side) else (combat.OBS_DIM,)
    e = Expert(_controller(name, side), name, gym.spaces.Box(-np.inf, np.inf, (dims[0],), np.float32),
               gym.spaces.Box(-1.0, 1.0, (4,), np.float32))
    e.accepted_dims = dims
    e.obs_dim = e.accepted_dims  # predict() accepts both widths too
    e.side = side if side is not None else (sides[0] if len(sides) == 1 else None)
    return e


def combat_expert(side: str) -> Expert:
    """The scripted controller of ``side`` as an :class:`Expert` named ``combat-<side>``."""
    if side not in SIDES:
        raise ValueError(f"unknown combat side {side!r}; choose attacker or defender")
    return combat_builtin(f"combat-{side}")


def builtin_names(side: str | None = None) -> str:
    """``builtin:NAME (sides)`` of every combat controller (those that can play ``side``), comma-separated."""
    return ", ".join(f"builtin:{n} ({' or '.join(s)})" for n, (s, _) in COMBAT_BUILTINS.items() if side is None or side in s)


__all__ = ["COMBAT_BUILTINS", "SIDES", "builtin_names", "combat_builtin", "combat_expert"]
