"""Recipes: dotted overrides, YAML round trips, presets, and clear errors for bad input."""

import pytest

from reciperl.recipe import Recipe, RecipeError, apply_overrides, diff, load_recipe, preset, preset_names, to_yaml
from reciperl.recipe.config import leaves
from reciperl.recipe.overrides import from_dict, load_yaml, parse_overrides, save_yaml

REQUIRED = ["reinforce", "a2c", "iwpg", "esc", "npg", "trpo", "ppo", "ppo-kl", "infoplane-ppo", "sb3-ppo",
            "cleanrl-ppo", "cleanrl-ppo-continuous", "rsl-rl-ppo", "sipga-iwpg", "sipga-esc", "sipga-npg",
            "sipga-trpo", "sipga-ppo"]


def test_every_required_preset_exists_and_validates():
    names = preset_names()
    for n in REQUIRED:
        assert n in names
        r = preset(n)
        assert r.name == n and r.description


def test_every_field_has_a_doc():
    for key, (_, f) in leaves(Recipe()).items():
        assert f.metadata.get("doc"), key


def test_dotted_overrides_coerce_types():
    r = apply_overrides(preset("ppo"), ["advantage.lam=0.9", "update.epochs=3", "code_level.obs_norm=false",
                                        "network.hidden=32,16", "lr.schedule=constant"])
    assert r.advantage.lam == 0.9 and r.update.epochs == 3 and r.code_level.obs_norm is False
    assert r.network.hidden == (32, 16) and r.lr.schedule == "constant"
    assert preset("ppo").advantage.lam == 0.95  # presets are not mutated


def test_recipe_is_frozen():
    with pytest.raises(Exception):
        preset("ppo").advantage.lam = 0.1  # type: ignore[misc]


def test_unknown_key_names_the_nearest():
    with pytest.raises(RecipeError, match=r"unknown recipe key 'advantage.lamda'.*advantage.lam"):
        apply_overrides(preset("ppo"), ["advantage.lamda=0.9"])
    with pytest.raises(RecipeError, match=r"advantage.lam"):
        apply_overrides(preset("ppo"), ["lam=0.9"])


@pytest.mark.parametrize(
    "item, match",
    [
        ("advantage.kind=gea", r"choose one of mc, td, gae, vtrace"),
        ("update.epochs=abc", r"wrong type; expected int"),
        ("code_level.obs_norm=maybe", r"wrong type; expected bool"),
        ("advantage.lam=1.5", r"advantage.lam must be in \[0, 1\]"),
        ("rollout.num_envs=0", r"num_envs must be >= 1"),
        ("update.minibatches=100000", r"exceeds the batch size"),
        ("lr.lr=-1", r"lr.lr must be > 0"),
        ("noval", r"key=value"),
    ],
)
def test_bad_values_are_clear_errors(item, match):
    with pytest.raises(RecipeError, match=match):
        apply_overrides(preset("ppo"), [item])


def test_impossible_combinations():
    with pytest.raises(RecipeError, match="value.optimizer=separate"):
        apply_overrides(preset("ppo"), ["trust_region.kind=trpo", "objective.kind=iwpg"])
    with pytest.raises(RecipeError, match="update.epochs=1"):
        apply_overrides(preset("reinforce"), ["update.epochs=4"])
    with pytest.raises(RecipeError, match="objective.kind=iwpg"):
        apply_overrides(preset("trpo"), ["objective.kind=clip"])


def test_yaml_round_trip(tmp_path):
    r = apply_overrides(preset("trpo"), ["trust_region.delta=0.05", "network.hidden=16,16"])
    save_yaml(r, tmp_path / "r.yaml")
    assert load_yaml(tmp_path / "r.yaml") == r
    assert from_dict({}) == Recipe()


def test_yaml_file_with_extends(tmp_path):
    p = tmp_path / "mine.yaml"
    p.write_text("extends: ppo\nadvantage: {lam: 0.8}\n")
    r = load_recipe(str(p), ["update.epochs=2"])
    assert r.advantage.lam == 0.8 and r.update.epochs == 2 and r.objective.kind == "clip"


def test_bad_yaml_files(tmp_path):
    with pytest.raises(RecipeError, match="does not exist"):
        load_recipe(str(tmp_path / "missing.yaml"))
    (tmp_path / "bad.yaml").write_text("a: [1, 2\n")
    with pytest.raises(RecipeError, match="not valid YAML"):
        load_recipe(str(tmp_path / "bad.yaml"))
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(RecipeError, match="mapping"):
        load_recipe(str(tmp_path / "list.yaml"))
    # YAML tags that would construct Python objects are refused by safe_load
    (tmp_path / "evil.yaml").write_text("!!python/object/apply:os.system ['echo hi']\n")
    with pytest.raises(RecipeError, match="not valid YAML"):
        load_recipe(str(tmp_path / "evil.yaml"))


def test_unknown_preset_suggests():
    with pytest.raises(RecipeError, match="Did you mean: ppo"):
        load_recipe("ppx")


def test_diff_lists_changed_keys():
    d = dict((k, (a, b)) for k, a, b in diff(preset("npg"), preset("trpo")))
    assert d["trust_region.kind"] == ("natural", "trpo")
    assert "name" not in d


def test_parse_overrides_yaml_scalars():
    assert parse_overrides(["a.b=1e-3", "c.d=true", "e.f=x"]) == {"a.b": 1e-3, "c.d": True, "e.f": "x"}


