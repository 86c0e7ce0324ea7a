"""Task A: terrain modes (per-episode, fixed, terrain seeds) and the LiDAR's sensed primitives and culling."""

import math
from dataclasses import replace

import pytest
import torch

from reciperl.envs.drones.dynamics import QuadrotorParams
from reciperl.envs.drones.nav import BatchedNav, NavConfig
from reciperl.envs.drones.quaternion import quat_from_yaw
from reciperl.envs.drones.raycast import (
    cast_scene,
    heading_rotate,
    ray_horizontal_plane,
    ray_vertical_cylinders_envs,
    yaw_rotate,
)

FIXED_START = NavConfig(randomize_episode_start=False)
TERRAIN = replace(FIXED_START, terrain="fixed")
HOVER = QuadrotorParams().hover_action


def _hover(n):
    a = torch.zeros(n, 4)
    a[:, 0] = HOVER
    return a


def _crash(env, i):
    env.state.pos[i, 2] = 0.05  # env i hits the ground on the next step


# ---------------------------------------------------------------------------------- terrain
def test_fixed_terrain_keeps_each_field_across_resets():
    env = BatchedNav(4, config=TERRAIN)
    field = env.spike_xy.clone(), env.spike_r.clone()
    env.reset(seed=0)
    start, goal = env.state.pos.clone(), env.goal.clone()
    assert torch.equal(env.spike_xy, field[0]) and torch.equal(env.spike_r, field[1])
    env.reset(seed=1)  # a reset with another seed: new starts and goals, the same fields
    assert torch.equal(env.spike_xy, field[0]) and not torch.equal(env.state.pos, start) and not torch.equal(env.goal, goal)
    for _ in range(2):  # same-step auto-resets keep them too, and restore a field changed in between
        env.spike_xy[0, 0] += 0.01
        _crash(env, 0)
        _, _, te, _, _ = env.step(_hover(4))
        assert te.tolist() == [True, False, False, False]
        assert torch.equal(env.spike_xy[0], field[0][0]) and torch.equal(env.spike_r, field[1])


def test_per_episode_terrain_changes_at_every_reset():
    env = BatchedNav(4, config=FIXED_START)
    env.reset(seed=0)
    before = env.spike_xy.clone()
    env.reset(seed=1)
    assert not torch.equal(env.spike_xy, before)


def test_terrain_seed_chooses_the_fields_and_env_i_does_not_depend_on_the_env_count():
    a, b = BatchedNav(8, config=TERRAIN), BatchedNav(8, config=TERRAIN)
    assert torch.equal(a.spike_xy, b.spike_xy) and torch.equal(a.spike_r, b.spike_r)
    other = BatchedNav(8, config=replace(TERRAIN, terrain_seed=1))
    assert not torch.equal(a.spike_xy, other.spike_xy)
    assert ((a.spike_xy - other.spike_xy).abs().amax(dim=(1, 2)) > 0.1).all()  # unseen: every env's field differs
    assert not torch.equal(a.spike_xy[0], a.spike_xy[1])  # a different field per env
    few = BatchedNav(3, config=TERRAIN)  # e.g. an evaluation copy with fewer envs: the first fields of training
    assert torch.equal(few.spike_xy, a.spike_xy[:3]) and torch.equal(few.spike_r, a.spike_r[:3])
    # the reset seed does not choose the terrain
    a.reset(seed=5)
    b.reset(seed=6)
    assert torch.equal(a.spike_xy, b.spike_xy)


@pytest.mark.parametrize("wide", [False, True])
def test_fixed_fields_keep_clear_of_every_start_and_goal(wide):
    cfg = replace(TERRAIN, spike_x=(-5.0, 5.0), spike_y=(-3.5, 3.5)) if wide else TERRAIN
    env = BatchedNav(256, config=cfg)
    parked = env.spike_xy[..., 0] > 100
    assert parked.float().mean() < 0.01
    assert (env.spike_r >= 0.05).all() and (env.spike_r <= 0.15).all()
    for seed in range(4):  # starts and goals are drawn per episode; every one keeps the clearance
        env.reset(seed=seed)
        for p in (env.state.pos, env.goal):
            gap = (env.spike_xy - p[:, None, :2]).norm(dim=-1) - env.spike_r
            assert (gap[~parked] >= 0.5).all()
    # the fields keep clear of the whole start and goal segments {±4} × [−2, 2], not just of one draw
    xy, r = env.spike_xy[~parked], env.spike_r[~parked]
    for x0 in (-4.0, 4.0):
        gap = torch.hypot(xy[:, 0] - x0, xy[:, 1] - xy[:, 1].clamp(-2.0, 2.0)) - r
        assert (gap >= 0.5).all()
        if wide:  # here the rule bites: spikes come right up to the band around the segment
            assert gap.min() < 0.6


