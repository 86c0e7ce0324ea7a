"""Per-side learner settings of a self-play recipe: ``multiagent.side_overrides``.

Both sides of a self-play run learn from one recipe. ``multiagent.side_overrides`` lets one side's
*learner* differ (beyond the thesis *Autonomous Drone Control: A Reinforcement Learning Approach*, in
which both sides share every setting): ``side:key=value`` items, for example
``attacker:noise.std_init=0.05`` (the attacker explores with a wider action noise than the defender)
or ``defender:lr.lr=3e-5``. Only the sections a learner owns may differ (:data:`SIDE_SECTIONS`): the
rollout, the env, the budget, the network and the self-play schedule are the game both sides play
and stay shared. A side's recipe is the base recipe with its items applied, validated like any recipe;
each side's checkpoints and population members store their own.
"""

from __future__ import annotations

import dataclasses

from reciperl.recipe.config import Recipe
from reciperl.recipe.overrides import RecipeError, from_dict, parse_overrides

#: the recipe sections a side's learner may set on its own
SIDE_SECTIONS = ("objective", "trust_region", "advantage", "value", "update", "code_level", "noise", "lr", "optimizer")


def parse_side_overrides(items: tuple[str, ...] | list[str]) -> dict[str, dict[str, str]]:
    """``("attacker:noise.std_init=0.05", ...)`` -> ``{"attacker": {"noise.std_init": "0.05"}}`` (values unparsed).

    Raises a RecipeError naming the item for a malformed one, a key outside :data:`SIDE_SECTIONS` or a
    key set twice for one side.
    """
    out: dict[str, dict[str, str]] = {}
    example = "e.g. multiagent.side_overrides=attacker:noise.std_init=0.05"
    for item in items:
        side, sep, kv = str(item).partition(":")
        key, eq, value = kv.partition("=")
        side, key = side.strip(), key.strip()
        if not sep or not eq or not side or not key:
            raise RecipeError(f"multiagent.side_overrides entry {item!r} is not side:key=value; {example}")
        section = key.split(".", 1)[0]
        if section not in SIDE_SECTIONS or "." not in key:
            raise RecipeError(f"multiagent.side_overrides entry {item!r} sets {key}, which both sides share; a side may set keys "
                         f"of {', '.join(SIDE_SECTIONS)} only ({example})")
        keys = out.setdefault(side, {})
        if key in keys:
            raise RecipeError(f"multiagent.side_overrides sets {key} of the {side} twice")
        keys[key] = value.strip()
    return out


def side_items(key: str, items: tuple[str, ...] | list[str], sides: tuple[str, ...], form: str,
               example: str) -> list[tuple[str, str]]:
    """``side=value`` items of the recipe list ``key`` (``multiagent.experts``, ``multiagent.pool_anchors``) as
    ``(side, value)`` pairs, in order. A RecipeError names an item that is not ``form`` (with ``example``) or
    a side the game lacks; which repetitions are allowed is the caller's rule."""
    out = []
    for item in items:
        side, sep, value = str(item).partition("=")
        side, value = side.strip(), value.strip()
        if not sep or not value:
            raise RecipeError(f"{key} entry {item!r} is not {form}; e.g. {example}")
        if side not in sides:
            raise RecipeError(f"{key} names the side {side!r}; the sides of this game are {', '.join(sides)}")
        out.append((side, value))
    return out


def side_learner_recipe(recipe: Recipe, side: str, check_device_available: bool = True) -> Recipe:
    """The recipe of ``side``'s learner: ``recipe`` with its ``multiagent.side_overrides`` for ``side`` applied.

    The result keeps every shared section and has no side overrides of its own; a side the overrides
    do not name gets the base recipe (with the overrides cleared). A RecipeError names a bad key or value
    (``check_device_available`` as in :func:`reciperl.recipe.overrides.validate`).
    """
    ma = recipe.multiagent
    mine = parse_side_overrides(ma.side_overrides).get(side, {})
    base = dataclasses.replace(recipe, multiagent=dataclasses.replace(ma, side_overrides=()))
    if not mine:
        return base
    try:
        return from_dict(parse_overrides([f"{k}={v}" for k, v in mine.items()]), base=base,
                         check_device_available=check_device_available)
    except RecipeError as e:
        raise RecipeError(f"multiagent.side_overrides for the {side}: {e}") from None


def check_side_names(recipe: Recipe, sides: tuple[str, ...], env_id: str) -> None:
    """A RecipeError when ``multiagent.side_overrides`` names a side the game ``env_id`` does not have."""
    unknown = [s for s in parse_side_overrides(recipe.multiagent.side_overrides) if s not in sides]
    if unknown:
        raise RecipeError(f"multiagent.side_overrides names the side {unknown[0]!r}; the sides of {env_id} are {', '.join(sides)}")


__all__ = ["SIDE_SECTIONS", "check_side_names", "parse_side_overrides", "side_items", "side_learner_recipe"]
