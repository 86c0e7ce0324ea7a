"""S-IPPO's frozen pool options: ``multiagent.pool_size`` (the M newest members) and
``multiagent.pool_exclude_latest`` (not the live opponent's own copy), draws checked by hand against a
seeded generator; the defaults draw exactly as before (every member so far)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from reciperl_test_data import combat_policy_state

from reciperl.recipe import RecipeError, apply_overrides, preset
from reciperl.recipe.config import MultiAgentConfig
from reciperl.selfplay.chunks import ChunkSchedule
from reciperl.selfplay.opponents import SelfPlayOpponents, pool_members
from reciperl.selfplay.population import Member, Population

ENV = "reciperl/Combat-v0"
SIDES = ("attacker", "defender")



def _members(k: int) -> list[Member]:
    return [Member(f"attacker@{i}", i) for i in range(k)]


def test_pool_members_by_hand():
    ms = _members(5)
    names = lambda xs: [m.name for m in xs]  # noqa: E731
    assert pool_members(ms) == ms  # the default: every member, in order
    assert names(pool_members(ms, size=2)) == ["attacker@3", "attacker@4"]  # the 2 newest (oldest out)
    assert names(pool_members(ms, size=9)) == names(ms)  # M beyond the population: all of it
    assert names(pool_members(ms, exclude="attacker@4")) == names(ms[:4])  # not the latest
    # both: the latest out first, then the 2 newest of the rest
    assert names(pool_members(ms, size=2, exclude="attacker@4")) == ["attacker@2", "attacker@3"]
    assert pool_members(ms[:1], exclude="attacker@0") == []  # the first chunk end: nothing left to draw


class _Run:
    """What ``ChunkSchedule.end_chunk`` uses of a self-play runner (no training, no yardstick)."""

    def __init__(self, root: Path, ma: MultiAgentConfig) -> None:
        self.run_dir, self.sides, self.global_step, self.env_id = root, SIDES, 0, ENV
        self.recipe = SimpleNamespace(multiagent=ma)
        self.populations = {s: Population(root / s / "population", s, ENV) for s in SIDES}
        self._state = {s: combat_policy_state(3, side=s) for s in SIDES}

    def policy_state(self, side: str) -> dict:
        return self._state[side]

    def side_dir(self, side: str) -> Path:
        return self.run_dir / side

    def yardstick(self, side: str) -> None:
        return None


def _schedule(root: Path, seed: int, num_envs: int = 8, **ma: object) -> tuple[_Run, SelfPlayOpponents, ChunkSchedule]:
    cfg = replace(MultiAgentConfig(), eval_episodes=0, **ma)
    run = _Run(root, cfg)
    opp = SelfPlayOpponents(SIDES, num_envs, cfg, torch.Generator().manual_seed(seed))
    learner = SimpleNamespace(device=torch.device("cpu"), obs_shape=(35,))
    opp.bind({s: learner for s in SIDES}, run.populations)
    return run, opp, ChunkSchedule(run, opp, chunk_iters=1)


def _chunk_ends(run: _Run, sched: ChunkSchedule, k: int) -> list[tuple[str | None, str | None]]:
    out = []
    for _ in range(k):
        run.global_step += 256
        sched.end_chunk({})
        out.append((sched.opponents.pooled_side, sched.opponents.pooled_member))
    return out


def _by_hand(seed: int, k: int, prob: float, size: int = 0, exclude_latest: bool = False) -> list[tuple[str | None, str | None]]:
    """The defender's pooled chunks drawn by hand: one uniform per chunk end, then (when pooled and the pool is not
    empty) one uniform index into the pool of the attacker members so far."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for end in range(k):
        members = [f"attacker@{256 * (i + 1)}" for i in range(end + 1)]  # one member per chunk end
        u = float(torch.rand((), generator=g, dtype=torch.float64))
        if u >= prob:
            out.append((None, None))
            continue
        pool = members[:-1] if exclude_latest else members
        pool = pool[-size:] if size > 0 else pool
        if not pool:
            out.append((None, None))
            continue
        out.append(("defender", pool[int(torch.randint(len(pool), (), generator=g))]))
    return out


def test_default_pool_draws_exactly_as_before(tmp_path: Path):
    run, _, sched = _schedule(tmp_path, seed=11, pool_prob=0.7)
    got = _chunk_ends(run, sched, 8)
    assert got == _by_hand(11, 8, 0.7)
    # the former draw: pop.members[draw_member(generator, len(pop))] over the whole population
    assert any(s is not None for s, _ in got) and any(s is None for s, _ in got)


