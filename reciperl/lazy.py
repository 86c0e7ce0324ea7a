"""Module attributes imported on first use (PEP 562 ``__getattr__`` / ``__dir__``).

A package that must import cheaply (``reciperl`` itself, for ``reciperl --help``; ``reciperl.recipe``,
whose config imports the ingredient registries and torch) names its public attributes and the modules
defining them; :func:`lazy_attributes` gives it the two module functions that import each on first use.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable


def lazy_attributes(module: str, lazy: dict[str, str], namespace: dict[str, Any],
                    public: list[str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``module``: ``lazy`` maps a public name to the module defining it;
    the first lookup imports it and stores it in ``namespace`` (the module's ``globals()``), so later
    lookups skip ``__getattr__``."""

    def __getattr__(name: str) -> Any:
        if name not in lazy:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(lazy[name]), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(public))

    return __getattr__, __dir__


__all__ = ["lazy_attributes"]
