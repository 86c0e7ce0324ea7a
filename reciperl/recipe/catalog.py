"""The preset catalogue: names and one-line descriptions read from the shipped YAML files.

Only the standard library and PyYAML: ``reciperl recipe list`` prints the catalogue without building
a :class:`~reciperl.recipe.config.Recipe` (whose field choices come from the ingredient registries,
which import torch). :func:`reciperl.recipe.registry.preset` builds the full recipe.
"""

from __future__ import annotations

from pathlib import Path

import yaml

#: the folder of the shipped presets, one ``NAME.yaml`` each
PRESET_DIR = Path(__file__).parent / "presets"


def preset_names() -> list[str]:
    """The shipped presets' names, sorted."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def preset_description(name: str) -> str:
    """The ``description:`` of preset ``name``, inherited along its ``extends:`` chain of presets ("" if none).

    The same text as ``preset(name).description``: a preset without a description of its own keeps
    its parent's, as :func:`~reciperl.recipe.overrides.from_dict` does for every key.
    """
    seen: set[str] = set()
    while name not in seen:
        seen.add(name)
        data = yaml.safe_load((PRESET_DIR / f"{name}.yaml").read_text()) or {}
        if "description" in data:
            return str(data["description"])
        parent = data.get("extends")
        if not isinstance(parent, str) or parent.endswith((".yaml", ".yml")) or "/" in parent:
            break
        name = parent.strip()
    return ""


__all__ = ["PRESET_DIR", "preset_names", "preset_description"]