@pytest.mark.parametrize("size,exclude", [(2, False), (0, True), (3, True)])
def test_pool_size_and_exclude_latest_draws_by_hand(tmp_path: Path, size: int, exclude: bool):
    run, _, sched = _schedule(tmp_path, seed=5, pool_prob=1.0, pool_size=size, pool_exclude_latest=exclude)
    got = _chunk_ends(run, sched, 10)
    assert got == _by_hand(5, 10, 1.0, size, exclude)
    for end, (side, member) in enumerate(got):
        members = run.populations["attacker"].names[:end + 1]
        if exclude and end == 0:
            assert side is None  # the only member is the live attacker's own copy: live against live
            continue
        assert side == "defender"
        if exclude:
            assert member != members[-1]  # never the copy added at this chunk end
        if size:
            allowed = (members[:-1] if exclude else members)[-size:]
            assert member in allowed
    assert len({m for _, m in got if m}) >= 2  # really drawn, not one fixed member


def test_mixing_stacks_only_the_pool(tmp_path: Path):
    run, opp, sched = _schedule(tmp_path, seed=2, num_envs=8, pool_envs_fraction=0.25, pool_size=2, pool_exclude_latest=True)
    _chunk_ends(run, sched, 4)  # attacker members @256 … @1024
    assert opp._stacked_names["attacker"] == ["attacker@512", "attacker@768"]  # not @1024 (latest), not @256 (oldest)
    assert len(opp._stacked["attacker"]) == 2
    opp.begin_rollout()
    assert set(opp.mixed_counts["attacker"]) <= {"attacker@512", "attacker@768"}
    assert sum(opp.mixed_counts["attacker"].values()) == 2  # round(0.25 · 8) envs
    _, opp1, sched1 = _schedule(tmp_path / "first", seed=2, pool_envs_fraction=0.25, pool_exclude_latest=True)
    _chunk_ends(sched1.runner, sched1, 1)
    assert opp1._stacked["attacker"] is None  # an empty pool: the live opponent, as before the first member


def test_pool_keys_are_recipe_keys_with_ranges():
    r = apply_overrides(preset("s-ippo"), ["multiagent.pool_size=3", "multiagent.pool_exclude_latest=true"])
    assert r.multiagent.pool_size == 3 and r.multiagent.pool_exclude_latest is True
    assert preset("s-ippo").multiagent.pool_size == 0 and preset("s-ippo").multiagent.pool_exclude_latest is False
    with pytest.raises(RecipeError, match="multiagent.pool_size") as e:
        apply_overrides(preset("s-ippo"), ["multiagent.pool_size=-1"])
    assert "\n" not in str(e.value)


# ---------------------------------------------------------------------- per-episode members, pfsp
def _ended(opp: SelfPlayOpponents, done: list[bool], win: list[float], draw: list[float], n: int = 8) -> None:
    """One env step's ends in the mixing block (rows 0..k-1 of the ``n`` envs; the rest never end)."""
    k = len(done)
    pad = [False] * (n - k)
    opp.episodes_ended(torch.tensor(done + pad), {"outcome/defender_win": torch.tensor(win + [0.0] * (n - k)),
                                                  "outcome/draw": torch.tensor(draw + [0.0] * (n - k))})


def test_mixing_keeps_each_envs_member_for_its_episode(tmp_path: Path):
    run, opp, sched = _schedule(tmp_path, seed=4, num_envs=8, pool_envs_fraction=0.5)
    _chunk_ends(run, sched, 3)  # attacker@256, @512, @768 in the pool; the defender's block: rows 0-3
    first = opp._assigned["attacker"].clone()
    for _ in range(5):
        _ended(opp, [False] * 4, [0.0] * 4, [0.0] * 4)
        opp.begin_rollout()
    assert torch.equal(opp._assigned["attacker"], first)  # no episode ended: the same members, rollout after rollout
    g = torch.Generator().set_state(opp.generator.get_state())
    _ended(opp, [True, False, True, False], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0])
    fresh = torch.randint(3, (4,), generator=g)  # uniform: a draw for every row, kept where the episode ended
    want = torch.where(torch.tensor([True, False, True, False]), fresh, first)
    assert torch.equal(opp._assigned["attacker"], want)
    opp.flush_scores()
    names = opp._stacked_names["attacker"]
    won, drew = names[int(first[0])], names[int(first[2])]
    book = opp.chunk_scores["attacker"]
    if won == drew:
        assert book == {won: [2.0, 1.5]}
    else:
        assert book == {won: [1.0, 1.0], drew: [1.0, 0.5]}  # [games, the defender's score: win 1, draw 1/2]
    # a chunk end keeps every member still in the pool, logs the chunk's scores and halves the run's
    kept = opp._assigned["attacker"].clone()
    _chunk_ends(run, sched, 1)
    assert sched.chunks[-1]["mixed_scores"] == {"attacker": book}
    assert opp.mixed_scores["attacker"] == {m: [v[0] / 2, v[1] / 2] for m, v in book.items()}
    assert torch.equal(opp._assigned["attacker"], kept) and len(opp._stacked_names["attacker"]) == 4


