"""reciperl: on-policy policy-gradient RL where every algorithm is a recipe of named ingredients."""

from __future__ import annotations

__version__ = "0.1.0"

from reciperl.api import evaluate, load_recipe, train  # noqa: E402
from reciperl.envs import native as _native  # noqa: E402,F401  (registers the native envs)

__all__ = ["train", "evaluate", "load_recipe", "__version__"]
