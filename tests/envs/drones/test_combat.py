"""Task B (1-vs-1 combat): layouts, swept events, outcomes and rewards, resets, determinism, controllers."""

import math

import numpy as np
import pytest
import torch

from reciperl.envs.drones.combat import (
    AGENTS,
    OBS_LAYOUT,
    ONGOING,
    OUTCOME_ATTACKER_CRASH,
    OUTCOME_BOTH_CRASH,
    OUTCOME_DEFENDER_CRASH,
    OUTCOME_DRAW_TIMEOUT,
    OUTCOME_INTERCEPTION,
    OUTCOME_TARGET_REACHED,
    STATE_LAYOUT,
    TERMS,
    BatchedCombat,
    CombatConfig,
    attacker_controller,
    defender_controller,
    segment_min_distance,
)
from reciperl.envs.drones.dynamics import QuadrotorParams
from reciperl.envs.drones.quaternion import quat_from_yaw, quat_rotate_inverse

FIXED = CombatConfig(randomize_episode_start=False)  # the default observation: the global state (thesis)
EGO = CombatConfig(randomize_episode_start=False, observation="egocentric")
HOVER = QuadrotorParams().hover_action
DT = QuadrotorParams().policy_dt


def _hover(n):
    a = torch.zeros(n, 4)
    a[:, 0] = HOVER
    return a


def _acts(n):
    return {"attacker": _hover(n), "defender": _hover(n)}


def _place(env, att, dfn, yaw_a=0.0, yaw_d=0.0, vel_a=(0.0, 0.0, 0.0), vel_d=(0.0, 0.0, 0.0), target=None):
    """Put every env's attacker at ``att`` and defender at ``dfn`` (level, given yaw and velocity)."""
    n = env.num_envs
    pos = torch.tensor([att] * n + [dfn] * n, dtype=torch.float32)
    yaw = torch.tensor([yaw_a] * n + [yaw_d] * n, dtype=torch.float32)
    vel = torch.tensor([vel_a] * n + [vel_d] * n, dtype=torch.float32)
    env.drones = env.dyn.reset_state(2 * n, pos=pos, quat=quat_from_yaw(yaw), lin_vel=vel)
    if target is not None:
        env.target = torch.tensor(target, dtype=torch.float32).expand(n, 3).clone()


def _run_outcomes(att, dfn, n=64, seed=0):
    """Play ``n`` whole episodes (evaluation mode); returns each env's first outcome code."""
    env = BatchedCombat(n, config=FIXED)
    obs = env.reset(seed=seed)
    out = torch.full((n,), -2)
    for _ in range(env.max_episode_length):
        obs, _, _, _, info = env.step({"attacker": att(obs["attacker"]), "defender": dfn(obs["defender"])})
        if info:
            new = info["done"] & (out == -2)
            out[new] = info["outcome"][new]
        if (out != -2).all():
            break
    return out


# ---------------------------------------------------------------------------------------- layouts
@pytest.mark.parametrize("mode, dim, layout", [("state", 35, STATE_LAYOUT), ("egocentric", 21, OBS_LAYOUT)])
def test_spaces_shapes_and_layouts(mode, dim, layout):
    env = BatchedCombat(16, config=CombatConfig(randomize_episode_start=False, observation=mode))
    obs = env.reset(seed=0)
    assert env.possible_agents == env.agents == AGENTS == ("attacker", "defender")
    assert env.obs_dim == dim and env.obs_layout == layout and env.observation == mode
    for a in AGENTS:
        assert obs[a].shape == (16, dim) and obs[a].dtype == torch.float32
        assert env.observation_space(a) is env.observation_spaces[a] and env.observation_space(a).shape == (dim,)
        assert env.action_space(a) is env.action_spaces[a] and env.action_space(a).shape == (4,)
        assert env.action_space(a).low.min() == -1 and env.action_space(a).high.max() == 1
    assert env.state().shape == (16, 35) and env.state_space.shape == (35,)
    # the layouts tile 0..21 and 0..35 in the documented order
    assert [s.start for s in OBS_LAYOUT.values()] == list(range(0, 21, 3))
    assert list(STATE_LAYOUT) == ["p_d", "q_d", "p_a", "q_a", "p_t", "v_d", "w_d", "v_a", "w_a", "g_d", "g_a"]
    stops = [s.stop for s in STATE_LAYOUT.values()]
    assert stops == [3, 7, 10, 14, 17, 20, 23, 26, 29, 32, 35]
    with pytest.raises(ValueError, match="attacker, defender"):
        env.observation_space("pilot")
    with pytest.raises(ValueError, match="attacker, defender"):
        env.step({"attacker": _hover(16)})


