"""The combat game's options for learning to engage: sharp near terms, the attacker's time-out cost,
exploration-reward annealing, the builtins ``combat-hover`` / ``combat-defender-balanced``, the
``outcomes`` of ``eval.json``, and the pinned default game (no option changes it)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest
import torch

import reciperl  # noqa: F401  (registers the ids and the env.opponent resolver)
from reciperl.envs.drones.combat import (
    AGENTS,
    OUTCOME_ATTACKER_CRASH,
    OUTCOME_DRAW_TIMEOUT,
    OUTCOMES,
    STATE_LAYOUT,
    TERMS,
    BatchedCombat,
    CombatConfig,
    attacker_controller,
    balanced_defender_controller,
    defender_controller,
    hover_in_place_controller,
    make_combat_attacker,
    make_combat_defender,
)
from reciperl.envs.drones.dynamics import QuadrotorParams
from reciperl.envs.registry import make_vec_env

HOVER = QuadrotorParams().hover_action
DT = QuadrotorParams().policy_dt
S = STATE_LAYOUT



def _cfg(**kw) -> CombatConfig:
    return CombatConfig(randomize_episode_start=False, **kw)


def _hover(n: int) -> torch.Tensor:
    a = torch.zeros(n, 4)
    a[:, 0] = HOVER
    return a


def _placed(cfg: CombatConfig, att: tuple[float, float, float], dfn: tuple[float, float, float]) -> BatchedCombat:
    """One env, the drones level and at rest at the given positions, the target at (0, 0, 1)."""
    env = BatchedCombat(1, config=cfg)
    env.reset(seed=0)
    env.drones = env.dyn.reset_state(2, pos=torch.tensor([att, dfn]))
    return env


def _dense_by_hand(state: torch.Tensor) -> dict[str, dict[str, float]]:
    """Eqs. 9–12's dense terms of both agents (default scales) and the two near distances, from a 35-value state."""
    s = state.double()
    p_a, p_d, T = s[S["p_a"]], s[S["p_d"]], s[S["p_t"]]
    d_t, d_a = float((p_a - T).norm()), float((p_d - p_a).norm())

    def vel(v: torch.Tensor, w: torch.Tensor) -> float:
        return float(-0.05 * v.square().sum() * DT - 0.01 * w.square().sum() * DT)

    return {"attacker": {"distance": 15 * (1 - math.tanh(d_t / 3.0)) * DT, "vel": vel(s[S["v_a"]], s[S["w_a"]]), "d": d_t},
            "defender": {"distance": 15 * (1 - math.tanh(d_a / 2.0)) * DT, "vel": vel(s[S["v_d"]], s[S["w_d"]]), "d": d_a}}


