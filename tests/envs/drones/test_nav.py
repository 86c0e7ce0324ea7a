"""Task A (spike navigation): layouts, LiDAR order, spikes, terminations, rewards, API, PPO smoke.

The terrain and the LiDAR culling have their own file (``test_nav_terrain_lidar.py``)."""

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch

import reciperl  # noqa: F401  (registers the ids)
from reciperl.envs.drones.dynamics import QuadrotorParams
from reciperl.envs.drones.nav import BASE, TERMS, BatchedNav, NavConfig
from reciperl.envs.drones.quaternion import quat_from_yaw
from reciperl_test_data import random_policy_return

FIXED = NavConfig(randomize_episode_start=False)
COMPACT = NavConfig(randomize_episode_start=False, observation="compact")
HOVER = QuadrotorParams().hover_action


def _hover(n):
    a = torch.zeros(n, 4)
    a[:, 0] = HOVER
    return a


def _place(env, pos, yaw=0.0, vel=(0.0, 0.0, 0.0)):
    n = env.num_envs
    env.state = env.dyn.reset_state(n, pos=torch.tensor(pos, dtype=torch.float32).expand(n, 3),
                                    quat=quat_from_yaw(torch.full((n,), yaw)), lin_vel=torch.tensor(vel).expand(n, 3))


def _no_spikes(env):
    env.spike_xy = torch.full_like(env.spike_xy, 1e3)


def test_observation_layouts_and_reset_ranges():
    s = BatchedNav(256, obs="privileged", config=COMPACT)
    o = s.reset(seed=0)
    assert o.shape == (256, 15 + 3 * 8) == (256, s.single_observation_space.shape[0])
    p, g = s.state.pos, s.goal
    assert (p[:, 0] == -4).all() and (g[:, 0] == 4).all()
    assert (p[:, 1].abs() <= 2).all() and (p[:, 2] >= 0.5).all() and (p[:, 2] <= 1.5).all()
    assert (g[:, 1].abs() <= 2).all() and (g[:, 2] >= 0.5).all() and (g[:, 2] <= 1.5).all()
    assert (s.spike_r >= 0.05).all() and (s.spike_r <= 0.15).all() and s.spike_xy.shape == (256, 20, 2)
    assert (s.spike_xy[..., 0].abs() <= 2.5).all() and (s.spike_xy[..., 1].abs() <= 3).all()
    assert torch.allclose(o[:, 12:15], p) and torch.equal(o[:, :6], torch.zeros(256, 6))
    assert torch.allclose(o[:, 9:12].norm(dim=-1), (g - p).norm(dim=-1), atol=1e-5)
    assert s.state.quat[:, 3].abs().std() > 0.1  # random yaw
    lid = BatchedNav(4, obs="lidar", config=FIXED)
    o = lid.reset(seed=0)
    assert o.shape == (4, 19 + 144) and lid.lidar_view(o).shape == (4, 1, 36, 4) == (4, *lid.lidar_shape)
    assert ((o[:, 19:] >= 0) & (o[:, 19:] <= 4)).all()
    assert BatchedNav(4, obs="lidar", config=COMPACT).reset(seed=0).shape == (4, 15 + 144)


def _set_state(env, pos, quat, lin_vel, ang_vel_b, goal):
    n = env.num_envs
    f = lambda x: torch.tensor(x, dtype=torch.float32).expand(n, len(x))  # noqa: E731
    env.state = env.dyn.reset_state(n, pos=f(pos), quat=f(quat), lin_vel=f(lin_vel), ang_vel=f(ang_vel_b))
    env.goal = f(goal).clone()


