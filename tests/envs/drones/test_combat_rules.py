"""Task B (1-vs-1 combat): the observation modes and the crash rule (a lone crash is a loss)."""

import pytest
import torch

import reciperl  # noqa: F401  (registers the ids)
from reciperl.envs.drones.combat import (
    AGENTS,
    OBS_LAYOUT,
    OUTCOME_ATTACKER_CRASH,
    OUTCOME_DEFENDER_CRASH,
    OUTCOME_INTERCEPTION,
    OUTCOME_TARGET_REACHED,
    STATE_LAYOUT,
    BatchedCombat,
    CombatConfig,
    attacker_controller,
    defender_controller,
    egocentric_from_state,
    make_combat_attacker,
    make_combat_defender,
)
from reciperl.envs.drones.dynamics import QuadrotorParams
from reciperl.envs.drones.quaternion import quat_from_yaw
from reciperl.envs.registry import make_vec_env

HOVER = QuadrotorParams().hover_action
DT = QuadrotorParams().policy_dt


def _cfg(**kw):
    return CombatConfig(randomize_episode_start=False, **kw)


def _hover(n):
    a = torch.zeros(n, 4)
    a[:, 0] = HOVER
    return a


def _random_steps(env, k, seed=0):
    g = torch.Generator().manual_seed(seed)
    for _ in range(k):
        env.step({a: _hover(env.num_envs) + 0.3 * (torch.rand(env.num_envs, 4, generator=g) * 2 - 1) for a in AGENTS})


# ---------------------------------------------------------------------------------------- observation modes
def test_observation_option_is_validated_with_the_choices_named():
    assert CombatConfig().observation == "state"  # the thesis's default
    with pytest.raises(ValueError, match="'state', 'egocentric'"):
        CombatConfig(observation="global")


def test_state_mode_gives_every_agent_the_global_state():
    env = BatchedCombat(8, config=_cfg())
    obs = env.reset(seed=0)
    assert env.obs_layout == STATE_LAYOUT and env.observation_space("defender").shape == (35,)
    assert torch.equal(obs["attacker"], env.state()) and torch.equal(obs["defender"], env.state())
    assert obs["attacker"].data_ptr() != obs["defender"].data_ptr()  # equal values, two tensors
    env.drones.pos[0, 2] = 0.05  # env 0 ends next step (attacker crash)
    obs, _, te, _, info = env.step({a: _hover(8) for a in AGENTS})
    assert te[0] and torch.equal(obs["attacker"], env.state()) and torch.equal(obs["defender"], env.state())
    for a in AGENTS:
        assert torch.equal(info["final_obs"][a], info["final_state"])
    assert info["final_obs"]["attacker"].data_ptr() != info["final_obs"]["defender"].data_ptr()


def test_egocentric_from_state_equals_the_envs_egocentric_observation():
    env = BatchedCombat(64, config=_cfg())
    env.reset(seed=4)
    _random_steps(env, 12)  # tilted, spinning, moving drones
    assert (env.drones.ang_vel.abs().amax(-1) > 0.1).float().mean() > 0.5
    st = env.state()
    for a in AGENTS:
        ego = env.egocentric(a)
        assert ego.shape == (64, 21)
        torch.testing.assert_close(egocentric_from_state(st, a), ego, rtol=1e-5, atol=2e-5)
        # leading batch dims are allowed
        torch.testing.assert_close(egocentric_from_state(st.view(8, 8, 35), a), ego.view(8, 8, 21), rtol=1e-5, atol=2e-5)
    # the egocentric mode's observation is that same tensor
    twin = BatchedCombat(64, config=_cfg(observation="egocentric"))
    twin.load_state_dict(env.state_dict())
    obs, *_ = twin.step({a: _hover(64) for a in AGENTS})
    env.step({a: _hover(64) for a in AGENTS})
    for a in AGENTS:
        assert torch.equal(obs[a], env.egocentric(a)) and torch.equal(obs[a], twin.egocentric(a))
    with pytest.raises(ValueError, match="35-value global state"):
        egocentric_from_state(torch.zeros(3, 21), "attacker")
    with pytest.raises(ValueError, match="attacker, defender"):
        egocentric_from_state(st, "pilot")
    with pytest.raises(ValueError, match="egocentric observation or the 35-value"):
        attacker_controller(torch.zeros(3, 56))


