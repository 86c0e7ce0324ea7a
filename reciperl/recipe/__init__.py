"""Recipes: typed configs, dotted-key overrides, presets."""

from reciperl.recipe.config import Recipe
from reciperl.recipe.overrides import RecipeError, apply_overrides, diff, from_dict, to_dict, to_yaml
from reciperl.recipe.registry import load_recipe, preset, preset_names

__all__ = ["Recipe", "RecipeError", "apply_overrides", "diff", "from_dict", "to_dict", "to_yaml", "load_recipe", "preset", "preset_names"]