def test_fixed_terrain_state_dict_resumes_exactly():
    a = BatchedNav(8, obs="lidar", config=replace(TERRAIN, randomize_episode_start=True))
    a.reset(seed=2)
    act = torch.rand(40, 8, 4, generator=torch.Generator().manual_seed(0)) * 2 - 1
    for t in range(5):
        a.step(act[t])
    sd = a.state_dict()
    assert torch.equal(sd["terrain_xy"], a.terrain_xy) and torch.equal(sd["terrain_r"], a.terrain_r)
    b = BatchedNav(8, obs="lidar", config=replace(TERRAIN, randomize_episode_start=True, terrain_seed=7))
    assert not torch.equal(b.terrain_xy, a.terrain_xy)
    b.load_state_dict(sd)  # the saved fields win over b's own terrain_seed
    assert torch.equal(b.terrain_xy, a.terrain_xy)
    resets = 0
    for t in range(5, 40):
        oa, _, _, _, ia = a.step(act[t])
        ob = b.step(act[t])[0]
        resets += int(ia["done"].sum()) if ia else 0
        assert torch.equal(oa, ob)
    assert resets > 0 and torch.equal(a.spike_xy, b.spike_xy) and torch.equal(b.spike_xy, a.terrain_xy)


# ---------------------------------------------------------------------------------- LiDAR
def _random_states(env, n, seed, x=(-5.0, 5.0)):
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 4, generator=g)
    pos = torch.stack((x[0] + (x[1] - x[0]) * u[:, 0], -3.5 + 7 * u[:, 1], 0.1 + 1.9 * u[:, 2]), -1)
    env.state = env.dyn.reset_state(n, pos=pos, quat=quat_from_yaw((2 * u[:, 3] - 1) * math.pi))


def _terrain_reference(env):
    """The unculled terrain-only cast: every spike, the ground plane; the same formulas as the fast path."""
    s = env.state
    t_h = ray_vertical_cylinders_envs(s.pos[:, :2], heading_rotate(env._ray_flat, *_heading(env)), env.spike_xy, env.spike_r)
    t = t_h[:, :, None] / env._cos_el
    t = torch.minimum(t, ray_horizontal_plane(s.pos[:, None, :], env._el_dirs, 0.0)[:, None, :])
    return t.reshape(env.num_envs, -1).clamp(max=env.cfg.lidar_range)


def _heading(env):
    from reciperl.envs.drones.dynamics import heading_cos_sin, rotation_matrix_t

    return heading_cos_sin(rotation_matrix_t(env.state.quat.t()))


def test_default_lidar_is_the_exact_unculled_terrain_cast():
    n = 300
    env = BatchedNav(n, obs="lidar", config=FIXED_START)
    near = BatchedNav(n, obs="lidar", config=replace(FIXED_START, lidar_cull="nearest"))
    env.reset(seed=0)
    wrong = 0
    for seed in range(2):
        _random_states(env, n, seed)
        ref = env._cast_lidar(env.state, env.goal, env.spike_xy, env.spike_r, _heading(env))  # every spike
        got = env.lidar_distances()
        assert torch.equal(got, ref)
        assert torch.equal(env._obs()[:, env.obs_layout["lidar"]], env.cfg.lidar_range - ref)
        # exactly the terrain-only reference (every spike and the ground, nothing else) ...
        assert torch.equal(got, _terrain_reference(env))
        # ... and, round-off apart (near-tangent rays amplify it), the generic 3-D cast of every ray against every
        # spike and the ground
        yaw = torch.atan2(_heading(env)[1], _heading(env)[0])
        generic = cast_scene(env.state.pos[:, None], yaw_rotate(env.ray_dirs, yaw), 4.0, env.spike_xy, env.spike_r, (0.0,))
        torch.testing.assert_close(got, generic, atol=1e-3, rtol=0)
        # the nearest-k option (12 of 20) is an approximation: some rays differ from the exact cast
        near.state, near.goal, near.spike_xy, near.spike_r = env.state, env.goal, env.spike_xy, env.spike_r
        wrong += int((near.lidar_distances() != ref).sum())
    assert 0 < wrong / (2 * n * 144) < 0.05


