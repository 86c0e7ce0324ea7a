"""Tournaments: every pair plays exactly its matches, results files round-trip, bad input is one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from reciperl_test_data import combat_policy_state

from reciperl.selfplay.population import Population, PopulationError
from reciperl.selfplay.ratings import MatchResults, elo
from reciperl.selfplay.tournament import (
    OUTCOMES,
    TournamentResults,
    check_players,
    combine_results,
    load_results,
    pair_members,
    play_tournament,
    resolve_players,
    save_results,
    subsample,
)

ENV = "reciperl/Combat-v0"



def _state(seed: int, obs_dim: int = 35, env_id: str = ENV, side: str | None = None) -> dict:
    return combat_policy_state(seed, obs_dim, env_id, side)


def _population(root: Path, side: str, n: int, seed: int = 0, **kw) -> Path:
    d = root / side / "population"
    pop = Population(d, side, ENV)
    for k in range(n):
        pop.add_checkpoint(_state(seed + 100 * (side == "defender") + k, **kw), step=(k + 1) * 1000)
    return d


def test_pair_mapping_is_a_bijection_that_cycles_both_sides():
    for na, nd in ((3, 2), (4, 7), (1, 5), (5, 1)):
        a, d = pair_members(torch.arange(na * nd), na, nd)
        assert len(set(zip(a.tolist(), d.tolist()))) == na * nd
        first = min(na, nd)
        assert len(set(a[:first].tolist())) == first and len(set(d[:first].tolist())) == first


def test_every_pair_plays_exactly_its_matches(tmp_path):
    att = _population(tmp_path / "run", "attacker", 3)
    dfn = _population(tmp_path / "run", "defender", 2)
    res = play_tournament(str(att), str(dfn), matches=4, num_envs=5, seed=1)  # 5 does not divide 24 games
    assert isinstance(res, MatchResults) and res.shape == (3, 2)
    assert (res.game_counts == 4).all() and res.total_games == 24
    assert (res.outcomes.sum(-1) == 4).all()
    assert res.row_names == ("attacker@1000", "attacker@2000", "attacker@3000")
    m = res.meta
    assert m["games"] == 24 and m["num_envs"] == 5 and m["matches"] == 4 and m["seed"] == 1
    assert m["game_steps"] <= m["env_steps"] and m["game_steps"] >= 24
    assert [p["step"] for p in m["defenders"]] == [1000, 2000]
    # same inputs, same games
    again = play_tournament(str(att), str(dfn), matches=4, num_envs=5, seed=1)
    assert np.array_equal(again.outcomes, res.outcomes) and again.tournament_id == res.tournament_id


@pytest.mark.parametrize("every_step", [False, True])
def test_the_sync_free_game_loop_counts_the_same_games(tmp_path, monkeypatch, every_step):
    # the GPU's loop (masked, full-width bookkeeping) against the indexed one, on the same env: the
    # same games in the same envs, so the same outcomes and game steps; the env resets only when some
    # game ended (the CPU's) or at every step (the GPU's) in both loops alike
    from reciperl.envs.drones.combat import BatchedCombat

    init = BatchedCombat.__init__

    def init_with_mode(self, *a, **k) -> None:
        init(self, *a, **k)
        self.reset_every_step = every_step

    monkeypatch.setattr(BatchedCombat, "__init__", init_with_mode)
    att = _population(tmp_path / "run", "attacker", 3)
    dfn = _population(tmp_path / "run", "defender", 2)
    args = dict(matches=7, num_envs=5, seed=2)  # 42 games over 5 envs, several SYNC_EVERY windows
    indexed = play_tournament(str(att), str(dfn), sync_free=False, **args)
    free = play_tournament(str(att), str(dfn), sync_free=True, **args)
    assert np.array_equal(free.outcomes, indexed.outcomes) and (free.game_counts == 7).all()
    assert free.meta["game_steps"] == indexed.meta["game_steps"]
    assert free.meta["env_steps"] >= indexed.meta["env_steps"]  # idle envs step on to the window's end


def test_scripted_defender_intercepts_scripted_and_beats_random_attackers(tmp_path):
    res = play_tournament("builtin:combat-attacker", "builtin:combat-defender", matches=6, num_envs=6)
    assert res.outcome_totals() == {**{k: 0 for k in OUTCOMES}, "interception": 6}
    assert res.outcome_rates()["defender_win"] == 1.0
    assert 70 <= res.meta["game_steps"] / 6 <= 80  # whole evaluation episodes of ~74 steps
    att = _population(tmp_path / "ippo", "attacker", 2)
    res = play_tournament([str(att), "builtin:combat-attacker"], "combat-defender", matches=3, num_envs=9)
    assert res.row_names == ("ippo/attacker@1000", "ippo/attacker@2000", "combat-attacker")
    assert [p["label"] for p in res.side_players("attacker")] == ["ippo", "ippo", "scripted"]
    assert (res.wins_col == 3).all() and res.wins_row.sum() == 0  # the scripted defender wins every game


def test_results_round_trip_and_combine(tmp_path):
    att = _population(tmp_path / "run", "attacker", 2)
    dfn = _population(tmp_path / "run", "defender", 2)
    r0 = play_tournament(str(att), str(dfn), matches=2, num_envs=3, seed=0)
    path = save_results(r0, tmp_path / "r0.json")
    back = load_results(path)
    assert isinstance(back, TournamentResults) and back == r0 and np.array_equal(back.outcomes, r0.outcomes)
    assert back.meta == json.loads(json.dumps(r0.meta))
    doc = json.loads(path.read_text())
    assert set(doc["outcomes"]) == set(OUTCOMES) and doc["env_id"] == ENV and doc["tournament_id"] == r0.tournament_id
    assert doc["attackers"][0]["source"].endswith("population") and doc["reciperl_version"]
    np.testing.assert_allclose(elo(back, permutations=3).rating, elo(r0, permutations=3).rating)
    r1 = play_tournament(str(att), str(dfn), matches=2, num_envs=3, seed=1)
    both = combine_results([r0, r1])
    assert both.total_games == 16 and np.array_equal(both.outcomes, r0.outcomes + r1.outcomes)
    assert both.players_id == r0.players_id and both.tournament_id not in (r0.tournament_id, r1.tournament_id)
    with pytest.raises(ValueError, match="same tournament run"):
        combine_results([r0, back], names=["a.json", "b.json"])
    other = play_tournament(str(att), "builtin:combat-defender", matches=1, num_envs=2)
    with pytest.raises(ValueError, match=r"^b\.json is from another tournament: its defenders are combat-defender") as e:
        combine_results([r0, other], names=["a.json", "b.json"])
    assert "\n" not in str(e.value)
    check_players(back, str(att), str(dfn))
    with pytest.raises(ValueError, match="from another tournament"):
        check_players(back, defenders="builtin:combat-defender", where="r0.json")


def test_subsample_keeps_the_last_and_the_scripted(tmp_path):
    d = _population(tmp_path, "defender", 5)
    pop = Population.load(d)
    pop.add_builtin("combat-defender")
    kept = subsample(pop.members, 2)
    assert [m.name for m in kept] == ["defender@1000", "defender@3000", "defender@5000", "combat-defender"]
    assert [p.name for p in resolve_players(str(d), "defender", every=3)] == ["defender@2000", "defender@5000", "combat-defender"]


def test_player_objects_of_one_run_stay_one_source(tmp_path):
    """Members given one by one as Player objects keep their run's label (one source, prefixed once)."""
    from reciperl.selfplay.tournament import Player

    a, b = _population(tmp_path / "a", "defender", 2), _population(tmp_path / "b", "defender", 2, seed=7)
    given = [Player(m.name, "defender", m.step, m.name, run, str(d), checkpoint=str(Population.load(d).checkpoint_of(m)))
             for run, d in (("run-a", a), ("run-b", b)) for m in Population.load(d).members]
    got = resolve_players(given + ["builtin:combat-defender"], "defender")
    assert [p.label for p in got] == ["run-a", "run-a", "run-b", "run-b", "scripted"]
    assert [p.name for p in got] == ["run-a/defender@1000", "run-a/defender@2000", "run-b/defender@1000",
                                     "run-b/defender@2000", "combat-defender"]
    # one run's members alone: a single source, names unchanged
    alone = resolve_players([Player(p.member, "defender", p.step, p.member, "run-a", p.source, checkpoint=p.checkpoint)
                             for p in got[:2]], "defender")
    assert [(p.name, p.label) for p in alone] == [("defender@1000", "run-a"), ("defender@2000", "run-a")]