def test_observation_and_state_entries_against_hand_built_states():
    env = BatchedCombat(1, config=FIXED)
    env.reset(seed=0)
    # attacker at (1, 0, 1) facing +y (yaw 90°), moving +x; defender at (2, 0, 1.5) facing +x, moving +y
    _place(env, (1.0, 0.0, 1.0), (2.0, 0.0, 1.5), yaw_a=math.pi / 2, vel_a=(1.0, 0.0, 0.0), vel_d=(0.0, 2.0, 0.0),
           target=(0.0, 1.0, 1.0))
    env.drones.ang_vel[1] = torch.tensor([0.1, 0.2, 0.3])
    obs, *_ = env._observe(env.drones, env.target)
    env._obs_buf = obs
    o = env._split(obs)
    a, d = o["attacker"][0], o["defender"][0]
    L = OBS_LAYOUT
    # attacker, yaw 90°: world +x is body −y, world +y is body +x
    assert torch.allclose(a[L["lin_vel_b"]], torch.tensor([0.0, -1.0, 0.0]), atol=1e-6)
    assert torch.allclose(a[L["projected_gravity"]], torch.tensor([0.0, 0.0, -1.0]), atol=1e-6)
    assert torch.allclose(a[L["pos_w"]], torch.tensor([1.0, 0.0, 1.0]))
    assert torch.allclose(a[L["opponent_pos_b"]], torch.tensor([0.0, -1.0, 0.5]), atol=1e-6)  # world (1, 0, .5)
    assert torch.allclose(a[L["opponent_vel_b"]], torch.tensor([2.0, 1.0, 0.0]), atol=1e-6)  # world (−1, 2, 0)
    assert torch.allclose(a[L["target_b"]], torch.tensor([1.0, 1.0, 0.0]), atol=1e-6)  # world (−1, 1, 0)
    # defender, yaw 0: body = world
    assert torch.allclose(d[L["lin_vel_b"]], torch.tensor([0.0, 2.0, 0.0]), atol=1e-6)
    assert torch.allclose(d[L["ang_vel_b"]], torch.tensor([0.1, 0.2, 0.3]))
    assert torch.allclose(d[L["opponent_pos_b"]], torch.tensor([-1.0, 0.0, -0.5]), atol=1e-6)
    assert torch.allclose(d[L["opponent_vel_b"]], torch.tensor([1.0, -2.0, 0.0]), atol=1e-6)
    assert torch.allclose(d[L["target_b"]], torch.tensor([-2.0, 1.0, -0.5]), atol=1e-6)
    # global state, the thesis's eq. 5 order
    s = env.state()[0]
    S = STATE_LAYOUT
    assert torch.allclose(s[S["p_d"]], torch.tensor([2.0, 0.0, 1.5])) and torch.allclose(s[S["p_a"]], torch.tensor([1.0, 0.0, 1.0]))
    assert torch.allclose(s[S["q_d"]], torch.tensor([1.0, 0.0, 0.0, 0.0]))
    assert torch.allclose(s[S["q_a"]], quat_from_yaw(torch.tensor(math.pi / 2)))
    assert torch.allclose(s[S["p_t"]], torch.tensor([0.0, 1.0, 1.0]))
    assert torch.allclose(s[S["v_d"]], torch.tensor([0.0, 2.0, 0.0]), atol=1e-6)
    assert torch.allclose(s[S["w_d"]], torch.tensor([0.1, 0.2, 0.3]))
    assert torch.allclose(s[S["v_a"]], torch.tensor([0.0, -1.0, 0.0]), atol=1e-6)
    assert torch.allclose(s[S["w_a"]], torch.zeros(3))
    assert torch.allclose(s[S["g_d"]], torch.tensor([0.0, 0.0, -1.0])) and torch.allclose(s[S["g_a"]], torch.tensor([0.0, 0.0, -1.0]), atol=1e-6)


