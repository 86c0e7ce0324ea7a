"""Task 0 (IsaacLab quadcopter hover): observation, reward, terminations, resets, controller, API."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import reciperl  # noqa: F401  (registers the ids)
from reciperl.envs.drones.dynamics import QuadrotorParams
from reciperl.envs.drones.hover import BatchedHover, HoverConfig, hover_controller
from reciperl.envs.drones.quaternion import quat_from_yaw
from reciperl_test_data import random_policy_return

FIXED = HoverConfig(randomize_episode_start=False)


def test_reset_state_and_goal_ranges():
    env = BatchedHover(512, config=FIXED)
    obs = env.reset(seed=0)
    assert obs.shape == (512, 12)
    assert torch.allclose(env.state.pos, torch.tensor([0.0, 0.0, 0.5]).expand(512, 3))
    assert (env.goal[:, :2].abs() <= 2.0).all() and (env.goal[:, 2] >= 0.5).all() and (env.goal[:, 2] <= 1.5).all()
    # level and at rest: zero velocities, gravity straight down, goal offset = goal - start
    assert torch.equal(obs[:, :6], torch.zeros(512, 6))
    assert torch.allclose(obs[:, 6:9], torch.tensor([0.0, 0.0, -1.0]).expand(512, 3))
    assert torch.allclose(obs[:, 9:12], env.goal - torch.tensor([0.0, 0.0, 0.5]))


def test_goal_is_expressed_in_the_body_frame():
    env = BatchedHover(1, config=FIXED)
    env.reset(seed=0)
    env.goal = torch.tensor([[1.0, 0.0, 0.5]])
    env.state.quat = quat_from_yaw(torch.tensor([np.pi / 2]))  # facing +y: the goal at +x is on the right (−y body)
    obs = env._obs()
    assert torch.allclose(obs[0, 9:12], torch.tensor([0.0, -1.0, 0.0]), atol=1e-6)


def test_reward_hand_computed_at_rest():
    env = BatchedHover(1, config=FIXED)
    env.reset(seed=0)
    env.goal = torch.tensor([[0.0, 0.0, 0.5 + 0.8]])
    hover = torch.full((1, 4), 0.0)
    hover[0, 0] = QuadrotorParams().hover_action
    _, r, te, tr, _ = env.step(hover)
    # at rest at the start: d = 0.8 -> 15 (1 - tanh(1)) * 0.02 ; velocity terms 0
    assert r.item() == pytest.approx(15 * (1 - np.tanh(1.0)) * 0.02, rel=1e-5)
    assert not te.any() and not tr.any()


def test_crash_terminates_and_time_limit_truncates():
    env = BatchedHover(2, config=FIXED)
    env.reset(seed=0)
    off = torch.tensor([[-1.0, 0, 0, 0], [QuadrotorParams().hover_action, 0, 0, 0]])
    crashed = False
    for t in range(env.max_episode_length):
        _, _, te, tr, info = env.step(off)
        if te[0]:
            crashed = True
            assert info["final_obs"] is not None and not tr[0]
        if tr[1]:
            break
    assert crashed
    # IsaacLab: time_out = episode_length_buf >= max_episode_length - 1 -> 499 steps of 500
    assert t + 1 == env.max_episode_length - 1 == 499
    assert info["episode_length"][1] == 499


def test_first_reset_randomises_step_counters():
    env = BatchedHover(1024)
    env.reset(seed=1)
    assert env.steps.min() >= 0 and env.steps.max() < 500 and len(env.steps.unique()) > 300


def test_episode_metrics_reward_terms_sum_to_return():
    env = BatchedHover(64, config=FIXED)
    env.reset(seed=0)
    a = torch.zeros(64, 4)
    for _ in range(200):
        _, _, _, _, info = env.step(a)
        if info:
            d = info["done"]
            m = info["episode_metrics"]
            total = sum(m[f"reward_terms/{k}"][d] for k in ("lin_vel", "ang_vel", "distance_to_goal"))
            assert torch.allclose(total, info["episode_return"][d])
            assert (m["episode/final_distance_to_goal"][d] >= 0).all()
            return
    pytest.fail("no episode ended")


def test_scripted_controller_reaches_the_goal():
    env = BatchedHover(128, config=FIXED)
    obs = env.reset(seed=0)
    for _ in range(300):
        obs, _, te, _, _ = env.step(hover_controller(obs))
        assert not te.any()
    assert torch.linalg.vector_norm(env.goal - env.state.pos, dim=-1).max() < 0.05


def test_state_dict_round_trip():
    a = BatchedHover(8)
    a.reset(seed=2)
    for _ in range(5):
        a.step(torch.rand(8, 4) * 2 - 1)
    b = BatchedHover(8)
    b.load_state_dict(a.state_dict())
    assert b.steps.data_ptr() != a.steps.data_ptr()  # a copy: stepping one never advances the other
    act = torch.rand(40, 8, 4) * 2 - 1
    for t in range(40):
        assert torch.equal(a.step(act[t])[0], b.step(act[t])[0])


def test_gymnasium_single_env_view_passes_check_env_and_renders():
    from gymnasium.utils.env_checker import check_env

    e = gym.make("reciperl/QuadcopterHover-v0", render_mode="rgb_array")
    check_env(e.unwrapped, skip_render_check=True)
    e.reset(seed=0)
    frame = e.render()
    assert frame.shape == (320, 640, 3) and frame.dtype == np.uint8


def test_evaluation_runs_whole_episodes():
    env = BatchedHover(4)
    env.evaluation = True
    env.reset(seed=0)
    assert (env.steps == 0).all()


@pytest.mark.slow  # 2.2 s, the slowest default test after the CartPole-twin checks: kept out of the fast suite's budget
def test_ppo_learns_above_a_random_policy_on_hover():
    # short version; the full preset run (4096 envs x 200 iterations) is in BENCHMARKS.md
    # 128 envs x 16 iterations: eval -0.3 against the random policy's -7.3 (measured)
    res = reciperl.train("isaaclab-quadcopter-ppo", env="reciperl/QuadcopterHover-v0", steps=128 * 24 * 16,
                         runs_dir=None, eval_episodes=8, overrides=["rollout.num_envs=128"])
    random_ret = random_policy_return(BatchedHover(8, config=FIXED))
    assert res.eval["mean_return"] > random_ret + 1.0, (res.eval["mean_return"], random_ret)


# ---------------------------------------------------------------------------------- speed paths
def _assert_steps_close(a, b):
    (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) = a, b
    torch.testing.assert_close(ob, oa, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(rb, ra, rtol=1e-5, atol=1e-6)
    assert torch.equal(ta, tb) and torch.equal(ua, ub) and bool(ia) == bool(ib)
    if ia:
        torch.testing.assert_close(ib["final_obs"], ia["final_obs"], rtol=1e-5, atol=1e-5)
        assert torch.equal(ia["done"], ib["done"])
        return int(ia["done"].sum())
    return 0


def test_observation_matches_the_quaternion_formulas():
    from reciperl.envs.drones.quaternion import quat_rotate_inverse

    env = BatchedHover(64, config=FIXED)
    env.reset(seed=0)
    g = torch.Generator().manual_seed(0)
    for _ in range(10):
        env.step(torch.rand(64, 4, generator=g) * 2 - 1)
    s = env.state
    ref = torch.cat((s.lin_vel_body(), s.ang_vel, s.projected_gravity(), quat_rotate_inverse(s.quat, env.goal - s.pos)), -1)
    torch.testing.assert_close(env._obs(), ref, rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_compiled_step_matches_eager():
    # one torch.compile (a few seconds to ~1 min cold): 20 steps of compiled vs eager, with resets
    n = 16
    eager = BatchedHover(n, config=FIXED)
    comp = BatchedHover(n, config=HoverConfig(randomize_episode_start=False, compile=True))
    eager.reset(seed=0)
    comp.reset(seed=0)
    g = torch.Generator().manual_seed(0)
    resets = 0
    for t in range(20):
        if t == 0:
            for e in (eager, comp):
                e.steps[1] = e.max_episode_length - 4  # env 1 times out at t = 2
        if t == 5:
            for e in (eager, comp):
                e.state.pos[0, 2] = 0.05  # env 0 crashes at t = 5
        a = torch.zeros(n, 4)
        a[:, 0] = QuadrotorParams().hover_action
        a += 0.1 * (torch.rand(n, 4, generator=g) * 2 - 1)
        resets += _assert_steps_close(eager.step(a), comp.step(a))
    assert resets >= 2
    torch.testing.assert_close(comp.state.as_tensor(), eager.state.as_tensor(), rtol=1e-5, atol=1e-5)
    assert torch.equal(comp.steps, eager.steps)
    # the pure step is one graph (no graph break)
    s = eager.state
    ex = torch._dynamo.explain(eager._step_core)(s.pos, s.lin_vel, s.quat, s.ang_vel, s.wrench, eager.goal, a)
    assert ex.graph_count == 1 and ex.graph_break_count == 0