# ---------------------------------------------------------------------------------------- the default game
def test_the_default_game_is_pinned():
    """Today's game (radii, arena, spawns, episode, dynamics, action limits, rewards): no option changes it."""
    assert dataclasses.asdict(CombatConfig()) == {
        "observation": "state", "episode_length_s": 10.0, "arena_xy": 6.0, "z_min": 0.1, "z_max": 3.0,
        "target": (0.0, 0.0, 1.0), "target_xy": 0.0, "attacker_distance": (4.0, 5.0), "defender_distance": (0.5, 1.5),
        "spawn_z": (0.5, 1.5), "random_yaw": True, "target_radius": 0.2, "intercept_radius": 0.12, "swept": True,
        "distance_reward_scale": 15.0, "defender_distance_scale": 2.0, "attacker_distance_scale": 3.0,
        "lin_vel_reward_scale": -0.05, "ang_vel_reward_scale": -0.01, "win_reward": 300.0, "loss_reward": -300.0,
        "crash_reward": -10.0, "crash_counts_as_loss": True,
        # the options: all off
        "attacker_near_weight": 0.0, "attacker_near_scale": 0.8, "defender_near_weight": 0.0, "defender_near_scale": 0.5,
        "attacker_progress_weight": 0.0, "defender_progress_weight": 0.0, "defender_guard_weight": 0.0,
        "defender_guard_scale": 0.3,
        "attacker_timeout_reward": 0.0, "dense_anneal_steps": 0, "dense_anneal_floor": 0.0,
        "randomize_episode_start": True, "compile": False,
    }
    assert dataclasses.asdict(QuadrotorParams()) == {
        "mass": 0.028, "inertia": (1.4e-05, 1.4e-05, 2.17e-05), "gravity": 9.81, "thrust_to_weight": 1.9,
        "moment_scale": 0.01, "dt": 0.01, "decimation": 2, "motor_time_constant": None, "linear_drag": None,
        "angular_drag": None, "integrator": "exact", "arm_length": 0.0397, "rotor_torque_coeff": 0.0251,
        "collision_radius": 0.06,
    }
    env = BatchedCombat(2)
    assert env.max_episode_length == 500 and env.step_dt == 0.02
    for a in AGENTS:
        sp = env.action_space(a)
        assert sp.shape == (4,) and float(sp.low.min()) == -1.0 and float(sp.high.max()) == 1.0
    assert TERMS[:6] == ("distance", "lin_vel", "ang_vel", "win", "loss", "crash")


def test_options_off_give_the_default_rewards_bit_for_bit():
    """Weights 0 / cost 0 / no horizon, whatever the scales and floor: the very same rewards as the default game."""
    base = BatchedCombat(32, config=CombatConfig())
    other = BatchedCombat(32, config=CombatConfig(attacker_near_scale=0.3, defender_near_scale=2.0, dense_anneal_floor=0.5))
    g = torch.Generator().manual_seed(1)
    for env in (base, other):
        env.reset(seed=3)
    for _ in range(60):
        act = {a: _hover(32) + 0.4 * (torch.rand(32, 4, generator=g) * 2 - 1) for a in AGENTS}
        _, r0, *_ = base.step(act)
        _, r1, *_ = other.step(act)
        for a in AGENTS:
            assert torch.equal(r0[a], r1[a])


# ---------------------------------------------------------------------------------------- near terms
def test_near_terms_by_hand():
    # attacker 0.5 m from T, defender 0.3 m beside the attacker (outside both radii): a plain step
    cfg = _cfg(attacker_near_weight=15.0, attacker_near_scale=0.8, defender_near_weight=10.0, defender_near_scale=0.5)
    env = _placed(cfg, (0.5, 0.0, 1.0), (0.5, 0.3, 1.0))
    off = _placed(_cfg(), (0.5, 0.0, 1.0), (0.5, 0.3, 1.0))
    _, r, te, tr, info = env.step({a: _hover(1) for a in AGENTS})
    _, r_off, *_ = off.step({a: _hover(1) for a in AGENTS})
    assert not info and not te[0] and not tr[0]
    h = _dense_by_hand(env.state()[0])
    assert h["attacker"]["d"] == pytest.approx(0.5, abs=1e-3) and h["defender"]["d"] == pytest.approx(0.3, abs=1e-3)
    near_a = 15.0 * (1 - math.tanh(h["attacker"]["d"] / 0.8)) * DT  # ≈ 0.133
    near_d = 10.0 * (1 - math.tanh(h["defender"]["d"] / 0.5)) * DT  # ≈ 0.093
    assert r["attacker"].item() == pytest.approx(h["attacker"]["distance"] + h["attacker"]["vel"] + near_a, abs=1e-5)
    assert r["defender"].item() == pytest.approx(h["defender"]["distance"] + h["defender"]["vel"] + near_d, abs=1e-5)
    # the option adds exactly its term to the default game's reward
    assert (r["attacker"] - r_off["attacker"]).item() == pytest.approx(near_a, abs=1e-6)
    assert (r["defender"] - r_off["defender"]).item() == pytest.approx(near_d, abs=1e-6)