def test_observation_matches_the_dynamics_helpers_on_random_attitudes():
    env = BatchedCombat(32, config=FIXED)
    env.reset(seed=3)
    g = torch.Generator().manual_seed(0)
    for _ in range(8):
        env.step({a: torch.rand(32, 4, generator=g) * 2 - 1 for a in AGENTS})
    s, n = env.drones, 32
    o = env._observe(s, env.target)[0]
    opp = torch.cat((s.pos[n:], s.pos[:n])) - s.pos
    opp_v = torch.cat((s.lin_vel[n:], s.lin_vel[:n])) - s.lin_vel
    assert torch.allclose(o[:, 0:3], s.lin_vel_body(), atol=1e-5)
    assert torch.allclose(o[:, 6:9], s.projected_gravity(), atol=1e-6)
    assert torch.allclose(o[:, 12:15], quat_rotate_inverse(s.quat, opp), atol=1e-5)
    assert torch.allclose(o[:, 15:18], quat_rotate_inverse(s.quat, opp_v), atol=1e-5)
    assert torch.allclose(o[:, 18:21], quat_rotate_inverse(s.quat, env.target.repeat(2, 1) - s.pos), atol=1e-5)


def test_spawn_ranges_and_target_randomisation():
    env = BatchedCombat(512, config=FIXED)
    obs = env.reset(seed=0)
    n, s = 512, env.drones
    T = torch.tensor([0.0, 0.0, 1.0])
    assert torch.equal(env.target, T.expand(n, 3))
    ra = (s.pos[:n, :2] - T[:2]).norm(dim=-1)
    rd = (s.pos[n:, :2] - T[:2]).norm(dim=-1)
    assert ra.min() >= 4 - 1e-5 and ra.max() <= 5 + 1e-5 and rd.min() >= 0.5 - 1e-5 and rd.max() <= 1.5 + 1e-5
    assert (s.pos[:, 2] >= 0.5).all() and (s.pos[:, 2] <= 1.5).all()
    assert torch.equal(s.lin_vel, torch.zeros(2 * n, 3)) and torch.equal(s.ang_vel, torch.zeros(2 * n, 3))
    assert torch.allclose(env.egocentric("attacker")[:, 6:9], torch.tensor([0.0, 0.0, -1.0]).expand(n, 3), atol=1e-6)  # level
    bearing = torch.atan2(s.pos[:n, 1], s.pos[:n, 0])
    assert bearing.min() < -3.0 and bearing.max() > 3.0 and s.quat[:, 3].abs().std() > 0.2  # uniform bearing, random yaw
    moved = BatchedCombat(256, config=CombatConfig(randomize_episode_start=False, target_xy=1.0))
    moved.reset(seed=0)
    t = moved.target
    assert t[:, :2].abs().max() <= 1.0 and t[:, :2].abs().max() > 0.9 and (t[:, 2] == 1.0).all()
    assert (moved.drones.pos[:, :2].abs() <= 6.0).all()
    with pytest.raises(ValueError, match="arena"):
        CombatConfig(target_xy=1.5)


# ---------------------------------------------------------------------------------------- events
def test_segment_min_distance_matches_dense_sampling():
    g = torch.Generator().manual_seed(0)
    r0 = torch.randn(500, 3, generator=g)
    r1 = r0 + torch.randn(500, 3, generator=g) * torch.rand(500, 1, generator=g) * 3
    r1[:20] = r0[:20]  # no relative motion: the start distance
    s = torch.linspace(0, 1, 20001)[:, None, None]
    dense = (r0 + s * (r1 - r0)).norm(dim=-1).min(0).values
    got = segment_min_distance(r0, r1)
    assert (got <= dense + 1e-6).all() and torch.allclose(got, dense, atol=1e-4)
    assert torch.allclose(got[:20], r0[:20].norm(dim=-1))
    # vectors along another dim give the same numbers
    assert torch.allclose(segment_min_distance(r0.t(), r1.t(), dim=0), got)


