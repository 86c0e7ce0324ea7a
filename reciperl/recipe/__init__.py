"""Recipes: typed configs, dotted-key overrides, presets.

The names below are imported on first use (PEP 562 ``__getattr__``): the recipe config takes its
field choices from the ingredient registries, which import torch, and the preset catalogue
(:mod:`reciperl.recipe.catalog`, behind ``reciperl recipe list``) must not.
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> the module defining it
_LAZY = {
    "Recipe": "reciperl.recipe.config",
    **{n: "reciperl.recipe.overrides" for n in ("RecipeError", "apply_overrides", "diff", "from_dict", "to_dict", "to_yaml")},
    **{n: "reciperl.recipe.registry" for n in ("load_recipe", "preset", "preset_names")},
}

__all__ = ["Recipe", "RecipeError", "apply_overrides", "diff", "from_dict", "to_dict", "to_yaml", "load_recipe", "preset", "preset_names"]


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'reciperl.recipe' has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