def test_pfsp_weights_and_draws_by_hand(tmp_path: Path):
    run, opp, sched = _schedule(tmp_path, seed=9, num_envs=8, pool_envs_fraction=0.5, pool_weighting="pfsp",
                                pool_pfsp_power=2.0)
    _chunk_ends(run, sched, 3)
    names = opp._stacked_names["attacker"]
    opp.mixed_scores["attacker"] = {names[0]: [8.0, 8.0], names[1]: [8.0, 0.0]}  # always won / always lost; names[2]: none
    opp.begin_rollout()
    p = torch.tensor([9 / 10, 1 / 10, 1 / 2], dtype=torch.float64)  # (score + 1) / (games + 2)
    assert torch.allclose(opp._weights["attacker"], (1 - p) ** 2)
    g = torch.Generator().set_state(opp.generator.get_state())
    _ended(opp, [True] * 4, [0.0] * 4, [0.0] * 4)
    assert torch.equal(opp._assigned["attacker"], torch.multinomial((1 - p) ** 2, 4, replacement=True, generator=g))
    # the member beaten every time is drawn least: over many draws its share is 0.01 / (0.01 + 0.81 + 0.25)
    draws = torch.cat([opp._draw("attacker", 4) for _ in range(2000)])
    share = torch.bincount(draws, minlength=3).double() / draws.numel()
    assert torch.allclose(share, (1 - p) ** 2 / ((1 - p) ** 2).sum(), atol=0.02)


def test_pfsp_needs_mixing_and_a_score():
    with pytest.raises(ValueError, match="pool_weighting=pfsp weights the per-env mixing draws"):
        SelfPlayOpponents(SIDES, 8, replace(MultiAgentConfig(), pool_weighting="pfsp"), torch.Generator())
    r = preset("ippo")
    with pytest.raises(RecipeError, match="pool_weighting"):
        apply_overrides(r, ["multiagent.pool_weighting=elo"])
    with pytest.raises(RecipeError, match="pool_pfsp_power"):
        apply_overrides(r, ["multiagent.pool_pfsp_power=-1"])


def test_mixing_without_a_win_flag_is_one_clear_error(tmp_path: Path):
    run, opp, sched = _schedule(tmp_path, seed=1, num_envs=8, pool_envs_fraction=0.5)
    _chunk_ends(run, sched, 1)
    with pytest.raises(ValueError, match="reports no outcome/defender_win"):
        opp.episodes_ended(torch.ones(8, dtype=torch.bool), {})


# ---------------------------------------------------------------------- anchors
ANCHOR = "builtin:combat-attacker"