def test_head_on_pass_at_10_mps_is_caught_by_the_swept_check_only():
    far = (-5.0, 5.0, 1.0)  # the target out of the way
    for swept, expect in ((True, True), (False, False)):
        env = BatchedCombat(1, config=CombatConfig(randomize_episode_start=False, swept=swept))
        env.reset(seed=0)
        _place(env, (-0.1, 0.0, 1.0), (0.1, 0.0, 1.0), vel_a=(10.0, 0.0, 0.0), vel_d=(-10.0, 0.0, 0.0), target=far)
        p0 = env.drones.pos.clone()
        _, r, te, tr, info = env.step(_acts(1))
        p1 = env.drones.pos if not te[0] else info["final_state"][0]
        if not swept:
            # they crossed between the two sampled instants, 0.2 m apart at both
            assert (p0[0] - p0[1]).norm() > 0.12 and (env.drones.pos[0] - env.drones.pos[1]).norm() > 0.12
            assert env.drones.pos[0, 0] > env.drones.pos[1, 0]
        assert bool(te[0]) is expect and not tr[0]
        if expect:
            assert info["outcome"][0] == OUTCOME_INTERCEPTION
            assert info["episode_metrics"]["outcome/interception"][0] == 1
            assert info["episode_metrics"]["outcome/defender_win"][0] == 1
            assert p1[7] > p1[0]  # final state: the attacker (p_a) has passed the defender (p_d) in x
    # a lateral miss of 0.1 m still intercepts, 0.15 m does not
    for dy, expect in ((0.1, True), (0.15, False)):
        env = BatchedCombat(1, config=FIXED)
        env.reset(seed=0)
        _place(env, (-0.1, 0.0, 1.0), (0.1, dy, 1.0), vel_a=(10.0, 0.0, 0.0), vel_d=(-10.0, 0.0, 0.0), target=far)
        _, _, te, _, _ = env.step(_acts(1))
        assert bool(te[0]) is expect


def test_attacker_reaching_the_target_wins():
    env = BatchedCombat(2, config=FIXED)
    env.reset(seed=0)
    # the attacker flies through T within one step (swept), the defender hovers far away
    _place(env, (-0.1, 0.05, 1.0), (3.0, 3.0, 1.0), vel_a=(10.0, 0.0, 0.0))
    _, r, te, tr, info = env.step(_acts(2))
    assert te.all() and not tr.any()
    assert (info["outcome"] == OUTCOME_TARGET_REACHED).all()
    m = info["episode_metrics"]
    assert (m["outcome/attacker_win"] == 1).all() and (m["outcome/defender_win"] == 0).all()
    assert (m["outcome/target_reached"] == 1).all() and (m["outcome/draw"] == 0).all()
    assert (m["reward_terms/attacker/win"] == 300).all() and (m["reward_terms/defender/loss"] == -300).all()
    assert (m["reward_terms/attacker/loss"] == 0).all() and (m["reward_terms/defender/win"] == 0).all()
    assert (r["attacker"] > 299).all() and (r["defender"] < -299).all()


def test_interception_beats_target_reached_in_the_same_step():
    env = BatchedCombat(1, config=FIXED)
    env.reset(seed=0)
    _place(env, (0.0, 0.05, 1.0), (0.0, -0.05, 1.0))  # attacker 5 cm from T, defender 10 cm from it
    _, r, te, _, info = env.step(_acts(1))
    assert te[0] and info["outcome"][0] == OUTCOME_INTERCEPTION
    m = info["episode_metrics"]
    assert m["outcome/interception"][0] == 1 and m["outcome/target_reached"][0] == 0
    assert m["reward_terms/defender/win"][0] == 300 and m["reward_terms/attacker/loss"][0] == -300
    assert m["reward_terms/attacker/win"][0] == 0 and m["reward_terms/defender/loss"][0] == 0