@pytest.mark.parametrize("obs", ["privileged", "lidar", "camera"])
def test_thesis_observation_is_eq_4_2(obs):
    # O = {p_d^w, q_d^w, p_t^w, v_d^w, ω_d^w, g_d^b, o_d}: a hand-made state, each slice checked by hand
    env = BatchedNav(2, obs=obs, config=FIXED)
    env.reset(seed=0)
    L = env.obs_layout
    assert list(L)[:6] == ["position", "quaternion", "target", "lin_vel_w", "ang_vel_w", "projected_gravity"]
    assert [(L[k].start, L[k].stop) for k in list(L)[:6]] == [(0, 3), (3, 7), (7, 10), (10, 13), (13, 16), (16, 19)]
    assert L["base"] == slice(0, 19) and env.base_dim == 19 == BASE
    # roll +90° about world x: body y points up (world +z), body z points to world −y
    h = math.sqrt(0.5)
    _set_state(env, (1.0, -2.0, 0.7), (h, h, 0.0, 0.0), (0.5, -0.25, 0.125), (0.0, 3.0, 0.0), (4.0, 1.5, 1.2))
    o = env._obs()[0]
    assert torch.equal(o[L["position"]], torch.tensor([1.0, -2.0, 0.7]))
    assert torch.equal(o[L["quaternion"]], env.state.quat[0])  # (w, x, y, z), body → world
    torch.testing.assert_close(o[L["quaternion"]], torch.tensor([h, h, 0.0, 0.0]), atol=1e-7, rtol=0)
    assert torch.equal(o[L["target"]], torch.tensor([4.0, 1.5, 1.2]))
    assert torch.equal(o[L["lin_vel_w"]], torch.tensor([0.5, -0.25, 0.125]))  # world frame, not rotated
    torch.testing.assert_close(o[L["ang_vel_w"]], torch.tensor([0.0, 0.0, 3.0]), atol=1e-6, rtol=0)  # ω about body y = world z
    torch.testing.assert_close(o[L["projected_gravity"]], torch.tensor([0.0, -1.0, 0.0]), atol=1e-6, rtol=0)  # R(q)ᵀ(0, 0, −1)
    sensor = {"privileged": "spikes", "lidar": "lidar", "camera": "camera"}[obs]
    assert L[sensor].start == 19 and L[sensor].stop == o.shape[0]
    # yaw +90°: body x = world y; ω_b about body x is ω about world y; the level drone's gravity is (0, 0, −1)
    _set_state(env, (0.0, 0.0, 1.0), (h, 0.0, 0.0, h), (0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (4.0, 0.0, 1.0))
    o = env._obs()[0]
    torch.testing.assert_close(o[L["ang_vel_w"]], torch.tensor([0.0, 2.0, 0.0]), atol=1e-6, rtol=0)
    torch.testing.assert_close(o[L["projected_gravity"]], torch.tensor([0.0, 0.0, -1.0]), atol=1e-6, rtol=0)
    # the step's observation has the same layout (the state after the step)
    o2 = env.step(_hover(2))[0]
    s = env.state
    assert torch.equal(o2[:, L["position"]], s.pos) and torch.equal(o2[:, L["quaternion"]], s.quat)
    assert torch.equal(o2[:, L["lin_vel_w"]], s.lin_vel) and torch.equal(o2[:, L["target"]], env.goal)


def test_compact_observation_lacks_yaw_and_thesis_observes_it():
    # projected gravity gives tilt, not yaw: two level drones at rest that differ only in yaw, with the goal
    # straight above (the body-frame goal is yaw-free too), observe the same compact base
    for cfg, same in ((COMPACT, True), (FIXED, False)):
        env = BatchedNav(2, obs="privileged", config=cfg)
        env.reset(seed=0)
        _no_spikes(env)
        env.state = env.dyn.reset_state(2, pos=torch.tensor([[0.0, 0.0, 1.0]] * 2), quat=quat_from_yaw(torch.tensor([0.0, 1.0])))
        env.goal = torch.tensor([[0.0, 0.0, 1.5]] * 2)
        base = env._obs()[:, env.obs_layout["base"]]
        assert torch.allclose(base[0], base[1], atol=1e-6) == same


def test_obs_state_is_renamed_privileged_and_bad_choices_are_errors():
    with pytest.raises(ValueError, match="renamed to obs='privileged'"):
        BatchedNav(1, obs="state")
    assert BatchedNav(1).obs_mode == "privileged"
    for field in ("observation", "terrain", "lidar_cull"):
        with pytest.raises(ValueError, match=f"NavConfig.{field} must be one of"):
            NavConfig(**{field: "nope"})
    with pytest.raises(ValueError, match="terrain_seed must be >= 0"):
        NavConfig(terrain_seed=-1)


def test_lidar_order_azimuth_major_ccw_elevation_up():
    env = BatchedNav(1, obs="lidar", config=FIXED)
    env.reset(seed=0)
    _no_spikes(env)
    env.goal = torch.tensor([[100.0, 100.0, 1.0]])
    # ground only: at z = 0.3 just the −10° rays (elevation index 0) reach the ground within 4 m
    _place(env, (0.0, 0.0, 0.3))
    v = env.lidar_view(env._obs())[0, 0]
    assert torch.allclose(v[:, 0], torch.full((36,), 4 - 0.3 / math.sin(math.radians(10))), atol=1e-4)
    assert torch.equal(v[:, 1:], torch.zeros(36, 3))
    # a spike straight ahead lights azimuth 0 (all elevations: the spike is taller than the ceiling)
    _place(env, (0.0, 0.0, 1.0))
    env.spike_xy[0, 0] = torch.tensor([1.0, 0.0])
    env.spike_r[0, 0] = 0.1
    v = env.lidar_view(env._obs())[0, 0]
    assert v[0, 1] == pytest.approx(4 - 0.9, abs=1e-5)
    assert v[0, 3] == pytest.approx(4 - 0.9 / math.cos(math.radians(20)), abs=1e-5)
    assert torch.equal(v[1:, 1], torch.zeros(35))
    # flat layout: element 4·i + j
    assert env._obs()[0, BASE + 4 * 0 + 1] == v[0, 1]
    # the same spike with the drone heading −y (yaw −90°) is on its left: azimuth 90° = index 9
    _place(env, (0.0, 0.0, 1.0), yaw=-math.pi / 2)
    v = env.lidar_view(env._obs())[0, 0]
    assert int(v[:, 1].argmax()) == 9 and v[9, 1] == pytest.approx(3.1, abs=1e-5)
    assert (v[:, 1] > 0).sum() == 1


def test_privileged_obs_spikes_in_body_yaw_frame_nearest_first():
    env = BatchedNav(1, obs="privileged", config=FIXED)
    env.reset(seed=0)
    _no_spikes(env)
    env.spike_xy[0, 3] = torch.tensor([0.0, 1.0])
    env.spike_xy[0, 7] = torch.tensor([0.0, 2.0])
    env.spike_r[0, 3] = 0.1
    _place(env, (0.0, 0.0, 1.0), yaw=math.pi / 2)  # facing +y: both spikes straight ahead
    sp = env._obs()[0, BASE:].reshape(8, 3)
    assert torch.allclose(sp[0], torch.tensor([1.0, 0.0, 0.1]), atol=1e-6)
    assert torch.allclose(sp[1, :2], torch.tensor([2.0, 0.0]), atol=1e-6)


def test_spikes_keep_clear_of_start_and_goal():
    for cfg in (FIXED, NavConfig(spike_x=(-5.0, 5.0), spike_y=(-3.5, 3.5), randomize_episode_start=False)):
        env = BatchedNav(512, config=cfg)
        env.reset(seed=1)
        parked = env.spike_xy[..., 0] > 100
        for p in (env.state.pos, env.goal):
            gap = (env.spike_xy - p[:, None, :2]).norm(dim=-1) - env.spike_r
            assert (gap[~parked] >= 0.5).all()
        assert parked.float().mean() < 0.01


@pytest.mark.parametrize("every_step", [False, True])
def test_spikes_resampled_only_where_an_episode_ends(every_step):
    env = BatchedNav(4, config=FIXED)
    env.reset_every_step = every_step  # True: the GPU's sync-free reset (a whole-batch draw kept where done)
    env.reset(seed=0)
    before = env.spike_xy.clone()
    env.state.pos[0, 2] = 0.05  # env 0 crashes into the ground on this step
    obs, _, te, _, info = env.step(_hover(4))
    assert te.tolist() == [True, False, False, False]
    assert not torch.equal(env.spike_xy[0], before[0])
    assert torch.equal(env.spike_xy[1:], before[1:])
    # env 0 is a fresh episode at the start line, observed as such; the others fly on
    assert env.steps.tolist()[0] == 0 and env.state.pos[0, 0].item() == FIXED.start_x
    assert torch.equal(env.state.lin_vel[0], torch.zeros(3))
    torch.testing.assert_close(obs, env._obs(), rtol=0, atol=1e-6)
    assert bool(info["done"][0]) and torch.equal(info["final_obs"][1:], obs[1:])
    # another reset of the same env draws other spikes again
    sp = env.spike_xy[0].clone()
    env.state.pos[0, 2] = 0.05
    env.step(_hover(4))
    assert not torch.equal(env.spike_xy[0], sp)


def test_spike_collision_terminates_with_the_crash_penalty():
    env = BatchedNav(2, config=FIXED)
    env.reset(seed=0)
    _no_spikes(env)
    _place(env, (0.0, 0.0, 1.0))
    env.spike_xy[0, 0] = torch.tensor([0.1 + 0.055, 0.0])  # gap 0.055 < 0.06 for env 0
    env.spike_r[0, 0] = 0.1
    _, r, te, tr, info = env.step(_hover(2))
    assert te.tolist() == [True, False] and not tr.any()
    m = info["episode_metrics"]
    assert m["episode/crash"][0] == 1 and m["episode/success"][0] == 0
    assert m["reward_terms/crash"][0] == -10 and r[0] < -9 and r[1] > 0
    assert info["done"].tolist() == [True, False]


def test_leaving_the_arena_terminates():
    env = BatchedNav(1, config=FIXED)
    env.reset(seed=0)
    _no_spikes(env)
    _place(env, (4.99, 3.0, 1.0), vel=(1.0, 0.0, 0.0))
    env.goal = torch.tensor([[0.0, 0.0, 1.0]])
    _, _, te, _, info = env.step(_hover(1))
    assert te[0] and info["episode_metrics"]["episode/crash"][0] == 1


def test_crash_penalty_zero_for_parity():
    env = BatchedNav(1, config=NavConfig(crash_penalty=0.0, randomize_episode_start=False))
    env.reset(seed=0)
    env.state.pos[0, 2] = 0.05
    _, r, te, _, info = env.step(_hover(1))
    assert te[0] and info["episode_metrics"]["reward_terms/crash"][0] == 0 and r[0] > -1


def test_time_limit_truncates():
    env = BatchedNav(1, config=FIXED)
    env.reset(seed=0)
    _no_spikes(env)
    env.steps[0] = env.max_episode_length - 3
    _, _, te, tr, info = env.step(_hover(1))
    assert not tr[0] and not info
    _, _, te, tr, info = env.step(_hover(1))
    assert tr[0] and not te[0]
    assert info["episode_metrics"]["episode/crash"][0] == 0 and info["episode_metrics"]["episode/success"][0] == 0
    assert env.max_episode_length == 500


def test_success_is_recorded_and_the_flight_goes_on():
    env = BatchedNav(2, config=replace(FIXED, success_bonus=2.0))
    env.reset(seed=0)
    _no_spikes(env)
    _place(env, (4.0, 0.0, 1.0))
    env.goal = torch.tensor([[4.1, 0.0, 1.0], [3.0, 0.0, 1.0]])
    _, r0, te, tr, info = env.step(_hover(2))
    assert not te.any() and not tr.any() and not info and env.reached.tolist() == [True, False]
    _, r1, _, _, _ = env.step(_hover(2))
    assert r0[0] - r1[0] == pytest.approx(2.0, abs=1e-3)  # the bonus is paid once, on the first arrival
    env.goal[0] = torch.tensor([0.0, 0.0, 1.0])  # leaving the goal again does not undo the success
    env.steps[:] = env.max_episode_length - 2
    _, _, te, tr, info = env.step(_hover(2))
    assert tr.all() and not te.any()
    m = info["episode_metrics"]
    assert m["episode/success"].tolist() == [1.0, 0.0] and m["reward_terms/success"][0] == pytest.approx(2.0)
    assert not env.reached.any()  # the next episodes start unreached


def test_terminate_on_success_ends_the_episode():
    env = BatchedNav(2, config=replace(FIXED, terminate_on_success=True))
    env.reset(seed=0)
    _no_spikes(env)
    _place(env, (4.0, 0.0, 1.0))
    env.goal = torch.tensor([[4.1, 0.0, 1.0], [3.0, 0.0, 1.0]])
    _, _, te, tr, info = env.step(_hover(2))
    assert te.tolist() == [True, False] and not tr.any()
    m = info["episode_metrics"]
    assert m["episode/success"][0] == 1 and m["episode/crash"][0] == 0
    assert m["episode/final_distance_to_goal"][0] < 0.3


def test_reward_terms_sum_to_the_return_and_hand_computed_step():
    env = BatchedNav(64, config=FIXED)
    env.reset(seed=0)
    g = torch.Generator().manual_seed(0)
    for _ in range(100):
        _, _, _, _, info = env.step(torch.rand(64, 4, generator=g) * 2 - 1)
        if info:
            d, m = info["done"], info["episode_metrics"]
            total = sum(m[f"reward_terms/{k}"][d] for k in TERMS)
            assert torch.allclose(total, info["episode_return"][d])
            assert ((m["episode/crash"] == 0) | (m["episode/crash"] == 1)).all()
            break
    else:
        pytest.fail("no episode ended")
    one = BatchedNav(1, config=FIXED)
    one.reset(seed=0)
    _no_spikes(one)
    _place(one, (0.0, 0.0, 1.0))
    one.goal = torch.tensor([[3.0, 0.0, 1.0]])
    _, r, _, _, _ = one.step(_hover(1))
    assert r.item() == pytest.approx(15 * (2 - np.tanh(3.0 / 5.0) - np.tanh(3.0 / 0.8)) * 0.02, rel=1e-4)


def test_non_finite_state_terminates():
    env = BatchedNav(2, config=FIXED)
    env.reset(seed=0)
    env.state.lin_vel[0, 0] = float("nan")
    obs, r, te, _, info = env.step(_hover(2))
    assert te[0] and not te[1] and torch.isfinite(obs).all() and torch.isfinite(r).all()
    assert info["episode_metrics"]["episode/crash"][0] == 1


@pytest.mark.parametrize("env_id", ["reciperl/NavSpikes-v0", "reciperl/NavSpikesLidar-v0", "reciperl/NavSpikesCamera-v0"])
def test_single_env_views_pass_check_env_and_render(env_id):
    from gymnasium.utils.env_checker import check_env

    e = gym.make(env_id, render_mode="rgb_array")
    check_env(e.unwrapped, skip_render_check=True)
    e.reset(seed=0)
    frame = e.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_native_registry_builds_batched_envs():
    from reciperl.envs.registry import make_vec_env

    assert make_vec_env("reciperl/NavSpikesLidar-v0", 3).single_observation_space.shape == (163,)
    assert make_vec_env("reciperl/NavSpikes-v0", 3).obs_mode == "privileged"
    assert make_vec_env("reciperl/NavSpikesCamera-v0", 3).single_observation_space.shape == (19 + 3 * 80 * 80,)
    assert make_vec_env("reciperl/NavSpikesLidar-v0", 3, options={"observation": "compact"}).single_observation_space.shape == (159,)


@pytest.mark.parametrize("obs,shapes", [("privileged", {}), ("lidar", {"lidar": (1, 36, 4)}),
                                        ("camera", {"camera": (3, 80, 80)})])
def test_obs_shapes_describe_the_image_blocks_of_obs_layout(obs, shapes):
    env = BatchedNav(3, obs=obs, config=FIXED)
    o = env.reset(seed=0)
    assert env.obs_shapes == shapes
    assert env.obs_layout["base"] == slice(0, 19) == slice(0, env.base_dim)
    assert max(sl.stop for sl in env.obs_layout.values()) == o.shape[1] == env.single_observation_space.shape[0]
    for name, shape in shapes.items():
        sl = env.obs_layout[name]
        assert sl.stop - sl.start == math.prod(shape) and sl.start == 19
        block = o[:, sl].reshape(3, *shape)  # what a policy encoder does
        view = env.lidar_view(o) if name == "lidar" else env.camera_view(o)
        assert torch.equal(view, block)
    if obs == "lidar":
        assert torch.equal(env.lidar_view(o).reshape(3, -1), env.lidar())
    if obs == "camera":
        assert torch.equal(env.camera_view(o), env.camera_image())
    if obs == "privileged":
        assert "spikes" in env.obs_layout and "lidar" not in env.obs_layout and "camera" not in env.obs_layout


def test_state_dict_round_trip_and_seed_determinism():
    a = BatchedNav(8, obs="lidar")
    a.reset(seed=2)
    act = torch.rand(60, 8, 4, generator=torch.Generator().manual_seed(0)) * 2 - 1
    for t in range(5):
        a.step(act[t])
    b = BatchedNav(8, obs="lidar")
    b.load_state_dict(a.state_dict())
    for t in range(5, 60):
        oa, ob = a.step(act[t])[0], b.step(act[t])[0]
        assert torch.equal(oa, ob)
    assert torch.equal(a.spike_xy, b.spike_xy)
    c, d = BatchedNav(8), BatchedNav(8)
    assert torch.equal(c.reset(seed=5), d.reset(seed=5))
    for t in range(30):
        assert torch.equal(c.step(act[t])[0], d.step(act[t])[0])
    assert not torch.equal(BatchedNav(8).reset(seed=6), BatchedNav(8).reset(seed=5))


def test_evaluation_runs_whole_episodes():
    env = BatchedNav(4)
    env.evaluation = True
    env.reset(seed=0)
    assert (env.steps == 0).all()


def test_ppo_smoke_on_privileged_navigation():
    res = reciperl.train("ppo", env="reciperl/NavSpikes-v0", steps=256 * 16 * 2, runs_dir=None, eval_episodes=2,
                         overrides=["rollout.num_envs=256", "rollout.steps_per_env=16"])
    assert math.isfinite(res.eval["mean_return"])


@pytest.mark.parametrize("full", [False, True])
def test_lidar_fast_path_equals_the_generic_cast(full):
    from reciperl.envs.drones.quaternion import yaw_from_quat
    from reciperl.envs.drones.raycast import cast_scene, yaw_rotate

    # default: terrain only (spikes and ground); full: also the ceiling and the target sphere
    c = NavConfig(randomize_episode_start=False, lidar_ceiling=full, lidar_target=full)
    env = BatchedNav(32, obs="lidar", config=c)
    env.reset(seed=3)
    env.state.pos[:, 0] = torch.linspace(-2.5, 2.5, 32)  # among the spikes
    dirs = yaw_rotate(env.ray_dirs, yaw_from_quat(env.state.quat))
    sph = (env.goal[:, None], torch.full((32, 1), 0.3)) if full else (None, None)
    ref = cast_scene(env.state.pos[:, None], dirs, 4.0, env.spike_xy, env.spike_r, (0.0, 2.0) if full else (0.0,), *sph)
    assert torch.allclose(env.lidar_distances(), ref, atol=2e-4)
    assert (ref < 4.0).float().mean() > 0.2


@pytest.mark.slow
def test_ppo_learns_above_a_random_policy_on_lidar_navigation():
    # short version of the nav-lidar-ppo run whose success rates are in BENCHMARKS.md
    res = reciperl.train("nav-lidar-ppo", env="reciperl/NavSpikesLidar-v0", steps=256 * 24 * 20, runs_dir=None,
                         eval_episodes=16, overrides=["rollout.num_envs=256"])
    random_ret = random_policy_return(BatchedNav(16, obs="lidar", config=FIXED))
    assert res.eval["mean_return"] > random_ret + 2.0, (res.eval["mean_return"], random_ret)


# ---------------------------------------------------------------------------------- speed paths
@pytest.mark.parametrize("observation", ["thesis", "compact"])
def test_step_reuses_one_spike_distance_for_collision_and_observation(observation):
    from reciperl.envs.drones.quaternion import quat_rotate, quat_rotate_inverse, yaw_from_quat

    env = BatchedNav(64, obs="privileged", config=replace(FIXED, observation=observation))
    env.reset(seed=0)
    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        obs = env.step(torch.rand(64, 4, generator=g) * 0.2 - 0.1 + torch.tensor([HOVER, 0, 0, 0]))[0]
    s = env.state  # (envs reset in the last step observe their fresh state: the same reference holds)
    # the reference: the pre-optimisation observation (quaternion rotations, vector_norm, sorted topk)
    if observation == "compact":
        goal_b = quat_rotate_inverse(s.quat, env.goal - s.pos)
        base = torch.cat((s.lin_vel_body(), s.ang_vel, s.projected_gravity(), goal_b, s.pos), -1)
    else:  # the thesis's eq. 4.2
        base = torch.cat((s.pos, s.quat, env.goal, s.lin_vel, quat_rotate(s.quat, s.ang_vel), s.projected_gravity()), -1)
    surf = torch.linalg.vector_norm(env.spike_xy - s.pos[:, None, :2], dim=-1) - env.spike_r
    idx = surf.topk(8, largest=False, sorted=True).indices
    rel = env.spike_xy.gather(1, idx[..., None].expand(-1, -1, 2)) - s.pos[:, None, :2]
    yaw = yaw_from_quat(s.quat)[:, None]
    bx = torch.cos(yaw) * rel[..., 0] + torch.sin(yaw) * rel[..., 1]
    by = -torch.sin(yaw) * rel[..., 0] + torch.cos(yaw) * rel[..., 1]
    ref = torch.cat((base, torch.stack((bx, by, env.spike_r.gather(1, idx)), -1).reshape(64, -1)), -1)
    torch.testing.assert_close(obs, ref, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(env._obs(), ref, rtol=1e-5, atol=1e-5)


def _assert_obs_close(b, a):
    # LiDAR ranges amplify round-off (grazing rays: t = (h − z) / d_z, near-tangent cylinders: √disc), so
    # the compiled kernels' float32 rounding moves them by up to ~1e-4 m where the state differs by ~1e-7
    torch.testing.assert_close(b[:, :BASE], a[:, :BASE], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(b[:, BASE:], a[:, BASE:], rtol=1e-5, atol=5e-4 if a.shape[1] == BASE + 144 else 1e-5)


def _assert_steps_close(a, b):
    (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) = a, b
    _assert_obs_close(ob, oa)
    torch.testing.assert_close(rb, ra, rtol=1e-5, atol=1e-6)
    assert torch.equal(ta, tb) and torch.equal(ua, ub) and bool(ia) == bool(ib)
    if ia:
        _assert_obs_close(ib["final_obs"], ia["final_obs"])
        assert torch.equal(ia["done"], ib["done"])
        return int(ia["done"].sum())
    return 0


@pytest.mark.slow
def test_compiled_step_matches_eager():
    # one torch.compile per observation mode (a few seconds to ~1 min cold each): 20 steps of compiled vs
    # eager, with a spike crash, a time-out and a floor crash (same-step resets); LiDAR and privileged observations
    n = 16
    for obs in ("privileged", "lidar"):
        eager = BatchedNav(n, obs=obs, config=FIXED)
        comp = BatchedNav(n, obs=obs, config=replace(FIXED, compile=True))
        eager.reset(seed=0)
        comp.reset(seed=0)
        g = torch.Generator().manual_seed(1)
        resets = 0
        for t in range(20):
            if t == 0:
                for e in (eager, comp):
                    e.steps[1] = e.max_episode_length - 4  # env 1 times out at t = 2
                    e.spike_xy[2, 0] = e.state.pos[2, :2] + torch.tensor([0.1, 0.0])  # env 2 hits a spike
                    e.spike_r[2, 0] = 0.05
            if t == 5:
                for e in (eager, comp):
                    e.state.pos[0, 2] = 0.05  # env 0 crashes into the floor
            a = torch.rand(n, 4, generator=g) * 0.2 - 0.1 + torch.tensor([HOVER, 0.0, 0.0, 0.0])
            resets += _assert_steps_close(eager.step(a), comp.step(a))
        assert resets >= 3, obs
        torch.testing.assert_close(comp.state.as_tensor(), eager.state.as_tensor(), rtol=1e-5, atol=1e-5)
        assert torch.equal(comp.spike_xy, eager.spike_xy) and torch.equal(comp.reached, eager.reached)
        # the pure step is one graph (no graph break)
        s = eager.state
        ex = torch._dynamo.explain(eager._step_core)(s.pos, s.lin_vel, s.quat, s.ang_vel, s.wrench, eager.goal,
                                                    eager.spike_xy, eager.spike_r, eager.reached, a)
        assert ex.graph_count == 1 and ex.graph_break_count == 0, obs


def test_progress_term_pays_the_distance_closed_by_hand():
    """``progress_reward_scale`` w: w (d(t−1) − d(t)) on the step, its own episode sum; off (the default) the
    reward is the six other terms' sum to the bit."""
    w = 10.0
    on, off = BatchedNav(2, config=replace(FIXED, progress_reward_scale=w)), BatchedNav(2, config=FIXED)
    for env in (on, off):
        env.reset(seed=0)
        _no_spikes(env)
        _place(env, (0.0, 0.0, 1.0), vel=(2.0, 0.0, 0.0))  # flying at 2 m/s along +x
        env.goal = torch.tensor([[3.0, 0.0, 1.0], [-3.0, 0.0, 1.0]])  # towards env 0's goal, away from env 1's
    before = torch.linalg.vector_norm(on.goal - on.state.pos, dim=-1)
    _, r_on, _, _, _ = on.step(_hover(2))
    _, r_off, _, _, _ = off.step(_hover(2))
    closed = before - torch.linalg.vector_norm(on.goal - on.state.pos, dim=-1)
    assert closed[0] > 0.03 and closed[1] < -0.03  # ≈ 2 m/s · 0.02 s
    torch.testing.assert_close(r_on - r_off, w * closed, atol=1e-5, rtol=1e-4)
    assert torch.equal(on.term_sums[:, TERMS.index("progress")], (w * closed).double())
    assert (off.term_sums[:, TERMS.index("progress")] == 0).all()
    with pytest.raises(ValueError, match="progress_reward_scale"):
        NavConfig(progress_reward_scale=-1.0)


def test_crash_penalty_curriculum_by_hand_and_across_a_resume():
    """``crash_penalty_final`` over ``crash_penalty_ramp_steps`` from ``crash_penalty_ramp_start``: linear in the env's
    own step count, applied on the crash step (reward and the crash term's sum), restored from ``state_dict``."""
    cfg = replace(FIXED, crash_penalty=-10.0, crash_penalty_final=-30.0, crash_penalty_ramp_start=4,
                  crash_penalty_ramp_steps=8)
    env = BatchedNav(2, config=cfg)
    assert [env.crash_penalty_at(t) for t in (0, 4, 8, 12, 100)] == [-10.0, -10.0, -20.0, -30.0, -30.0]
    env.reset(seed=0)
    for _ in range(3):  # 2 envs x 3 steps = 6 env steps
        env.step(_hover(2))
    assert env.env_steps == 6 and env.crash_penalty_at() == -15.0
    ref = BatchedNav(2, config=replace(cfg, crash_penalty_ramp_steps=0))  # the constant -10
    for e in (env, ref):
        e.reset(seed=0)
        _no_spikes(e)
        _place(e, (0.0, 0.0, 0.11), vel=(0.0, 0.0, -2.0))  # falling through z_min: a crash this step
    _, r, term, _, info = env.step(_hover(2))
    _, r_ref, term_ref, _, _ = ref.step(_hover(2))
    assert term.all() and term_ref.all()
    torch.testing.assert_close(r - r_ref, torch.full((2,), -5.0), atol=1e-5, rtol=0)  # -15 instead of -10
    assert info["episode_metrics"]["reward_terms/crash"].tolist() == [-15.0, -15.0]  # the episode's crash term
    sd = env.state_dict()
    again = BatchedNav(2, config=cfg)
    again.load_state_dict(sd)
    assert again.env_steps == 8 and again.crash_penalty_at() == -20.0
    old = {k: v for k, v in sd.items() if k != "env_steps"}  # a checkpoint from before the curriculum
    again.load_state_dict(old)
    assert again.env_steps == 0
    with pytest.raises(ValueError, match="crash_penalty_ramp_steps"):
        NavConfig(crash_penalty_ramp_steps=-1)


def test_env_state_saved_before_the_progress_term_loads():
    env = BatchedNav(2, config=FIXED)
    env.reset(seed=0)
    env.step(_hover(2))
    sd = env.state_dict()
    old = {**sd, "term_sums": sd["term_sums"][:, :6].clone()}  # a checkpoint of the six-term env
    again = BatchedNav(2, config=FIXED)
    again.load_state_dict(old)
    assert again.term_sums.shape == (2, len(TERMS))
    assert torch.equal(again.term_sums[:, :6], sd["term_sums"][:, :6]) and (again.term_sums[:, 6] == 0).all()