def test_near_terms_are_reported_and_zero_for_a_non_finite_drone():
    cfg = _cfg(attacker_near_weight=15.0)
    env = _placed(cfg, (3.0, 0.0, 0.05), (3.0, 2.0, 1.0))  # the attacker crashes (below the floor) this step
    _, r, te, _, info = env.step({a: _hover(1) for a in AGENTS})
    assert te[0] and info["outcome"][0] == OUTCOME_ATTACKER_CRASH
    m = info["episode_metrics"]
    d_t = float((info["final_state"][0][S["p_a"]] - info["final_state"][0][S["p_t"]]).double().norm())
    assert m["reward_terms/attacker/near"][0].item() == pytest.approx(15 * (1 - math.tanh(d_t / 0.8)) * DT, abs=1e-6)
    assert m["reward_terms/defender/near"][0] == 0  # off for the defender
    total = sum(m[f"reward_terms/attacker/{t}"] for t in TERMS)
    assert total[0].item() == pytest.approx(info["episode_return"]["attacker"][0].item(), abs=1e-4)  # float32 at 310
    nan = _placed(cfg, (0.5, 0.0, 1.0), (0.5, 0.3, 1.0))
    nan.drones.pos[0, 0] = float("nan")
    _, r, _, _, info = nan.step({a: _hover(1) for a in AGENTS})
    assert info["episode_metrics"]["reward_terms/attacker/near"][0] == 0 and torch.isfinite(r["attacker"]).all()


# ---------------------------------------------------------------------------------------- progress terms
def test_progress_terms_by_hand():
    # the attacker 1 m from T flying at it at 2 m/s, the defender at rest 2.06 m away: one plain step
    att, dfn = (1.0, 0.0, 1.0), (-1.0, 0.5, 1.0)
    cfg = _cfg(attacker_progress_weight=20.0, defender_progress_weight=5.0)
    env, off = _placed(cfg, att, dfn), _placed(_cfg(), att, dfn)
    for e in (env, off):
        e.drones.lin_vel[0] = torch.tensor([-2.0, 0.0, 0.0])
    _, r, te, tr, info = env.step({a: _hover(1) for a in AGENTS})
    _, r_off, *_ = off.step({a: _hover(1) for a in AGENTS})
    assert not info and not te[0] and not tr[0]
    h = _dense_by_hand(env.state()[0])
    d_a0 = math.hypot(2.0, 0.5)  # the attacker distance before the step
    prog_a = 20.0 * (1.0 - h["attacker"]["d"])  # ≈ 20 × 0.04 m (2 m/s × 0.02 s)
    prog_d = 5.0 * (d_a0 - h["defender"]["d"])
    assert 0.7 < prog_a < 0.9 and prog_d > 0
    assert (r["attacker"] - r_off["attacker"]).item() == pytest.approx(prog_a, abs=1e-5)
    assert (r["defender"] - r_off["defender"]).item() == pytest.approx(prog_d, abs=1e-5)
    # a hover pays nothing, and a retreat costs what an approach pays
    still = _placed(cfg, att, dfn)
    _, r_still, *_ = still.step({a: _hover(1) for a in AGENTS})
    _, r_still_off, *_ = _placed(_cfg(), att, dfn).step({a: _hover(1) for a in AGENTS})
    assert abs((r_still["attacker"] - r_still_off["attacker"]).item()) < 1e-4
    back = _placed(cfg, att, dfn)
    back.drones.lin_vel[0] = torch.tensor([2.0, 0.0, 0.0])
    _, r_back, *_ = back.step({a: _hover(1) for a in AGENTS})
    hb = _dense_by_hand(back.state()[0])
    assert 20.0 * (1.0 - hb["attacker"]["d"]) == pytest.approx(-prog_a, rel=0.02)
    ep = env.term_sums[TERMS.index("progress")]
    assert ep[0].item() == pytest.approx(prog_a, abs=1e-5) and ep[1].item() == pytest.approx(prog_d, abs=1e-5)