@pytest.mark.parametrize("counts_as_loss", [True, False])
def test_crashes_are_a_win_for_the_other_and_a_loss_for_a_lone_crasher(counts_as_loss):
    env = BatchedCombat(5, config=CombatConfig(randomize_episode_start=False, crash_counts_as_loss=counts_as_loss))
    env.reset(seed=0)
    _place(env, (3.0, 0.0, 1.0), (-3.0, 0.0, 1.0))
    s = env.drones
    n = 5
    s.pos[0, 2] = 0.05  # env 0: attacker below the floor
    s.pos[n + 1, 0] = 6.2  # env 1: defender outside the arena
    s.pos[2, 2], s.pos[n + 2, 2] = 3.2, 0.05  # env 2: both crash (too high, too low)
    s.lin_vel[3, 0] = float("nan")  # env 3: attacker non-finite
    obs, r, te, tr, info = env.step(_acts(n))
    assert te[:4].all() and not te[4] and not tr.any()
    assert info["outcome"].tolist() == [OUTCOME_ATTACKER_CRASH, OUTCOME_DEFENDER_CRASH, OUTCOME_BOTH_CRASH,
                                        OUTCOME_ATTACKER_CRASH, ONGOING]
    m = info["episode_metrics"]
    assert m["reward_terms/attacker/crash"][:4].tolist() == [-10, 0, -10, -10]
    assert m["reward_terms/defender/crash"][:4].tolist() == [0, -10, -10, 0]
    assert m["reward_terms/defender/win"][:4].tolist() == [300, 0, 0, 300]
    assert m["reward_terms/attacker/win"][:4].tolist() == [0, 300, 0, 0]
    # default: a lone crash is also a loss (−300 − 10); a both-crash draw is no loss for either.
    # crash_counts_as_loss=False: the crasher gets only its −10
    k = -300 if counts_as_loss else 0
    assert m["reward_terms/attacker/loss"][:4].tolist() == [k, 0, 0, k]
    assert m["reward_terms/defender/loss"][:4].tolist() == [0, k, 0, 0]
    assert m["outcome/draw"][:4].tolist() == [0, 0, 1, 0]
    assert m["outcome/attacker_crash"][:4].tolist() == [1, 0, 1, 1] and m["outcome/defender_crash"][:4].tolist() == [0, 1, 1, 0]
    assert m["outcome/defender_win"][:4].tolist() == [1, 0, 0, 1] and m["outcome/attacker_win"][:4].tolist() == [0, 1, 0, 0]
    # the NaN drone's dense terms (and its opponent's, which depend on its position) are zeroed
    assert r["attacker"][3] == -10 + k and torch.isfinite(r["defender"]).all() and r["defender"][3] > 299
    assert all(torch.isfinite(o).all() for o in obs.values()) and torch.isfinite(env.drones.as_tensor()).all()


def test_time_out_is_a_truncated_draw_after_500_steps():
    env = BatchedCombat(2, config=FIXED)
    env.reset(seed=0)
    _place(env, (3.0, 0.0, 1.0), (-3.0, 0.0, 1.0))
    assert env.max_episode_length == 500
    for t in range(500):
        _, _, te, tr, info = env.step(_acts(2))
        assert not te.any()
        if tr.any():
            break
    assert t == 499 and tr.all()
    assert (info["outcome"] == OUTCOME_DRAW_TIMEOUT).all() and (info["episode_length"] == 500).all()
    m = info["episode_metrics"]
    assert (m["outcome/draw"] == 1).all() and (m["outcome/attacker_win"] == 0).all() and (m["outcome/defender_win"] == 0).all()


def test_random_episode_start_only_in_training():
    env = BatchedCombat(1024)
    env.reset(seed=1)
    assert env.steps.min() >= 0 and env.steps.max() < 500 and len(env.steps.unique()) > 300
    env.evaluation = True
    env.reset(seed=1)
    assert (env.steps == 0).all()


# ---------------------------------------------------------------------------------------- resets and rewards
@pytest.mark.parametrize("cfg", [FIXED, EGO], ids=["state", "egocentric"])
def test_one_done_per_env_and_same_step_reset_of_only_the_done_envs(cfg):
    env = BatchedCombat(4, config=cfg)
    env.reset(seed=0)
    for _ in range(3):
        env.step(_acts(4))
    env.drones.pos[2, 2] = 0.05  # attacker of env 2 crashes
    twin = BatchedCombat(4, config=cfg)
    twin.load_state_dict(env.state_dict())
    twin.drones.pos[2, 2] = 1.0  # the same batch without the crash
    before_target = env.target.clone()
    obs, r, te, tr, info = env.step(_acts(4))
    o2, r2, te2, _, _ = twin.step(_acts(4))
    assert te.tolist() == [False, False, True, False] and not tr.any() and not te2.any()
    assert set(info) >= {"final_obs", "final_state", "done", "episode_return", "episode_length", "episode_metrics", "outcome"}
    assert info["done"].tolist() == [False, False, True, False]
    assert info["episode_length"][2] == 4 and info["episode_return"]["attacker"].dtype == torch.float64
    keep = [0, 1, 3]
    for a in AGENTS:
        assert obs[a].shape == (4, env.obs_dim) and info["final_obs"][a].shape == (4, env.obs_dim)
        assert torch.equal(obs[a][keep], o2[a][keep]) and torch.equal(info["final_obs"][a][keep], obs[a][keep])
        assert torch.equal(r[a][keep], r2[a][keep])
        assert not torch.equal(info["final_obs"][a][2], obs[a][2])  # env 2 already shows its next episode
    n = 4
    assert torch.equal(env.drones.pos[[0, 1, 3, 4, 5, 7]], twin.drones.pos[[0, 1, 3, 4, 5, 7]])
    assert env.steps.tolist() == [4, 4, 0, 4] and env.ep_len.tolist() == [4, 4, 0, 4]
    assert (env.ep_ret[[2, n + 2]] == 0).all() and (env.term_sums[:, [2, n + 2]] == 0).all()
    assert (env.drones.pos[[2, n + 2], 2] >= 0.5).all() and torch.equal(env.drones.lin_vel[[2, n + 2]], torch.zeros(2, 3))
    assert torch.equal(env.target, before_target)  # fixed target (target_xy = 0)
    # the finished episode's final state: the crashed attacker below the floor
    assert info["final_state"][2, STATE_LAYOUT["p_a"]][2] < 0.1


