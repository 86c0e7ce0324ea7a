"""Preset recipes: YAML files shipped in ``reciperl/recipe/presets`` (``extends:`` chains allowed).

``extends:`` in a preset or a recipe file names a preset (``extends: ppo``) or another recipe YAML
file (``extends: base.yaml`` or any value with a ``/``; relative to the extending file's folder);
chains of any length work and a cycle is an error naming it.
"""

from __future__ import annotations

import difflib
from functools import lru_cache
from pathlib import Path
from typing import Any

from reciperl.recipe.catalog import PRESET_DIR, preset_names
from reciperl.recipe.config import Recipe
from reciperl.recipe.overrides import RecipeError, apply_overrides, from_dict, load_yaml, read_yaml_mapping

@lru_cache(maxsize=None)
def _raw(name: str) -> dict[str, Any]:
    path = PRESET_DIR / f"{name}.yaml"
    if not path.exists():
        near = difflib.get_close_matches(name, preset_names(), n=3, cutoff=0.4)
        hint = f" Did you mean: {', '.join(near)}?" if near else ""
        raise RecipeError(f"unknown recipe '{name}'.{hint} (`reciperl recipe list` shows all; a path to a .yaml file works too)")
    return read_yaml_mapping(path, "preset file")


def _is_path(spec: str) -> bool:
    return spec.endswith((".yaml", ".yml")) or Path(spec).is_file()


def _parent(parent: Any, where: str, folder: Path, seen: tuple[str, ...]) -> Recipe:
    """The recipe an ``extends:`` value names (``None``: the Recipe defaults)."""
    if parent is None:
        return Recipe()
    if not isinstance(parent, str) or not parent.strip():
        shown = "an empty string" if isinstance(parent, str) else f"{type(parent).__name__} {parent!r}"
        raise RecipeError(f"{where}: 'extends' must be one preset name or the path of a recipe YAML file "
                          f"(e.g. extends: ppo, or extends: base.yaml), not {shown}")
    parent = parent.strip()
    if parent.endswith((".yaml", ".yml")) or "/" in parent or "\\" in parent:
        path = Path(parent) if Path(parent).is_absolute() else folder / parent
        return _from_file(path, seen)
    return preset(parent, seen)


def _from_file(path: Path, seen: tuple[str, ...] = ()) -> Recipe:
    key = str(path.resolve())
    if key in seen:
        raise RecipeError(f"recipe file {path} extends itself through {' -> '.join(seen + (key,))}")
    data = dict(read_yaml_mapping(path))
    parent = data.pop("extends", None)
    return from_dict(data, base=_parent(parent, f"recipe file {path}", path.parent, seen + (key,)))


def preset(name: str, _seen: tuple[str, ...] = ()) -> Recipe:
    """The preset ``name`` with its ``extends`` chain applied on top of the Recipe defaults."""
    if name in _seen:
        raise RecipeError(f"preset '{name}' extends itself through {' -> '.join(_seen + (name,))}")
    data = dict(_raw(name))
    parent = data.pop("extends", None)
    base = _parent(parent, f"preset '{name}'", PRESET_DIR, _seen + (name,))
    data["name"] = name
    return from_dict(data, base=base)


def load_recipe(spec: str | Recipe, overrides: dict[str, Any] | list[str] | None = None) -> Recipe:
    """A preset name, a YAML path (may itself ``extends:`` a preset or a file) or a Recipe, plus overrides."""
    if isinstance(spec, Recipe):
        recipe = spec
    elif not isinstance(spec, (str, Path)):
        raise RecipeError(f"a recipe is a preset name, a YAML file or a Recipe, not {type(spec).__name__} {spec!r}")
    elif _is_path(str(spec)):
        recipe = _from_file(Path(spec))
    else:
        recipe = preset(str(spec))
    return apply_overrides(recipe, overrides)


__all__ = ["preset", "preset_names", "load_recipe", "load_yaml"]