def test_guard_term_by_hand():
    # the attacker at (2, 0, 1) flying at T = (0, 0, 1): a defender on that line, and one 0.4 m beside it
    for dfn, d_g in (((1.0, 0.0, 1.0), 0.0), ((1.0, 0.4, 1.0), 0.4), ((3.0, 0.3, 1.0), math.hypot(1.0, 0.3))):
        cfg = _cfg(defender_guard_weight=15.0, defender_guard_scale=0.3)
        env, off = _placed(cfg, (2.0, 0.0, 1.0), dfn), _placed(_cfg(), (2.0, 0.0, 1.0), dfn)
        _, r, *_ = env.step({a: _hover(1) for a in AGENTS})
        _, r_off, *_ = off.step({a: _hover(1) for a in AGENTS})
        want = 15.0 * (1 - math.tanh(d_g / 0.3)) * DT  # beyond the attacker's end (3, 0.3): the distance to the attacker
        assert (r["defender"] - r_off["defender"]).item() == pytest.approx(want, abs=2e-4), dfn
        assert (r["attacker"] - r_off["attacker"]).item() == 0.0
        assert env.term_sums[TERMS.index("guard"), 1].item() == pytest.approx(want, abs=2e-4)


# ---------------------------------------------------------------------------------------- time-out cost
def _time_out_step(cfg: CombatConfig):
    env = _placed(cfg, (4.0, 0.0, 1.0), (-1.0, 0.0, 1.0))  # far apart, both hovering
    env.steps[:] = env.max_episode_length - 1  # the next step times out
    return env.step({a: _hover(1) for a in AGENTS})


def test_attacker_time_out_cost_is_a_training_reward_only():
    _, r, te, tr, info = _time_out_step(_cfg(attacker_timeout_reward=-300.0))
    _, r0, _, _, info0 = _time_out_step(_cfg())
    assert tr[0] and not te[0]
    assert (r["attacker"] - r0["attacker"]).item() == pytest.approx(-300.0, abs=1e-4)
    assert torch.equal(r["defender"], r0["defender"])  # the defender is not paid for it
    m, m0 = info["episode_metrics"], info0["episode_metrics"]
    assert m["reward_terms/attacker/timeout"][0] == -300 and m["reward_terms/defender/timeout"][0] == 0
    assert m0["reward_terms/attacker/timeout"][0] == 0
    assert info["episode_return"]["attacker"][0].item() == pytest.approx(info0["episode_return"]["attacker"][0].item() - 300, abs=1e-4)
    # the outcome is still a draw: codes and every outcome flag as without the cost
    assert info["outcome"][0] == info0["outcome"][0] == OUTCOME_DRAW_TIMEOUT
    for k in m:
        if k.startswith("outcome/"):
            assert torch.equal(m[k], m0[k]), k
    assert m["outcome/draw"][0] == 1 and m["outcome/attacker_win"][0] == 0 and m["outcome/defender_win"][0] == 0


def test_tournaments_and_elo_score_a_costly_time_out_as_a_draw():
    from reciperl.selfplay.ratings import elo
    from reciperl.selfplay.tournament import play_tournament

    def hov(side: str):
        return lambda obs: hover_in_place_controller(obs, side)

    res = play_tournament([("hover-a", hov("attacker"))], [("hover-d", hov("defender"))], matches=3, num_envs=3,
                          env_options={"attacker_timeout_reward": -300.0, "attacker_near_weight": 15.0})
    assert int(res.draws.sum()) == 3 and int(res.wins_row.sum()) == 0 and int(res.wins_col.sum()) == 0
    assert int(res.outcomes[..., OUTCOMES.index("draw_timeout")].sum()) == 3
    rating = elo(res, permutations=4)
    assert rating["hover-a"] == pytest.approx(rating["hover-d"])


