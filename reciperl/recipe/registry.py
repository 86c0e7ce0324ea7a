"""Preset recipes: YAML files shipped in ``reciperl/recipe/presets`` (``extends:`` chains allowed)."""

from __future__ import annotations

import difflib
from functools import lru_cache
from pathlib import Path
from typing import Any

import yaml

from reciperl.recipe.config import Recipe
from reciperl.recipe.overrides import RecipeError, apply_overrides, from_dict, load_yaml, read_yaml_mapping

PRESET_DIR = Path(__file__).parent / "presets"


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


@lru_cache(maxsize=None)
def _raw(name: str) -> dict[str, Any]:
    path = PRESET_DIR / f"{name}.yaml"
    if not path.exists():
        near = difflib.get_close_matches(name, preset_names(), n=3, cutoff=0.4)
        hint = f" Did you mean: {', '.join(near)}?" if near else ""
        raise RecipeError(f"unknown recipe '{name}'.{hint} (`reciperl recipe list` shows all; a path to a .yaml file works too)")
    data = yaml.safe_load(path.read_text()) or {}
    return data


def preset(name: str, _seen: tuple[str, ...] = ()) -> Recipe:
    """The preset ``name`` with its ``extends`` chain applied on top of the Recipe defaults."""
    if name in _seen:
        raise RecipeError(f"preset '{name}' extends itself through {' -> '.join(_seen)}")
    data = dict(_raw(name))
    parent = data.pop("extends", None)
    base = preset(parent, _seen + (name,)) if parent else Recipe()
    data["name"] = name
    return from_dict(data, base=base)


def load_recipe(spec: str | Recipe, overrides: dict[str, Any] | list[str] | None = None) -> Recipe:
    """A preset name, a YAML path (may itself ``extends:`` a preset) or a Recipe, plus overrides."""
    if isinstance(spec, Recipe):
        recipe = spec
    elif spec.endswith((".yaml", ".yml")) or Path(spec).is_file():
        data = read_yaml_mapping(spec)
        parent = data.pop("extends", None)
        recipe = from_dict(data, base=preset(parent) if parent else Recipe())
    else:
        recipe = preset(spec)
    return apply_overrides(recipe, overrides)


__all__ = ["preset", "preset_names", "load_recipe", "load_yaml"]
