"""reciperl: on-policy policy-gradient RL where every algorithm is a recipe of named ingredients.

``import reciperl`` is cheap: it registers the native envs' Gymnasium ids and the ``env.opponent``
resolver, and imports ``train``, ``evaluate``, ``load``, ... (and torch) on first use (PEP 562
``__getattr__``), so that ``reciperl --help`` and ``reciperl recipe list`` start without torch.
"""

from __future__ import annotations

import sys
import types
from typing import Any

from reciperl.lazy import lazy_attributes

__version__ = "0.1.0"

#: public name -> the module defining it, imported when the name is first used
_LAZY = {
    "train": "reciperl.api",
    "evaluate": "reciperl.api",
    "load_recipe": "reciperl.api",
    "Callback": "reciperl.learn.callbacks",
    "Policy": "reciperl.policies",
    "load": "reciperl.policies",
}

__all__ = ["train", "evaluate", "load", "load_recipe", "Callback", "Policy", "__version__"]


def _register() -> None:
    """What ``import reciperl`` promises: ``gymnasium.make("reciperl/...")`` and ``env.opponent=RUN`` work."""
    from reciperl.envs.gym_ids import register_gym_ids
    from reciperl.envs.options import register_option_resolver

    register_gym_ids()

    def opponent(spec: str, **context: Any) -> Any:  # the real resolver replaces this one when its module loads
        from reciperl.selfplay.opponent_spec import resolve_opponent

        return resolve_opponent(spec, **context)

    register_option_resolver("opponent", opponent)


_register()


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals(), __all__)


class _Root(types.ModuleType):
    """The package module: importing the subpackage ``reciperl.evaluate`` binds it as the package's
    attribute ``evaluate``, which would hide the function ``reciperl.evaluate`` (imported on first use
    above). The function keeps the name, as it did when this module imported it eagerly; the
    subpackage stays importable by its full name (``from reciperl.evaluate.evaluation import ...``)."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "evaluate" and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Root