def test_reward_terms_sum_to_the_reward_and_the_return():
    env = BatchedCombat(64)
    env.reset(seed=0)
    g = torch.Generator().manual_seed(1)
    sums = {a: torch.zeros(64, dtype=torch.float64) for a in AGENTS}
    checked = 0
    for _ in range(150):
        _, r, _, _, info = env.step({a: torch.rand(64, 4, generator=g) * 2 - 1 for a in AGENTS})
        for a in AGENTS:
            sums[a] += r[a].double()
        if info:
            d = info["done"]
            m = info["episode_metrics"]
            for a in AGENTS:
                # the terms are summed in float32 into each step's reward: equal up to float32 rounding
                total = sum(m[f"reward_terms/{a}/{t}"] for t in TERMS)
                assert torch.allclose(total[d], info["episode_return"][a][d], rtol=1e-6, atol=1e-4)
                assert torch.allclose(sums[a][d], info["episode_return"][a][d], rtol=1e-12, atol=1e-12)
                sums[a][d] = 0
            checked += int(d.sum())
    assert checked > 50


def test_dense_reward_hand_computed():
    env = BatchedCombat(1, config=FIXED)
    env.reset(seed=0)
    # attacker 3 m from T (c2 = 3), defender 2 m from the attacker (c1 = 2), both hovering at rest
    _place(env, (3.0, 0.0, 1.0), (3.0, 2.0, 1.0))
    _, r, _, _, _ = env.step(_acts(1))
    expect = 15 * (1 - np.tanh(1.0)) * DT
    assert r["attacker"].item() == pytest.approx(expect, rel=1e-4)
    assert r["defender"].item() == pytest.approx(expect, rel=1e-4)


# ---------------------------------------------------------------------------------------- determinism
def test_same_seed_same_trajectory_and_state_dict_round_trip(tmp_path):
    def roll(env, g, k):
        out = []
        for _ in range(k):
            o, r, te, tr, info = env.step({a: torch.rand(env.num_envs, 4, generator=g) * 2 - 1 for a in AGENTS})
            out.append((torch.cat((o["attacker"], o["defender"], r["attacker"][:, None], r["defender"][:, None]), 1), te, tr))
        return out

    a, b = BatchedCombat(16), BatchedCombat(16)
    a.reset(seed=7)
    b.reset(seed=7)
    ga, gb = torch.Generator().manual_seed(0), torch.Generator().manual_seed(0)
    for (x, tx, rx), (y, ty, ry) in zip(roll(a, ga, 40), roll(b, gb, 40)):
        assert torch.equal(x, y) and torch.equal(tx, ty) and torch.equal(rx, ry)
    torch.save(a.state_dict(), tmp_path / "env.pt")
    c = BatchedCombat(16)
    assert c.load_state_dict(torch.load(tmp_path / "env.pt", weights_only=True))
    assert torch.equal(c.state(), a.state())
    gc = torch.Generator().manual_seed(5)
    ga.manual_seed(5)
    ends = 0
    for (x, tx, _), (y, ty, _) in zip(roll(a, ga, 40), roll(c, gc, 40)):
        assert torch.equal(x, y) and torch.equal(tx, ty)
        ends += int(tx.sum())
    assert ends > 0  # resets (the generator) were part of the resumed stretch


