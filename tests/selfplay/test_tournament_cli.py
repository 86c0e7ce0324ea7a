"""``reciperl tournament`` and ``reciperl ratings`` (registered by reciperl.cli.tournament.add_parser)."""

from __future__ import annotations

import argparse
import json

import pytest
import torch

from reciperl.cli import tournament as cli
from reciperl.selfplay.population import Population
from reciperl.selfplay.tournament import load_results



def _run(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="reciperl")
    sub = p.add_subparsers(dest="command", required=True)
    cli.add_parser(sub)
    a = p.parse_args(argv)
    return a.func(a)


def _pop(root, side: str, n: int):
    import gymnasium as gym
    import numpy as np

    from reciperl.learn.learner import build_model
    from reciperl.policies import policy_spec
    from reciperl.recipe.overrides import to_dict
    from reciperl.recipe.registry import load_recipe

    recipe = load_recipe("ppo", {"network.hidden": (8,)})
    obs = gym.spaces.Box(-np.inf, np.inf, (35,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    pop = Population(root / side / "population", side, "reciperl/Combat-v0")
    for k in range(n):
        torch.manual_seed(k + 10 * (side == "defender"))
        model = build_model(recipe, obs, act)
        with torch.no_grad():
            model.actor_head.weight.normal_(0, 0.3)
        pop.add_checkpoint({"recipe": to_dict(recipe), "env_id": "reciperl/Combat-v0", "seed": k,
                            "policy": policy_spec(obs, act, None), "learner": {"model": model.state_dict()}}, step=(k + 1) * 500)
    return pop.directory


def test_tournament_writes_results_and_a_summary(tmp_path, capsys):
    run = tmp_path / "ippo"
    _pop(run, "attacker", 3)
    _pop(run, "defender", 2)
    out = tmp_path / "res.json"
    assert _run(["tournament", str(run), str(run), "--matches", "2", "--envs", "5", "--out", str(out), "--scripted",
                 "--every", "2", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "tournament finished" in text and "games/s" in text and "interception" in text and str(out) in text
    res = load_results(out)
    # every 2nd checkpoint counted back from the last, plus the scripted controller; two sources: run-name prefixes
    assert res.row_names == ("ippo/attacker@500", "ippo/attacker@1500", "combat-attacker")
    assert res.col_names == ("ippo/defender@1000", "combat-defender")
    assert res.total_games == 3 * 2 * 2 and (res.game_counts == 2).all()
    assert res.meta["every"] == 2 and res.meta["num_envs"] == 5


def _results(tmp_path):
    """A results file of 4 attackers (3 trained, 1 scripted) and 3 defenders, without playing."""
    import numpy as np

    from reciperl.selfplay.tournament import OUTCOMES, TournamentResults, save_results

    rng = np.random.default_rng(0)
    o = rng.integers(0, 3, (4, 3, len(OUTCOMES)))
    att = [{"name": f"attacker@{s}", "step": s, "label": "ippo", "kind": "checkpoint"} for s in (100, 200, 300)]
    att.append({"name": "combat-attacker", "step": 0, "label": "scripted", "kind": "scripted"})
    dfn = [{"name": f"defender@{s}", "step": s, "label": "ippo", "kind": "checkpoint"} for s in (100, 200, 300)]
    meta = {"env_id": "reciperl/Combat-v0", "env_options": {}, "players_id": "p", "tournament_id": "t", "every": 1,
            "attackers": att, "defenders": dfn}
    return save_results(TournamentResults.from_outcomes([p["name"] for p in att], [p["name"] for p in dfn], o, meta),
                        tmp_path / "res.json")


def test_ratings_print_elo_and_bradley_terry_and_plot(tmp_path, capsys):
    out = _results(tmp_path)
    plots = tmp_path / "plots"
    assert _run(["ratings", str(out), "--elo-permutations", "10", "--bootstrap", "5", "--plots", str(plots),
                 "--out", str(tmp_path / "ratings.json")]) == 0
    text = capsys.readouterr().out
    assert "Elo over 10 match orders" in text and "Bradley-Terry" in text and "combat-attacker" in text
    assert {p.name for p in plots.iterdir()} == {"winrate_defenders.png", "winrate_attackers.png", "outcomes.png",
                                                 "elo_attackers.png", "elo_defenders.png"}
    doc = json.loads((tmp_path / "ratings.json").read_text())
    assert len(doc["players"]) == 7 and all(p["bt_low"] < p["bt_high"] and p["elo_std"] > 0 for p in doc["players"])


def test_ratings_refuse_results_of_another_tournament(tmp_path):
    a = tmp_path / "a.json"
    b = tmp_path / "b.json"
    assert _run(["tournament", "builtin:combat-attacker", "builtin:combat-defender", "--matches", "2", "--out", str(a),
                 "--no-progress"]) == 0
    run = tmp_path / "ippo"
    _pop(run, "defender", 1)
    assert _run(["tournament", "builtin:combat-attacker", str(run), "--matches", "2", "--out", str(b), "--no-progress"]) == 0
    with pytest.raises(ValueError, match=r"b\.json is from another tournament: its defenders are defender@500") as e:
        _run(["ratings", str(a), str(b), "--bootstrap", "0"])
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="from another tournament"):
        _run(["ratings", str(a), "--bootstrap", "0", "--defenders", str(run)])
    with pytest.raises(ValueError, match="--option 'x': write KEY=VALUE"):
        _run(["tournament", "builtin:combat-attacker", "builtin:combat-defender", "--option", "x", "--no-progress"])


def test_an_existing_results_file_is_kept_unless_forced(tmp_path, capsys):
    from reciperl.cli import main

    out = tmp_path / "t.json"
    args = ["tournament", "builtin:combat-attacker", "builtin:combat-defender", "--matches", "1", "--out", str(out),
            "--no-progress"]
    assert main(args) == 0
    before = out.read_bytes()
    capsys.readouterr()
    assert main(args) == 2 and "--force to replace it" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert main(args + ["--force"]) == 0
