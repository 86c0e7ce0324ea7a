"""The torch-free preset catalogue agrees with the full presets."""

from __future__ import annotations

from reciperl.recipe.catalog import preset_description, preset_names
from reciperl.recipe.registry import preset


def test_every_description_is_the_built_presets_description():
    names = preset_names()
    assert len(names) > 10
    for n in names:
        assert preset_description(n) == preset(n).description, n


def test_a_preset_without_its_own_description_inherits_its_parents(tmp_path, monkeypatch):
    import reciperl.recipe.catalog as catalog

    (tmp_path / "base.yaml").write_text("description: the base\nlr: {lr: 0.001}\n")
    (tmp_path / "child.yaml").write_text("extends: base\nlr: {lr: 0.01}\n")
    (tmp_path / "loop.yaml").write_text("extends: loop\n")
    monkeypatch.setattr(catalog, "PRESET_DIR", tmp_path)
    assert preset_description("child") == "the base"
    assert preset_description("loop") == ""  # a cycle ends the walk (preset() reports it as an error)
