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