# ---------------------------------------------------------------------------------------- annealing
def test_annealing_scale_is_linear_to_the_floor_and_counts_env_steps():
    env = BatchedCombat(8, config=_cfg(dense_anneal_steps=1000, dense_anneal_floor=0.2))
    assert env.dense_scale() == 1.0
    assert env.dense_scale(500) == pytest.approx(0.6) and env.dense_scale(1000) == pytest.approx(0.2)
    assert env.dense_scale(10**9) == pytest.approx(0.2)
    env.reset(seed=0)
    for _ in range(5):
        env.step({a: _hover(8) for a in AGENTS})
    assert env.env_steps == 40 and env.dense_scale() == pytest.approx(1 - 0.8 * 40 / 1000)
    assert BatchedCombat(8, config=_cfg()).dense_scale(10**9) == 1.0  # off: always 1


def test_annealing_scales_the_dense_terms_never_the_events_by_hand():
    cfg = _cfg(attacker_near_weight=15.0, dense_anneal_steps=1000, dense_anneal_floor=0.2)
    env = _placed(cfg, (0.5, 0.0, 1.0), (0.5, 0.3, 1.0))
    env.env_steps = 500  # scale 1 − 0.8 · 0.5 = 0.6 for this step
    _, r, *_ = env.step({a: _hover(1) for a in AGENTS})
    h = _dense_by_hand(env.state()[0])
    near_a = 15.0 * (1 - math.tanh(h["attacker"]["d"] / 0.8)) * DT
    assert r["attacker"].item() == pytest.approx(0.6 * (h["attacker"]["distance"] + h["attacker"]["vel"] + near_a), abs=1e-5)
    assert r["defender"].item() == pytest.approx(0.6 * (h["defender"]["distance"] + h["defender"]["vel"]), abs=1e-5)
    # past the horizon with floor 0: a crash pays its events in full and nothing dense
    crash = _placed(_cfg(dense_anneal_steps=10, dense_anneal_floor=0.0), (3.0, 0.0, 0.05), (3.0, 2.0, 1.0))
    crash.env_steps = 10
    _, r, te, _, info = crash.step({a: _hover(1) for a in AGENTS})
    assert te[0] and r["attacker"].item() == -310.0 and r["defender"].item() == 300.0
    assert info["episode_metrics"]["reward_terms/attacker/distance"][0] == 0


def test_a_resumed_env_continues_the_annealing_bit_for_bit(tmp_path: Path):
    cfg = CombatConfig(dense_anneal_steps=4000, dense_anneal_floor=0.1, attacker_near_weight=15.0)
    a = BatchedCombat(16, config=cfg)
    a.reset(seed=5)
    g = torch.Generator().manual_seed(0)
    acts = [{k: _hover(16) + 0.3 * (torch.rand(16, 4, generator=g) * 2 - 1) for k in AGENTS} for _ in range(80)]
    for act in acts[:40]:
        a.step(act)
    torch.save(a.state_dict(), tmp_path / "env.pt")
    b = BatchedCombat(16, config=cfg)  # a fresh env starts at scale 1 ...
    assert b.env_steps == 0 and b.dense_scale() == 1.0
    assert b.load_state_dict(torch.load(tmp_path / "env.pt", weights_only=True))
    assert b.env_steps == a.env_steps == 640 and b.dense_scale() == a.dense_scale()  # ... a resumed one continues
    for act in acts[40:]:
        _, ra, *_ = a.step(act)
        _, rb, *_ = b.step(act)
        for k in AGENTS:
            assert torch.equal(ra[k], rb[k])
    assert a.env_steps == b.env_steps == 1280 and a.dense_scale() == b.dense_scale() < 1.0