def test_step_observation_uses_the_exact_cast():
    env = BatchedNav(64, obs="lidar", config=FIXED_START)
    env.reset(seed=1)
    env.state.pos[:, 0] = torch.linspace(-2.5, 2.5, 64)
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        obs, _, _, _, info = env.step(torch.rand(64, 4, generator=g) * 0.2 - 0.1 + torch.tensor([HOVER, 0, 0, 0]))
    assert not info  # no reset: every env's observation is the post-step cast
    ref = env._cast_lidar(env.state, env.goal, env.spike_xy, env.spike_r, _heading(env))
    assert torch.equal(obs[:, env.obs_layout["lidar"]], env.cfg.lidar_range - ref)


def test_terrain_only_lidar_sees_no_ceiling_and_no_target():
    # no spikes; at z = 1.0 the ground is out of range (1 / sin 10° = 5.8 m), the ceiling z = 2 within it for
    # the +10° and +20° rays (5.8 m and 2.9 m: the +20° one), the target 1 m straight ahead
    def scene(cfg):
        env = BatchedNav(1, obs="lidar", config=cfg)
        env.reset(seed=0)
        env.spike_xy = torch.full_like(env.spike_xy, 1e3)
        env.state = env.dyn.reset_state(1, pos=torch.tensor([[0.0, 0.0, 1.0]]))
        env.goal = torch.tensor([[1.0, 0.0, 1.0]])
        return env.lidar_view(env._obs())[0, 0]  # [A, E]

    assert torch.equal(scene(FIXED_START), torch.zeros(36, 4))
    full = scene(replace(FIXED_START, lidar_ceiling=True, lidar_target=True))
    assert full[0, 1] == pytest.approx(4 - 0.7, abs=1e-5)  # the target sphere (radius 0.3) ahead, 0° ray
    assert torch.allclose(full[1:, 3], torch.full((35,), 4 - 1 / math.sin(math.radians(20))), atol=1e-5)  # ceiling
    ceiling_only = scene(replace(FIXED_START, lidar_ceiling=True))
    assert torch.equal(ceiling_only[:, :3], torch.zeros(36, 3)) and (ceiling_only[:, 3] > 0).all()
    # random states among the spikes, just under the ceiling and next to the target: every ray reads exactly its
    # spikes-and-ground value, i.e. none reports the ceiling or the target
    n = 256
    env = BatchedNav(n, obs="lidar", config=FIXED_START)
    env.reset(seed=3)
    _random_states(env, n, 7, x=(-2.5, 2.5))
    env.state.pos[:, 2] = 1.95  # just under the ceiling: a ceiling plane would light every up ray
    env.goal = env.state.pos + torch.tensor([0.5, 0.0, 0.0])  # the target next to every drone
    assert torch.equal(env.lidar_distances(), _terrain_reference(env))


def test_thesis_goal_observation_adds_the_body_frame_goal_of_the_compact_one():
    from reciperl.envs.drones.nav import BatchedNav, NavConfig

    a = BatchedNav(4, obs="lidar", config=NavConfig(observation="thesis_goal"))
    b = BatchedNav(4, obs="lidar", config=NavConfig(observation="compact"))
    t = BatchedNav(4, obs="lidar", config=NavConfig(observation="thesis"))
    oa, ob, ot = a.reset(seed=2), b.reset(seed=2), t.reset(seed=2)
    act = torch.randn(20, 4, 4, generator=torch.Generator().manual_seed(0)).clamp(-1, 1)
    for k in range(20):
        oa, ob, ot = a.step(act[k])[0], b.step(act[k])[0], t.step(act[k])[0]
    assert oa.shape[1] == ot.shape[1] + 3
    assert torch.equal(oa[:, :19], ot[:, :19])  # eq. 4.2's block unchanged
    assert torch.allclose(oa[:, a.obs_layout["goal_b"]], ob[:, b.obs_layout["goal_b"]], atol=1e-6)
