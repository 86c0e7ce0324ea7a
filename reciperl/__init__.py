"""reciperl: on-policy policy-gradient RL where every algorithm is a recipe of named ingredients."""

from __future__ import annotations

__version__ = "0.1.0"

from reciperl.api import evaluate, load_recipe, train  # noqa: E402
from reciperl.envs import native as _native  # noqa: E402,F401  (registers the native envs)
from reciperl.learn.callbacks import Callback  # noqa: E402
from reciperl.policies import Policy, load  # noqa: E402
from reciperl.selfplay import opponent_spec as _opponent_spec  # noqa: E402,F401  (registers the env.opponent resolver)

__all__ = ["train", "evaluate", "load", "load_recipe", "Callback", "Policy", "__version__"]