def test_an_old_env_state_without_the_new_terms_still_loads():
    env = BatchedCombat(4)
    env.reset(seed=0)
    sd = env.state_dict()
    sd["term_sums"] = sd["term_sums"][:6]
    del sd["env_steps"]
    twin = BatchedCombat(4)
    assert twin.load_state_dict(sd) and twin.term_sums.shape == (len(TERMS), 8) and twin.env_steps == 0
    twin.step({a: _hover(4) for a in AGENTS})


# ---------------------------------------------------------------------------------------- bad values
@pytest.mark.parametrize("key,value,match", [
    ("attacker_near_scale", -0.8, "attacker_near_scale must be a distance > 0"),
    ("defender_near_scale", 0.0, "defender_near_scale must be a distance > 0"),
    ("attacker_near_weight", -1.0, "attacker_near_weight must be >= 0"),
    ("defender_progress_weight", float("nan"), "defender_progress_weight must be >= 0"),
    ("defender_guard_weight", -1.0, "defender_guard_weight must be >= 0"),
    ("defender_guard_scale", 0.0, "defender_guard_scale must be a distance > 0"),
    ("attacker_timeout_reward", 300.0, "attacker_timeout_reward is a cost: it must be <= 0"),
    ("dense_anneal_steps", -5, "dense_anneal_steps must be >= 0"),
    ("dense_anneal_floor", 1.5, r"dense_anneal_floor must lie in \[0, 1\]"),
    ("dense_anneal_floor", -0.1, r"dense_anneal_floor must lie in \[0, 1\]"),
])
def test_bad_shaping_values_are_one_clear_line(key, value, match):
    with pytest.raises(ValueError, match=match) as e:
        CombatConfig(**{key: value})
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match=match):  # through the env option (--set env.KEY=...)
        make_vec_env("reciperl/CombatAttacker-v0", 2, options={key: value})


def test_the_options_are_env_options_of_the_combat_ids():
    opts = {"attacker_near_weight": 15, "attacker_near_scale": 0.8, "defender_near_weight": 15, "defender_near_scale": 0.5,
            "attacker_timeout_reward": -300, "dense_anneal_steps": 1000, "dense_anneal_floor": 0.1}
    for eid in ("reciperl/CombatAttacker-v0", "reciperl/CombatDefender-v0"):
        v = make_vec_env(eid, 2, options=opts)
        assert v.env.cfg.attacker_timeout_reward == -300.0 and v.env.cfg.dense_anneal_steps == 1000
    from reciperl.envs.multiagent import make_multiagent_env

    assert make_multiagent_env("reciperl/Combat-v0", 2, options=opts).cfg.defender_near_weight == 15.0


# ---------------------------------------------------------------------------------------- builtins
def test_combat_hover_holds_its_spawn_on_either_side_and_either_observation():
    for obs_mode in ("state", "egocentric"):
        att = make_combat_attacker(16, config=_cfg(observation=obs_mode), opponent="builtin:combat-hover")
        dfn = make_combat_defender(16, config=_cfg(observation=obs_mode), opponent="builtin:combat-hover")
        for view, hovering in ((att, slice(16, 32)), (dfn, slice(0, 16))):
            view.reset(seed=1)
            p0 = view.env.drones.pos[hovering].clone()
            me = slice(0, 16) if hovering.start else slice(16, 32)
            for _ in range(100):
                view.step(_hover(16))  # the learner's side hovers too (no collision in 100 steps)
                assert view.env.drones.pos[me].isfinite().all()
            assert (view.env.drones.pos[hovering] - p0).norm(dim=-1).max() < 1e-3


def test_balanced_defender_is_the_pursuit_at_the_attackers_lateral_limit():
    env = make_combat_attacker(8, config=_cfg(), opponent="builtin:combat-defender-balanced")
    env.reset(seed=0)
    obs = env._opp_obs
    with torch.no_grad():
        got = env.opponent(obs)
    assert torch.equal(got, defender_controller(obs, max_lateral=6.0))
    assert torch.equal(got, balanced_defender_controller(obs))
    assert not torch.equal(got, defender_controller(obs))  # the 10 m/s² script pursues harder