def test_anchors_play_before_the_first_member_and_stay_in_the_pool(tmp_path: Path):
    from reciperl.envs.drones.combat import attacker_controller

    run, opp, sched = _schedule(tmp_path, seed=5, num_envs=8, pool_envs_fraction=0.5, pool_exclude_latest=True,
                                pool_anchors=(f"attacker={ANCHOR}",))
    assert opp._stacked_names["attacker"] == [ANCHOR]  # from the first step, before any chunk end
    assert torch.equal(opp._assigned["attacker"], torch.zeros(4, dtype=torch.long))
    _chunk_ends(run, sched, 1)  # the pool is empty (the only member is the latest, excluded): the anchor alone
    assert opp._stacked_names["attacker"] == [ANCHOR] and opp._num_frozen["attacker"] == 0
    obs = torch.randn(4, 35)
    assert torch.equal(opp.act("attacker", obs), attacker_controller(obs))  # the script, not the live policy
    _chunk_ends(run, sched, 2)
    assert opp._stacked_names["attacker"] == ["attacker@256", "attacker@512", ANCHOR]  # after the frozen members
    g = torch.Generator().set_state(opp.generator.get_state())
    _ended(opp, [True] * 4, [0.0] * 4, [1.0] * 4)
    assert torch.equal(opp._assigned["attacker"], torch.randint(3, (4,), generator=g))  # uniform over members + anchor
    # the rows whose member is the anchor get the script's action; the others a frozen member's
    opp._assigned["attacker"] = torch.tensor([2, 0, 2, 1])
    opp._stacked["attacker"].assign(opp._assigned["attacker"])
    out = opp.act("attacker", obs)
    assert torch.equal(out[[0, 2]], attacker_controller(obs[[0, 2]]))
    frozen = opp.frozen_policy("attacker", "attacker@256")
    assert torch.allclose(out[1], frozen(obs[1:2])[0], atol=1e-6)
    # scored like a member, under its builtin name
    opp.flush_scores()
    opp.chunk_scores["attacker"] = {}
    opp._assigned["attacker"] = torch.tensor([2, 2, 2, 2])
    _ended(opp, [True, True, False, False], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0])
    opp.flush_scores()
    assert opp.chunk_scores["attacker"] == {ANCHOR: [2.0, 1.5]}  # [games, the defender's score: a win and a draw]


def test_anchor_prob_draws_by_hand(tmp_path: Path):
    run, opp, sched = _schedule(tmp_path, seed=6, num_envs=8, pool_envs_fraction=0.5, pool_weighting="pfsp",
                                pool_anchors=(f"attacker={ANCHOR}",), pool_anchor_prob=0.25)
    _chunk_ends(run, sched, 3)
    names = opp._stacked_names["attacker"]
    assert names[-1] == ANCHOR and opp._num_frozen["attacker"] == 3
    opp.mixed_scores["attacker"] = {names[0]: [8.0, 8.0], ANCHOR: [8.0, 0.0]}
    opp.begin_rollout()
    w = opp._weights["attacker"]
    g = torch.Generator().set_state(opp.generator.get_state())
    got = opp._draw("attacker", 6)
    idx = torch.multinomial(w[:3], 6, replacement=True, generator=g)  # pfsp over the frozen members only
    anchor = torch.rand(6, generator=g) < 0.25  # then the anchor with probability q
    want = torch.where(anchor, 3 + torch.randint(1, (6,), generator=g), idx)
    assert torch.equal(got, want)
    draws = torch.cat([opp._draw("attacker", 8) for _ in range(1000)])
    assert abs(float((draws == 3).double().mean()) - 0.25) < 0.02  # q, whatever the anchor's pfsp weight
    # the defender's pool has no anchor: q does not apply to it (a symmetric run with one side anchored)
    run2, opp2, sched2 = _schedule(tmp_path / "both", seed=6, num_envs=8, pool_envs_fraction=0.25, pool_sides="both",
                                   pool_anchors=(f"attacker={ANCHOR}",), pool_anchor_prob=0.5)
    _chunk_ends(run2, sched2, 2)
    assert opp2._stacked_names["defender"] == ["defender@256", "defender@512"]
    assert int(opp2._draw("defender", 64).max()) <= 1


def test_anchors_resume_with_their_envs(tmp_path: Path):
    run, opp, sched = _schedule(tmp_path, seed=7, num_envs=8, pool_envs_fraction=0.5,
                                pool_anchors=(f"attacker={ANCHOR}",), pool_anchor_prob=0.5)
    _chunk_ends(run, sched, 2)
    _ended(opp, [True] * 4, [0.0] * 4, [0.0] * 4)
    sd = opp.state_dict()
    assert set(sd["mixed_members"]["attacker"]) <= {"attacker@256", "attacker@512", ANCHOR}
    cfg = replace(MultiAgentConfig(), eval_episodes=0, pool_envs_fraction=0.5, pool_anchors=(f"attacker={ANCHOR}",),
                  pool_anchor_prob=0.5)
    again = SelfPlayOpponents(SIDES, 8, cfg, torch.Generator())
    again.bind(opp.learners, run.populations)
    again.load_state_dict(sd)
    again.rebuild()
    assert torch.equal(again._assigned["attacker"], opp._assigned["attacker"])
    assert torch.equal(again.generator.get_state(), opp.generator.get_state())