def test_bad_input_is_one_clear_line(tmp_path):
    def line(exc):
        assert "\n" not in str(exc.value)
        return str(exc.value)

    with pytest.raises(PopulationError, match="no members") as e:
        resolve_players(Population(tmp_path / "empty", "attacker", ENV), "attacker")
    line(e)
    Population(tmp_path / "empty2", "attacker", ENV).save()
    with pytest.raises(PopulationError, match="no members"):
        play_tournament(str(tmp_path / "empty2"), "builtin:combat-defender")
    dfn = _population(tmp_path, "defender", 1)
    with pytest.raises(PopulationError, match="holds defender policies, not attacker ones") as e:
        play_tournament(str(dfn), "builtin:combat-defender")
    line(e)
    with pytest.raises(PopulationError, match="scripted defender, not a attacker|scripted defender"):
        resolve_players("builtin:combat-defender", "attacker")
    with pytest.raises(PopulationError, match="not a controller of the combat game"):
        resolve_players("builtin:lqr", "attacker")
    from reciperl.io.checkpoint import save_checkpoint

    cp = save_checkpoint(_state(0, env_id="CartPole-v1"), tmp_path / "cp.pt")
    with pytest.raises(PopulationError, match="trained on CartPole-v1, not reciperl/Combat-v0") as e:
        play_tournament(str(cp), "builtin:combat-defender")
    line(e)
    side = save_checkpoint(_state(0, side="defender"), tmp_path / "side.pt")
    with pytest.raises(PopulationError, match="is a defender checkpoint, not a attacker one|defender checkpoint"):
        play_tournament(str(side), "builtin:combat-defender")
    view = save_checkpoint(_state(0, env_id="reciperl/CombatDefender-v0"), tmp_path / "view.pt")
    with pytest.raises(PopulationError, match="trained as the defender"):
        play_tournament(str(view), "builtin:combat-defender")
    odd = _population(tmp_path / "odd", "attacker", 1, obs_dim=17)
    with pytest.raises(PopulationError, match=r"attacker@1000 takes 17-value observations") as e:
        play_tournament(str(odd), "builtin:combat-defender")
    line(e)
    with pytest.raises(PopulationError, match="no such population"):
        play_tournament(str(tmp_path / "missing"), "builtin:combat-defender")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"row_names": ["a"]}))
    with pytest.raises(ValueError, match="is not a tournament results file") as e:
        load_results(bad)
    line(e)


