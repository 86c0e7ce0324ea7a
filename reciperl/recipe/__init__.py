"""Recipes: typed configs, dotted-key overrides, presets.

The names below are imported on first use (PEP 562 ``__getattr__``): the recipe config takes its
field choices from the ingredient registries, which import torch, and the preset catalogue
(:mod:`reciperl.recipe.catalog`, behind ``reciperl recipe list``) must not.
"""

from __future__ import annotations

from reciperl.lazy import lazy_attributes

#: public name -> the module defining it
_LAZY = {
    "Recipe": "reciperl.recipe.config",
    **{n: "reciperl.recipe.overrides" for n in ("RecipeError", "apply_overrides", "diff", "from_dict", "to_dict", "to_yaml")},
    **{n: "reciperl.recipe.registry" for n in ("load_recipe", "preset", "preset_names")},
}

__all__ = ["Recipe", "RecipeError", "apply_overrides", "diff", "from_dict", "to_dict", "to_yaml", "load_recipe", "preset", "preset_names"]


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals(), __all__)