@pytest.mark.parametrize("ma, match", [
    (dict(pool_anchors=(f"attacker={ANCHOR}",)), "pool_envs_fraction > 0"),
    (dict(pool_envs_fraction=0.5, pool_anchors=(ANCHOR,)), "is not side=builtin:NAME"),
    (dict(pool_envs_fraction=0.5, pool_anchors=(f"pilot={ANCHOR}",)), "the sides of this game are attacker, defender"),
    (dict(pool_envs_fraction=0.5, pool_anchors=("defender=builtin:combat-defender",)), "set multiagent.pool_sides=attacker or both"),
    (dict(pool_envs_fraction=0.5, pool_anchors=("attacker=runs/x",)), "an anchor is a built-in controller"),
    (dict(pool_envs_fraction=0.5, pool_anchors=("attacker=builtin:combat-defender",)), "plays the defender, not the attacker"),
    (dict(pool_envs_fraction=0.5, pool_anchors=("attacker=builtin:nope",)), "unknown combat controller"),
    (dict(pool_envs_fraction=0.5, pool_anchors=(f"attacker={ANCHOR}",) * 2), "twice"),
    (dict(pool_envs_fraction=0.5, pool_anchor_prob=0.3), "names none"),
])
def test_bad_anchors_are_one_line_errors(ma: dict, match: str):
    with pytest.raises(ValueError, match=match) as e:
        SelfPlayOpponents(SIDES, 8, replace(MultiAgentConfig(), **ma), torch.Generator())
    assert "\n" not in str(e.value)


def test_anchor_keys_are_recipe_keys_with_ranges():
    r = apply_overrides(preset("ippo"), [f"multiagent.pool_anchors=attacker={ANCHOR}", "multiagent.pool_anchor_prob=0.5"])
    assert r.multiagent.pool_anchors == (f"attacker={ANCHOR}",) and r.multiagent.pool_anchor_prob == 0.5
    with pytest.raises(RecipeError, match="pool_anchor_prob"):
        apply_overrides(preset("ippo"), ["multiagent.pool_anchor_prob=1.5"])


def test_sync_free_draws_keep_the_distribution_and_resume(tmp_path: Path):
    # the GPU's per-step draws (on the device, pfsp by inverse CDF) against the weights and q they stand for
    run, opp, sched = _schedule(tmp_path, seed=6, num_envs=8, pool_envs_fraction=0.5, pool_weighting="pfsp",
                                pool_anchors=(f"attacker={ANCHOR}",), pool_anchor_prob=0.25)
    _chunk_ends(run, sched, 3)
    names = opp._stacked_names["attacker"]
    opp.mixed_scores["attacker"] = {names[0]: [8.0, 8.0], names[1]: [8.0, 2.0]}
    opp.use_sync_free()
    assert opp.sync_free and opp._stacked["attacker"].sync_free  # the stacks were rebuilt sync-free
    opp.begin_rollout()
    w = opp._weights["attacker"][:3]
    draws = torch.cat([opp._draw("attacker", 64, on_device=True) for _ in range(800)])
    freq = torch.bincount(draws, minlength=4).double() / draws.numel()
    assert abs(float(freq[3]) - 0.25) < 0.01  # the anchor's share q
    torch.testing.assert_close(freq[:3] / freq[:3].sum(), w / w.sum(), atol=0.01, rtol=0)
    assert float(w[0]) < float(w[2]) < float(w[1])  # (drawn most: the member the defender scores least against)
    # scored and redrawn where an episode ended, without asking whether one did
    before = opp._assigned["attacker"].clone()
    _ended(opp, [False] * 4, [0.0] * 4, [0.0] * 4)
    assert torch.equal(opp._assigned["attacker"], before)
    opp.episodes_ended(torch.zeros(8, dtype=torch.bool), {})  # a gated env's step without an episode end
    assert torch.equal(opp._assigned["attacker"], before)
    # the device generator is saved with the pool generator: a resume draws the same numbers
    sd = opp.state_dict()
    cfg = replace(MultiAgentConfig(), eval_episodes=0, pool_envs_fraction=0.5, pool_weighting="pfsp",
                  pool_anchors=(f"attacker={ANCHOR}",), pool_anchor_prob=0.25)
    again = SelfPlayOpponents(SIDES, 8, cfg, torch.Generator())
    again.bind(opp.learners, run.populations)
    again.use_sync_free()
    again.load_state_dict(sd)
    again.rebuild()
    again.begin_rollout()
    opp.begin_rollout()
    assert torch.equal(again._draw("attacker", 32, on_device=True), opp._draw("attacker", 32, on_device=True))