def test_builtin_names_and_one_line_refusals():
    from reciperl.experts import BUILTIN_EXPERTS, builtin_expert

    for n in ("combat-attacker", "combat-defender", "combat-defender-balanced", "combat-hover"):
        assert n in BUILTIN_EXPERTS and builtin_expert(n).name == n
    with pytest.raises(ValueError) as e:
        make_combat_attacker(2, opponent="builtin:nope")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("env.opponent='builtin:nope'")
    for n in ("combat-attacker", "combat-defender", "combat-defender-balanced", "combat-hover"):
        assert f"builtin:{n}" in msg
    with pytest.raises(ValueError, match="builtin:combat-attacker plays the attacker, not the defender") as e:
        make_combat_attacker(2, opponent="builtin:combat-attacker")
    assert "\n" not in str(e.value) and "builtin:combat-defender-balanced" in str(e.value)
    with pytest.raises(ValueError, match="plays the defender, not the attacker"):
        make_combat_defender(2, opponent="builtin:combat-defender-balanced")
    # side-free combat-hover takes the egocentric view (both sides' drones are in the state)
    assert builtin_expert("combat-hover").accepted_dims == (21,)


def test_the_hover_builtin_via_recipe_env_option():
    v = make_vec_env("reciperl/CombatAttacker-v0", 4, options={"opponent": "builtin:combat-hover", "observation": "egocentric"})
    assert v.reset(seed=0).shape == (4, 21)


# ---------------------------------------------------------------------------------------- eval.json outcomes
def test_evaluation_outcomes_are_the_envs_outcome_codes():
    from reciperl.evaluate.evaluation import evaluate_policy

    env = make_combat_attacker(16, config=_cfg(attacker_timeout_reward=-300.0))
    g = torch.Generator().manual_seed(0)
    first: dict[int, int] = {}  # env -> the outcome code of its first episode (the one evaluation counts)
    step = env.step

    def recording(a):
        out = step(a)
        if out[4]:
            for i in out[4]["done"].nonzero().flatten().tolist():
                first.setdefault(i, int(out[4]["outcome"][i]))
        return out

    env.step = recording  # type: ignore[method-assign]

    def mixed(obs: torch.Tensor) -> torch.Tensor:  # per env: hover (intercepted), the script, cut thrust (crash), noise
        a = attacker_controller(obs)
        a[0:4] = _hover(4)
        a[8:12] = torch.tensor([-1.0, 0.0, 0.0, 0.0])
        a[12:16] = _hover(4) + 0.5 * (torch.rand(4, 4, generator=g) * 2 - 1)
        return a

    ev = evaluate_policy(mixed, env, 16, seed=0)
    out = ev["outcomes"]
    assert ev["episodes"] == 16 and len(first) == 16
    assert list(out) == list(OUTCOMES) and sum(out.values()) == pytest.approx(1.0)
    for k, name in enumerate(OUTCOMES):  # OUTCOMES is in code order
        assert out[name] == pytest.approx(sum(c == k for c in first.values()) / 16), name
    assert len(set(first.values())) >= 2  # not a trivial single-outcome check


def test_outcome_fractions_by_hand():
    from reciperl.evaluate.evaluation import outcome_fractions

    # episodes: interception, target, lone attacker crash, lone defender crash, both crash, time-out
    m = {"outcome/interception": [1, 0, 0, 0, 0, 0], "outcome/target_reached": [0, 1, 0, 0, 0, 0],
         "outcome/attacker_crash": [0, 0, 1, 0, 1, 0], "outcome/defender_crash": [0, 0, 0, 1, 1, 0],
         "outcome/draw": [0, 0, 0, 0, 1, 1]}
    assert outcome_fractions({k: [float(x) for x in v] for k, v in m.items()}) == {n: 1 / 6 for n in OUTCOMES}
    assert outcome_fractions({"success": [1.0]}) is None