def test_batch_independence_env_alone_equals_env_in_a_batch():
    big = BatchedCombat(8, config=FIXED)
    big.reset(seed=2)
    g = torch.Generator().manual_seed(0)
    i = 5
    one = BatchedCombat(1, config=FIXED)
    one.reset(seed=0)
    one.drones = big.drones[[i, 8 + i]].clone()
    one.target = big.target[i : i + 1].clone()
    for _ in range(20):
        acts = {a: _hover(8) + 0.05 * (torch.rand(8, 4, generator=g) * 2 - 1) for a in AGENTS}
        ob, rb, tb, _, _ = big.step(acts)
        oo, ro, to, _, _ = one.step({a: acts[a][i : i + 1] for a in AGENTS})
        assert not tb.any()
        for a in AGENTS:
            assert torch.equal(ob[a][i : i + 1], oo[a]) and torch.equal(rb[a][i : i + 1], ro[a])
    assert torch.equal(big.state()[i : i + 1], one.state())


# ---------------------------------------------------------------------------------------- controllers, render
def test_scripted_attacker_reaches_the_target_against_a_hovering_defender():
    out = _run_outcomes(attacker_controller, lambda obs: _hover(obs.shape[0]))
    # measured: 63-64 of 64 over seeds 0-3 (the odd miss flies into the defender hovering on its line)
    assert (out == OUTCOME_TARGET_REACHED).sum() >= 58


def test_scripted_defender_intercepts_a_straight_flying_attacker():
    out = _run_outcomes(attacker_controller, defender_controller)
    # measured: 64 of 64 over seeds 0-3; the straight-to-target attacker never gets through
    assert (out == OUTCOME_INTERCEPTION).sum() >= 58


def test_render_draws_arena_target_and_both_drones():
    env = BatchedCombat(2, config=FIXED)
    env.reset(seed=0)
    img = env.render(1)
    assert img.shape == (320, 640, 3) and img.dtype == np.uint8
    px = img.reshape(-1, 3).astype(int)

    def has(rgb):
        return bool((np.abs(px - rgb).sum(-1) < 30).any())

    assert has((210, 40, 40)) and has((30, 60, 200)) and has((40, 160, 40))  # attacker, defender, target
    assert np.array_equal(env.render_state(env.state()[1].numpy()), img)


# ---------------------------------------------------------------------------------------- speed paths
@pytest.mark.slow
def test_compiled_step_matches_eager():
    # one torch.compile (a few seconds to ~1 min cold): 20 steps of compiled vs eager, with resets
    n = 16
    eager = BatchedCombat(n, config=FIXED)
    comp = BatchedCombat(n, config=CombatConfig(randomize_episode_start=False, compile=True))
    eager.reset(seed=0)
    comp.reset(seed=0)
    g = torch.Generator().manual_seed(0)
    resets = 0
    for t in range(20):
        if t == 0:
            for e in (eager, comp):
                e.steps[1] = e.max_episode_length - 3  # env 1 times out at t = 2
        if t == 5:
            for e in (eager, comp):
                e.drones.pos[0, 2] = 0.05  # env 0's attacker crashes at t = 5
        acts = {a: _hover(n) + 0.1 * (torch.rand(n, 4, generator=g) * 2 - 1) for a in AGENTS}
        (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) = eager.step(acts), comp.step(acts)
        for a in AGENTS:
            torch.testing.assert_close(ob[a], oa[a], rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(rb[a], ra[a], rtol=1e-5, atol=1e-6)
        assert torch.equal(ta, tb) and torch.equal(ua, ub) and bool(ia) == bool(ib)
        if ia:
            assert torch.equal(ia["outcome"], ib["outcome"])
            torch.testing.assert_close(ib["final_state"], ia["final_state"], rtol=1e-5, atol=1e-5)
            resets += int(ia["done"].sum())
    assert resets >= 2
    torch.testing.assert_close(comp.state(), eager.state(), rtol=1e-5, atol=1e-5)
    # the pure step is one graph (no graph break)
    d = eager.drones
    ex = torch._dynamo.explain(eager._step_core)(d.pos, d.lin_vel, d.quat, d.ang_vel, d.wrench, eager.target,
                                                 acts["attacker"], acts["defender"])
    assert ex.graph_count == 1 and ex.graph_break_count == 0
