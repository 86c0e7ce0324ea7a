"""``env.opponent=SPEC``: the string form of the combat views' fixed other side, turned into a policy.

``reciperl/CombatAttacker-v0`` and ``reciperl/CombatDefender-v0`` (``make_combat_attacker`` /
``make_combat_defender``) take their opponent as a policy object. A recipe or the CLI names it as a
string instead (``--set env.opponent=runs/<selfplay-run>``, ``builtin:combat-defender``), and
resolving that string takes the population, tournament and stacked-policy code of this package,
which the env layer must not import. So the env hands the string to
:func:`reciperl.envs.options.resolve_option_value`, and this module registers
:func:`resolve_opponent` there as the ``opponent`` resolver when it is imported (``import reciperl``
imports it). The modules that load players are imported inside the function: registering costs nothing.
"""

from __future__ import annotations

from typing import Any

from torch import Tensor

from reciperl.envs.drones.combat import OBS_DIM, SCRIPTED_OPPONENT, STATE_DIM, attacker_controller, defender_controller
from reciperl.envs.multiagent import Policy
from reciperl.envs.options import register_option_resolver


def resolve_opponent(spec: str, side: str, env: Any) -> Policy:
    """The fixed ``side`` player of a single-agent combat view ``env``, from the string ``spec``.

    ``spec``: ``"scripted"`` (``attacker_controller`` / ``defender_controller``), ``builtin:NAME`` (the
    combat game's built-in controllers, :data:`reciperl.experts.combat.COMBAT_BUILTINS`:
    ``combat-attacker``, ``combat-defender``, ``combat-defender-balanced``, ``combat-hover``), a
    checkpoint (``.pt``), a run directory, or a population / self-play run directory (its latest
    member: a self-play run's final ``side`` policy). A policy trained on the other observation layout
    gets its own (``egocentric_from_state``, or the env's ``state()``), as in tournaments. ``env`` is
    the ``BatchedCombat`` it plays in (its ``observation`` mode and ``state()``). A bad ``spec`` is one
    ``ValueError`` line starting ``env.opponent=<spec>:``.
    """
    if spec == SCRIPTED_OPPONENT:
        return attacker_controller if side == "attacker" else defender_controller
    from reciperl.experts import BUILTIN_PREFIX
    from reciperl.experts.base import ExpertError
    from reciperl.experts.combat import COMBAT_BUILTINS, builtin_names, combat_builtin

    if spec.startswith(BUILTIN_PREFIX):  # the combat game's controllers, bound to the side they play here
        name = spec[len(BUILTIN_PREFIX):]
        if name not in COMBAT_BUILTINS:
            raise ValueError(f"env.opponent={spec!r}: no such built-in controller of the combat game; its built-in "
                             f"controllers are {builtin_names()}")
        try:
            return combat_builtin(name, side)
        except ExpertError as e:
            raise ValueError(f"env.opponent={spec!r}: {e}") from None
    from reciperl.selfplay.population import PopulationError
    from reciperl.selfplay.stacked import accepted_dims, adapt_input, choose_adapter
    from reciperl.selfplay.tournament import load_players, resolve_players

    try:
        players = resolve_players(spec, side)
    except PopulationError as e:
        raise ValueError(f"env.opponent={spec!r}: {e}") from None
    trained = [p for p in players if p.kind != "scripted"] or players
    latest = max(trained, key=lambda p: p.step)  # a population or self-play run: its latest member
    policy = load_players([latest])[0]
    obs_kind = env.observation
    choice = choose_adapter(accepted_dims(policy), obs_kind)
    if choice is None:
        raise ValueError(f"env.opponent={spec!r}: the {side} policy takes {accepted_dims(policy)} inputs; the combat game "
                         f"provides {STATE_DIM} (state) or {OBS_DIM} (egocentric) values")
    adapter = choice[0]
    if adapter == "obs":
        return policy

    def adapted(obs: Tensor) -> Tensor:
        state = env.state() if "state" in adapter else None  # FixedOpponentEnv acts on the current step's obs
        return policy(adapt_input(adapter, obs, state, side, obs_kind))

    return adapted


register_option_resolver("opponent", resolve_opponent)

__all__ = ["resolve_opponent"]