# ---------------------------------------------------------------------------------------- smoke
def test_ippo_engage_trains_against_the_hover_builtin_and_writes_outcomes(tmp_path: Path):
    from reciperl.cli import main

    rc = main(["train", "ippo-engage", "--env", "reciperl/CombatAttacker-v0", "--set", "env.opponent=builtin:combat-hover",
               "--steps", "512", "--set", "rollout.num_envs=16", "--set", "network.hidden=[16,16]",
               "--set", "update.epochs=1", "--eval-episodes", "4", "--runs-dir", str(tmp_path), "--no-progress"])
    assert rc == 0
    (run,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    ev = json.loads((run / "eval.json").read_text())
    assert set(ev["outcomes"]) == set(OUTCOMES) and sum(ev["outcomes"].values()) == pytest.approx(1.0)
    assert "reward_terms/attacker/near" in ev["metrics"]


def test_engage_presets_depart_from_ippo_only_where_described():
    from reciperl.recipe import diff, preset

    for name, base in (("ippo-engage", "ippo"), ("s-ippo-engage", "s-ippo")):
        r = preset(name)
        assert "ours" in r.description and "thesis" in r.description
        changed = {k for k, _, _ in diff(preset(base), r)}
        assert changed == {"env.observation", "env.attacker_near_weight", "env.attacker_near_scale", "env.defender_near_weight",
                           "env.defender_near_scale", "env.attacker_progress_weight", "env.defender_progress_weight",
                           "env.attacker_timeout_reward", "env.dense_anneal_steps", "env.dense_anneal_floor",
                           "noise.std_init"}, changed
        env = dict(r.env)
        assert env["attacker_near_scale"] == 0.8 and env["attacker_near_weight"] == 15.0
        assert env["attacker_progress_weight"] == 10.0 and r.noise.std_init == 0.5
        assert env["attacker_timeout_reward"] == 0.0 and env["dense_anneal_steps"] == 0  # measured: both hurt from scratch
        assert r.network.actor_obs == r.network.critic_obs == ()  # actor and critic on the body-frame observation
    assert preset("s-ippo-engage").multiagent == preset("s-ippo").multiagent


def test_a_resumed_training_run_continues_the_annealing_bit_for_bit(tmp_path: Path):
    from reciperl.io.rundir import checkpoint_path, create_run_dir
    from reciperl.learn.runner import Trainer
    from reciperl.recipe import load_recipe

    over = ["rollout.num_envs=8", "rollout.steps_per_env=16", "network.hidden=[16,16]", "update.epochs=1",
            "train.total_steps=512", "env.opponent=builtin:combat-hover", "env.dense_anneal_steps=600",
            "env.dense_anneal_floor=0.25"]

    def combat(t: Trainer) -> BatchedCombat:
        env = t.env
        while not isinstance(env, BatchedCombat):
            env = env.env
        return env

    full = Trainer(load_recipe("ippo-engage", over), "reciperl/CombatAttacker-v0", seed=3)
    full.learn()
    run = create_run_dir("anneal", tmp_path)
    cut = Trainer(load_recipe("ippo-engage", over), "reciperl/CombatAttacker-v0", seed=3, run_dir=run)
    cut.learn(stop_after_iterations=2)
    assert combat(cut).env_steps == 256
    resumed = Trainer.from_checkpoint(checkpoint_path(run), run_dir=run)
    assert combat(resumed).env_steps == 256 and combat(resumed).dense_scale() == pytest.approx(1 - 0.75 * 256 / 600)
    resumed.learn()
    assert combat(resumed).env_steps == combat(full).env_steps == 512 and combat(full).dense_scale() == pytest.approx(1 - 0.75 * 512 / 600)
    w = lambda t: torch.cat([v.flatten() for v in t.model.state_dict().values()])  # noqa: E731
    assert torch.equal(w(resumed), w(full))