def test_egocentric_env_adapts_state_policies(tmp_path):
    att = _population(tmp_path, "attacker", 2)  # trained on the 35-value state
    ego = play_tournament(str(att), "builtin:combat-defender", matches=2, num_envs=3,
                          env_options={"observation": "egocentric"})
    state = play_tournament(str(att), "builtin:combat-defender", matches=2, num_envs=3)
    assert ego.meta["observation"] == "egocentric" and ego.players_id != state.players_id
    assert ego.total_games == state.total_games == 4
    np.testing.assert_array_equal(ego.wins_col, state.wins_col)  # the same defender wins either way


def test_every_combat_builtin_plays_in_a_tournament_on_its_side():
    res = play_tournament(["builtin:combat-attacker", "builtin:combat-hover"],
                          ["builtin:combat-defender-balanced", "builtin:combat-hover"], matches=2, num_envs=8)
    assert res.outcomes.shape[:2] == (2, 2) and int(res.outcomes.sum()) == 8  # every pair played its 2 games
    totals = res.outcome_totals()
    assert totals["target_reached"] >= 2  # the straight-line attacker reaches the target of a hovering defender
    with pytest.raises(PopulationError, match="scripted defender, not an attacker; the attacker's built-in controllers: "
                                              "builtin:combat-attacker, builtin:combat-hover"):
        resolve_players("builtin:combat-defender-balanced", "attacker")