def test_to_yaml_is_safe_loadable():
    import yaml

    assert isinstance(yaml.safe_load(to_yaml(preset("ppo"))), dict)


def test_parity_presets_encode_their_anchor():
    c = preset("cleanrl-ppo")
    assert c.advantage.truncation == "terminal" and c.value.loss == "clipped" and c.rollout.num_envs == 4
    s = preset("sb3-ppo")
    assert s.advantage.truncation == "final_obs" and s.update.minibatch_size == 64 and s.value.loss == "mse"
    rl = preset("rsl-rl-ppo")
    assert rl.lr.schedule == "kl_adaptive" and rl.advantage.truncation == "current_value" and rl.update.shuffle == "once"
    sp = preset("sipga-ppo")
    assert sp.noise.std_mode == "fixed" and sp.noise.std_init == 0.5 and sp.value.optimizer == "separate"
    ip = preset("infoplane-ppo")
    assert ip.network.hidden == (32, 32) and ip.rollout.steps_per_env == 2048 and ip.update.minibatch_size == 64


@pytest.mark.parametrize("value, shown", [("[ppo]", "list ['ppo']"), ("3", "int 3"), ("{a: 1}", "dict {'a': 1}"),
                                          ("true", "bool True"), ('""', "an empty string")])
def test_extends_must_be_a_name_or_a_path(tmp_path, value, shown):
    p = tmp_path / "mine.yaml"
    p.write_text(f"extends: {value}\nadvantage: {{lam: 0.8}}\n")
    with pytest.raises(RecipeError) as e:
        load_recipe(str(p))
    msg = str(e.value)
    assert f"recipe file {p}: 'extends' must be one preset name or the path of a recipe YAML file" in msg
    assert msg.endswith(f"not {shown}")


def test_extends_a_file_relative_to_the_extending_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "base.yaml").write_text("extends: trpo\ntrust_region: {delta: 0.02}\n")
    (tmp_path / "sub" / "mine.yaml").write_text("extends: base.yaml\nadvantage: {lam: 0.8}\n")
    r = load_recipe(str(tmp_path / "sub" / "mine.yaml"))
    assert r.trust_region.kind == "trpo" and r.trust_region.delta == 0.02 and r.advantage.lam == 0.8


def test_extends_cycle_between_files(tmp_path):
    (tmp_path / "a.yaml").write_text("extends: b.yaml\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\n")
    with pytest.raises(RecipeError, match=r"a.yaml extends itself through .*a.yaml -> .*b.yaml -> .*a.yaml"):
        load_recipe(str(tmp_path / "a.yaml"))


@pytest.mark.parametrize("text", [
    "extends: ppo\nadvantage: &x {lam: *x}\n",  # a mapping that contains itself
    "extends: ppo\nnetwork: {hidden: &h [64, *h]}\n",  # a list that contains itself
    "extends: &e [*e]\n",
    "&top {extends: ppo, again: *top}\n",  # the whole document
])
def test_recursive_yaml_anchor_is_a_clear_error_naming_the_file(tmp_path, text):
    p = tmp_path / "rec.yaml"
    p.write_text(text)
    with pytest.raises(RecipeError, match=rf"recipe file {p} has a recursive YAML anchor"):
        load_recipe(str(p))


def test_yaml_alias_bomb_and_deep_nesting_are_clear_errors(tmp_path):
    lines = ["a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for prev, name in zip("abcde", "bcdef"):
        lines.append(f"{name}: &{name} [{', '.join(['*' + prev] * 10)}]")
    (tmp_path / "bomb.yaml").write_text("\n".join(lines) + "\n")  # 10^6 values from 6 lines
    with pytest.raises(RecipeError, match=r"bomb.yaml expands to more than 100,000 values"):
        load_recipe(str(tmp_path / "bomb.yaml"))
    (tmp_path / "deep.yaml").write_text("a: " + "[" * 600 + "]" * 600 + "\n")
    with pytest.raises(RecipeError, match=r"deep.yaml nests its values too deeply"):
        load_recipe(str(tmp_path / "deep.yaml"))


def test_shared_non_recursive_anchors_still_work(tmp_path):
    p = tmp_path / "anchors.yaml"
    p.write_text("extends: ppo\nnetwork: {hidden: &h [32, 32], cnn_filters: [8, 8], cnn_kernels: [3, 3], "
                 "cnn_strides: [1, 1]}\nvalue: &v {coef: 0.25}\n")
    r = load_recipe(str(p))
    assert r.network.hidden == (32, 32) and r.value.coef == 0.25


def test_cli_bad_extends_is_one_error_line(tmp_path, capsys):
    from reciperl.cli import main

    p = tmp_path / "mine.yaml"
    p.write_text("extends: [ppo, trpo]\n")
    assert main(["recipe", "show", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: recipe file {p}: 'extends' must be") and "\n" not in err


def test_a_saved_recipe_lacking_newer_keys_gets_their_old_values():
    from reciperl.recipe import to_dict
    from reciperl.recipe.overrides import from_saved_dict

    d = to_dict(Recipe())
    assert from_saved_dict(d) == Recipe()  # a recipe that has the keys keeps its values
    del d["network"]["cnn_periodic_padding"], d["code_level"]["obs_norm_std_floor"]
    old = from_saved_dict(d)
    assert old.network.cnn_periodic_padding == "zeros" and Recipe().network.cnn_periodic_padding == "circular"
    assert old.code_level.obs_norm_std_floor == 0.0