def test_hand_built_state_gives_the_hand_computed_egocentric_view():
    env = BatchedCombat(1, config=_cfg())
    env.reset(seed=0)
    # attacker at (1, 0, 1) facing +y (yaw 90°) moving world +x; defender at (2, 0, 1.5) facing +x moving +y
    pos = torch.tensor([[1.0, 0.0, 1.0], [2.0, 0.0, 1.5]])
    yaw = torch.tensor([torch.pi / 2, 0.0])
    vel = torch.tensor([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    env.drones = env.dyn.reset_state(2, pos=pos, quat=quat_from_yaw(yaw), lin_vel=vel)
    env.target = torch.tensor([[0.0, 1.0, 1.0]])
    env._obs_buf = env._observe(env.drones, env.target)[0]
    a = egocentric_from_state(env.state(), "attacker")[0]
    L = OBS_LAYOUT
    assert torch.allclose(a[L["lin_vel_b"]], torch.tensor([0.0, -1.0, 0.0]), atol=1e-6)
    assert torch.allclose(a[L["opponent_pos_b"]], torch.tensor([0.0, -1.0, 0.5]), atol=1e-6)
    assert torch.allclose(a[L["opponent_vel_b"]], torch.tensor([2.0, 1.0, 0.0]), atol=1e-6)  # world (−1, 2, 0)
    assert torch.allclose(a[L["target_b"]], torch.tensor([1.0, 1.0, 0.0]), atol=1e-6)
    d = egocentric_from_state(env.state(), "defender")[0]
    assert torch.allclose(d[L["opponent_vel_b"]], torch.tensor([1.0, -2.0, 0.0]), atol=1e-6)
    assert torch.allclose(d[L["target_b"]], torch.tensor([-2.0, 1.0, -0.5]), atol=1e-6)


def test_scripted_sides_act_the_same_on_the_state_and_on_their_own_view():
    env = BatchedCombat(64, config=_cfg())
    env.reset(seed=1)
    _random_steps(env, 6)
    st = env.state()
    torch.testing.assert_close(attacker_controller(st), attacker_controller(env.egocentric("attacker")), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(defender_controller(st), defender_controller(env.egocentric("defender")), rtol=1e-4, atol=1e-4)


def test_fixed_opponent_views_in_both_modes():
    for make in (make_combat_defender, make_combat_attacker):
        for mode, dim in (("state", 35), ("egocentric", 21)):
            env = make(8, config=_cfg(observation=mode))
            assert env.single_observation_space.shape == (dim,)
            obs = env.reset(seed=0)
            assert obs.shape == (8, dim)
            ends = 0
            for _ in range(150):
                obs, r, te, tr, info = env.step(_hover(8))  # a hovering learner
                assert obs.shape == (8, dim) and torch.isfinite(r).all()
                if info:
                    assert info["final_obs"].shape == (8, dim)
                    ends += int(info["done"].sum())
            # the scripted opponent, on the state or on its own view, wins: the attacker reaches T past the
            # hovering defender, the defender catches the hovering attacker
            assert ends >= 6


def test_observation_is_an_env_option_of_the_registered_ids():
    assert make_vec_env("reciperl/CombatDefender-v0", 4).single_observation_space.shape == (35,)
    v = make_vec_env("reciperl/CombatAttacker-v0", 4, options={"observation": "egocentric"})
    assert v.single_observation_space.shape == (21,) and v.reset(seed=0).shape == (4, 21)
    with pytest.raises(ValueError, match="'state', 'egocentric'"):
        make_vec_env("reciperl/CombatDefender-v0", 4, options={"observation": "local"})


# ---------------------------------------------------------------------------------------- the crash rule
@pytest.mark.parametrize("counts_as_loss", [True, False])
def test_one_crash_step_reward_terms_by_hand(counts_as_loss):
    env = BatchedCombat(1, config=_cfg(crash_counts_as_loss=counts_as_loss))
    env.reset(seed=0)
    # attacker below the floor, 3 m from T horizontally; defender hovering 2 m to its side; level, at rest
    pos = torch.tensor([[3.0, 0.0, 0.05], [3.0, 2.0, 1.0]])
    env.drones = env.dyn.reset_state(2, pos=pos)
    _, r, te, _, info = env.step({a: _hover(1) for a in AGENTS})
    assert te[0] and info["outcome"][0] == OUTCOME_ATTACKER_CRASH
    s, S = info["final_state"][0].double(), STATE_LAYOUT
    p_a, p_d, T = s[S["p_a"]], s[S["p_d"]], s[S["p_t"]]

    def dense(d, c, v, w):
        return 15 * (1 - torch.tanh(d / c)) * DT - 0.05 * v.square().sum() * DT - 0.01 * w.square().sum() * DT

    att = dense((p_a - T).norm(), 3.0, s[S["v_a"]], s[S["w_a"]]) - 10 - (300 if counts_as_loss else 0)
    dfn = dense((p_d - p_a).norm(), 2.0, s[S["v_d"]], s[S["w_d"]]) + 300
    assert r["attacker"].item() == pytest.approx(att.item(), abs=1e-4)
    assert r["defender"].item() == pytest.approx(dfn.item(), abs=1e-4)
    m = info["episode_metrics"]
    assert m["reward_terms/attacker/crash"][0] == -10 and m["reward_terms/attacker/win"][0] == 0
    assert m["reward_terms/attacker/loss"][0] == (-300 if counts_as_loss else 0)
    assert m["reward_terms/defender/win"][0] == 300 and m["reward_terms/defender/loss"][0] == 0
    assert m["reward_terms/defender/crash"][0] == 0


def _mixed_episodes(cfg, n=384, steps=260, seed=0):
    """Whole episodes with each env's sides drawn from scripted / random / cut-thrust / hover players.

    Returns, per finished episode: outcome code and each agent's terminal (sparse) reward, the
    episode sums of the win, loss and crash terms (they are paid only on an episode's last step).
    """
    env = BatchedCombat(n, config=cfg)
    env.evaluation = True
    obs = env.reset(seed=seed)
    g = torch.Generator().manual_seed(seed)
    kind_a = torch.randint(0, 3, (n, 1), generator=g)  # 0 scripted, 1 random, 2 cut thrust
    kind_d = torch.randint(0, 4, (n, 1), generator=g)  # 0 scripted, 1 random, 2 cut thrust, 3 hover
    cut = torch.tensor([-1.0, 0.0, 0.0, 0.0]).expand(n, 4)
    outcomes, sparse = [], {a: [] for a in AGENTS}
    for _ in range(steps):
        rnd = torch.rand(2, n, 4, generator=g) * 2 - 1
        act_a = torch.where(kind_a == 0, attacker_controller(obs["attacker"]), torch.where(kind_a == 1, rnd[0], cut))
        act_d = torch.where(kind_d == 0, defender_controller(obs["defender"]),
                            torch.where(kind_d == 1, rnd[1], torch.where(kind_d == 2, cut, _hover(n))))
        obs, _, _, _, info = env.step({"attacker": act_a, "defender": act_d})
        if info:
            d, m = info["done"], info["episode_metrics"]
            outcomes.append(info["outcome"][d])
            for a in AGENTS:
                sparse[a].append(sum(m[f"reward_terms/{a}/{t}"][d] for t in ("win", "loss", "crash")))
    return torch.cat(outcomes), {a: torch.cat(v) for a, v in sparse.items()}


def test_a_lone_crash_never_pays_more_than_losing_the_game():
    out, sparse = _mixed_episodes(_cfg())
    lost = {"attacker": out == OUTCOME_INTERCEPTION, "defender": out == OUTCOME_TARGET_REACHED}
    crashed = {"attacker": out == OUTCOME_ATTACKER_CRASH, "defender": out == OUTCOME_DEFENDER_CRASH}
    for a in AGENTS:
        assert lost[a].sum() >= 10 and crashed[a].sum() >= 10, (a, lost[a].sum(), crashed[a].sum())
        assert (sparse[a][lost[a]] == -300).all() and (sparse[a][crashed[a]] == -310).all()
        assert sparse[a][crashed[a]].max() < sparse[a][lost[a]].min()
    # the old rule (crash_counts_as_loss=False) paid the crasher 290 more than the loser: the test sees it
    out, sparse = _mixed_episodes(_cfg(crash_counts_as_loss=False))
    crashed = out == OUTCOME_DEFENDER_CRASH
    assert crashed.any() and (sparse["defender"][crashed] == -10).all()
