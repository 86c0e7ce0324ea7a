"""Task A's camera: layout, a float64 reference renderer, pinhole geometry, fog, target, yaw, roll, API."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import reciperl  # noqa: F401  (registers the ids)
from reciperl.envs.drones.camera import _cylinders_first_chunked, pinhole_directions, to_uint8
from reciperl.envs.drones.nav import BASE, BatchedNav, NavConfig
from reciperl.envs.drones.quaternion import quat_from_axis_angle, quat_from_yaw, quat_mul
from reciperl.envs.drones.raycast import ray_vertical_cylinders_first

FIXED = NavConfig(randomize_episode_start=False)
W = H = 80
F = 40.0  # (W/2) / tan(45°)
FAR = (-1e3, 0.0, 1.0)  # a target out of sight


def _scene(spikes=(), target=FAR, pos=(0.0, 0.0, 1.0), yaw=0.0, quat=None, cfg=FIXED, n=1):
    """A camera env with the given spikes ``[(x, y, r), ...]`` (the others parked far away)."""
    env = BatchedNav(n, obs="camera", config=cfg)
    env.reset(seed=0)
    # only these spikes (parked ones would still show without fog)
    env.spike_xy = torch.tensor([[x, y] for x, y, _ in spikes], dtype=torch.float32).reshape(1, -1, 2).repeat(n, 1, 1)
    env.spike_r = torch.tensor([r for _, _, r in spikes], dtype=torch.float32).reshape(1, -1).repeat(n, 1)
    env.goal = torch.tensor(target, dtype=torch.float32).expand(n, 3).clone()
    q = quat_from_yaw(torch.full((n,), yaw)) if quat is None else quat.expand(n, 4)
    env.state = env.dyn.reset_state(n, pos=torch.tensor(pos, dtype=torch.float32).expand(n, 3), quat=q)
    return env


def _img(env):
    return env.camera_image()[0]  # [3, H, W]


def _reference(cfg, pos, yaw, spikes, target):
    """Float64 numpy renderer of a level camera, pixel by pixel as the module docstring defines it."""
    f = (cfg.camera_width / 2) / math.tan(math.radians(cfg.camera_hfov) / 2)
    u = np.arange(cfg.camera_width) + 0.5 - cfg.camera_width / 2
    v = np.arange(cfg.camera_height) + 0.5 - cfg.camera_height / 2
    uu, vv = np.meshgrid(u, v)
    d = np.stack((np.full_like(uu, f), -uu, -vv))
    d /= np.linalg.norm(d, axis=0)
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.stack((c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]))  # [3, H, W] world rays
    p = np.asarray(pos, float)[:, None, None]
    light = np.asarray(cfg.camera_light, float)
    light /= np.linalg.norm(light)
    a = cfg.camera_ambient

    def lam(ndotl):
        return a + (1 - a) * np.maximum(ndotl, 0.0)

    t = np.full(uu.shape, np.inf)
    surf = np.zeros((3,) + uu.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = np.where(d[2] < 0, -p[2] / d[2], np.inf)
        hit = p + np.where(np.isfinite(tg), tg, 0) * d
        cell = (np.floor(hit[0] / cfg.camera_checker) + np.floor(hit[1] / cfg.camera_checker)) % 2
        g0, g1 = (np.asarray(x, float)[:, None, None] for x in cfg.camera_ground_rgb)
        surf = np.where(np.isfinite(tg), lam(light[2]) * np.where(cell == 1, g1, g0), surf)
        t = np.minimum(t, tg)
        for x, y, r in spikes:
            ox, oy = p[0, 0, 0] - x, p[1, 0, 0] - y
            qa = d[0] ** 2 + d[1] ** 2
            qb = ox * d[0] + oy * d[1]
            qc = ox * ox + oy * oy - r * r
            disc = qb * qb - qa * qc
            ts = (-qb - np.sqrt(np.maximum(disc, 0))) / qa
            ok = (disc >= 0) & (ts >= 0) & (ts < t)
            n = ((p[0] + ts * d[0] - x) / r, (p[1] + ts * d[1] - y) / r)
            col = np.asarray(cfg.camera_spike_rgb, float)[:, None, None] * lam(n[0] * light[0] + n[1] * light[1])
            surf = np.where(ok, col, surf)
            t = np.where(ok, ts, t)
        oc = p - np.asarray(target, float)[:, None, None]
        qb = (oc * d).sum(0)
        qc = (oc ** 2).sum(0) - cfg.success_radius ** 2
        disc = qb * qb - qc
        ts = -qb - np.sqrt(np.maximum(disc, 0))
        ok = (disc >= 0) & (ts >= 0) & (ts < t)
        nrm = (oc + ts * d) / cfg.success_radius
        col = np.asarray(cfg.camera_target_rgb, float)[:, None, None] * lam((nrm * light[:, None, None]).sum(0))
        surf = np.where(ok, col, surf)
        t = np.where(ok, ts, t)
    hor, zen = (np.asarray(x, float)[:, None, None] for x in cfg.camera_sky_rgb)
    sky = hor + np.clip(d[2], 0, 1) * (zen - hor)
    fog = np.exp(-t / cfg.camera_fog_distance)
    return sky + fog * (np.where(np.isfinite(t), surf, 0) - sky)


def _hit_columns(with_spike, without, row):
    return np.nonzero((with_spike[:, row] - without[:, row]).abs().amax(0).numpy() > 1e-4)[0]


def test_shapes_dtype_range_and_views():
    env = BatchedNav(4, obs="camera", config=FIXED)
    o = env.reset(seed=0)
    assert o.shape == (4, BASE + 3 * H * W) == (4, env.single_observation_space.shape[0]) and o.dtype == torch.float32
    img = o[:, BASE:]
    assert ((img >= 0) & (img <= 1)).all() and img.std() > 0.05
    assert env.single_observation_space.contains(o[0].numpy())
    assert env.obs_shapes == {"camera": (3, H, W)} and env.obs_layout["camera"] == slice(BASE, BASE + 3 * H * W)
    view = env.camera_view(o)
    assert view.shape == (4, 3, H, W) and torch.equal(view, env.camera_image())
    assert torch.equal(view.reshape(4, -1), img)  # channel-first flat: element c·H·W + i·W + j
    assert view[1, 2, 5, 7] == o[1, BASE + 2 * H * W + 5 * W + 7]
    rgb = env.camera_rgb(2)
    assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8
    assert np.array_equal(rgb, (view[2].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
    assert torch.equal(to_uint8(torch.tensor([0.0, 0.5, 1.0])), torch.tensor([0, 128, 255], dtype=torch.uint8))
    assert BatchedNav(1, obs="lidar").camera_rgb(0).shape == (H, W, 3)  # any mode can show its camera


def test_pinhole_directions_convention():
    d = pinhole_directions(W, H, 90.0)
    assert d.shape == (H, W, 3) and torch.allclose(d.norm(dim=-1), torch.ones(H, W, dtype=torch.float64))
    assert (d[..., 0] > 0).all()  # all ahead (body +x)
    assert d[0, 0, 1] > 0 and d[0, -1, 1] < 0  # column 0 is the left (body +y)
    assert d[0, 0, 2] > 0 and d[-1, 0, 2] < 0  # row 0 is the top (body +z)
    # the outermost pixel centres sit half a pixel inside the 90° field of view
    assert math.degrees(math.atan2(d[40, 0, 1], d[40, 0, 0])) == pytest.approx(math.degrees(math.atan(39.5 / 40)))


@pytest.mark.parametrize("stabilised", [True, False])
def test_matches_the_float64_reference_renderer(stabilised):
    cfg = NavConfig(randomize_episode_start=False, camera_stabilised=stabilised)
    spikes = [(1.5, 0.2, 0.15), (2.5, -0.6, 0.1), (0.8, 0.9, 0.08), (4.0, 1.2, 0.12)]
    target, pos, yaw = (2.2, -0.2, 1.2), (0.1, -0.1, 0.9), 0.15
    env = _scene(spikes, target, pos, yaw, cfg=cfg)
    got = _img(env).double().numpy()
    ref = _reference(cfg, pos, yaw, spikes, target)
    diff = np.abs(got - ref)
    # float32 vs float64: only pixels within ~1e-6 of a silhouette or checker edge may flip
    assert (diff > 1e-4).mean() < 1e-3 and np.median(diff) < 1e-6
    # the scene is really all there: spike, target, ground and sky colours
    r, g, b = ref
    assert (r > 2 * g).sum() > 50  # the target (red)
    assert ((g > b) & (g > r)).sum() > 1000  # the ground (green)
    assert (b > r + 0.05).sum() > 500  # the sky (blue)


def test_spike_ahead_column_rows_and_sky():
    env = _scene([(2.0, 0.0, 0.15)])
    img, bare = _img(env), _img(_scene([]))
    sky = torch.tensor(FIXED.camera_sky_rgb[0])[:, None]
    centre = img[:, :, 40]  # [3, H]
    # a spike is infinitely tall: the centre column is spike down to where the ground comes nearer,
    # at v = z·f/(d − r) = 1·40/1.85 pixels below the axis (row 61); ground below
    spike_rows = (centre - bare[:, :, 40]).abs().amax(0) > 1e-4
    assert spike_rows[:62].all() and not spike_rows[62:].any()
    g, b = bare[1, 62:, 40], bare[2, 62:, 40]
    assert (g > b).all()  # ground below
    # far left, top rows: the level sky gradient, bluer upwards; bottom rows: ground
    top = img[:, :10, 0]
    assert (top[2] > top[0]).all() and (top[0, 1:] > top[0, :-1]).all()  # red grows downwards
    assert (img[1, 60:, 0] > img[2, 60:, 0]).all()
    # just above the horizon the sky is (nearly) the horizon colour
    assert torch.allclose(img[:, 39, 0:1], sky, atol=0.01)
    # a spike lit at its sunlit side is brighter than its far side (light from −x, +y, above)
    lit = _img(_scene([(2.0, 0.0, 0.15)], yaw=0.0))[:, 20, 40].sum()
    dark = _img(_scene([(-2.0, 0.0, 0.15)], yaw=math.pi))[:, 20, 40].sum()
    assert lit > dark + 0.1


@pytest.mark.parametrize("dist,r", [(1.0, 0.15), (2.0, 0.1), (3.0, 0.15), (1.5, 0.05)])
def test_apparent_width_follows_the_pinhole_formula(dist, r):
    # silhouette tangents at u = ±f·r / √(d² − r²): the pixel centres inside that interval are hit
    bare = _img(_scene([]))
    cols = _hit_columns(_img(_scene([(dist, 0.0, r)])), bare, row=20)
    half = F * r / math.sqrt(dist * dist - r * r)
    u = np.arange(W) + 0.5 - W / 2
    assert np.array_equal(cols, np.nonzero(np.abs(u) < half)[0])
    assert abs(len(cols) - 2 * half) <= 1.0
    # off-axis (left, at azimuth 20°): columns around the pinhole projection j = W/2 − f·tan(20°) − ½
    az = math.radians(20)
    cols = _hit_columns(_img(_scene([(dist * math.cos(az), dist * math.sin(az), r)])), bare, row=20)
    assert cols.mean() == pytest.approx(W / 2 - F * math.tan(az) - 0.5, abs=1.0)


def test_fog_fades_towards_the_sky_with_distance():
    # radius ∝ distance: the same apparent size and the same normal at every pixel, only the fog differs
    sky = _img(_scene([]))[:, 30, 40]
    prev = None
    for dist in (0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0):
        px = _img(_scene([(dist, 0.0, 0.05 * dist)]))[:, 30, 40]
        gap = px - sky
        if prev is not None:
            assert (gap.abs() < prev.abs()).all() and (gap * prev > 0).all()  # each channel monotone towards the sky
        prev = gap
    assert prev.abs().max() < 0.01  # 32 m: almost sky
    # without fog the same picture at every distance
    nofog = NavConfig(randomize_episode_start=False, camera_fog_distance=1e9)
    near, far = (_img(_scene([(d_, 0.0, 0.05 * d_)], cfg=nofog))[:, 30, 40] for d_ in (2.0, 8.0))
    assert torch.allclose(near, far, atol=1e-4)


def test_target_sphere_appears_ahead_and_is_occluded_by_a_spike():
    bare = _img(_scene([]))
    img = _img(_scene([], target=(2.0, 0.0, 1.0)))
    r, g, b = img[:, 38:42, 38:42]
    assert (r > 1.5 * g).all() and (r > 1.5 * b).all()  # target colour in the centre
    changed = (img - bare).abs().amax(0) > 1e-4
    half = F * 0.3 / math.sqrt(4.0 - 0.09)  # success_radius 0.3 at 2 m
    assert abs(int(changed[39].sum()) - 2 * half) <= 1.0
    assert abs(int(changed[:, 39].sum()) - 2 * half) <= 1.0
    assert abs(int(changed.sum()) - math.pi * half * half) < 2 * math.pi * half  # a disc
    # a spike in front hides its centre
    hidden = _img(_scene([(1.0, 0.0, 0.1)], target=(2.0, 0.0, 1.0)))
    assert torch.allclose(hidden[:, 39:41, 39:41], _img(_scene([(1.0, 0.0, 0.1)]))[:, 39:41, 39:41])
    # behind the camera: not drawn
    assert torch.equal(_img(_scene([], target=(-2.0, 0.0, 1.0))), bare)


def test_yaw_turns_the_picture_column_zero_is_the_left():
    bare = _img(_scene([]))
    d, az = 2.0, math.radians(40)
    spike = [(d * math.cos(az), d * math.sin(az), 0.1)]  # 40° to the left of +x
    left = _hit_columns(_img(_scene(spike, yaw=0.0)), bare, 20)
    centre = _hit_columns(_img(_scene(spike, yaw=az)), bare, 20)
    right = _hit_columns(_img(_scene(spike, yaw=2 * az)), bare, 20)
    assert 0 < left.min() and left.max() < 12  # left edge region
    assert 39 in centre and 40 in centre and abs(centre.mean() - 39.5) < 0.01
    assert right.min() > 68 and right.max() < W - 1
    # a spike 90° to the left (world +y) is out of view, then straight ahead once the drone yaws by +90°
    side = [(0.0, d, 0.1)]
    assert torch.equal(_img(_scene(side, yaw=0.0)), bare)
    ahead = _hit_columns(_img(_scene(side, yaw=math.pi / 2)), bare, 20)
    assert abs(ahead.mean() - 39.5) < 0.01
    assert np.array_equal(ahead, _hit_columns(_img(_scene([(d, 0.0, 0.1)])), bare, 20))


def test_stabilised_and_rigid_agree_when_level():
    kw = dict(randomize_episode_start=False)
    a = BatchedNav(8, obs="camera", config=NavConfig(**kw))
    b = BatchedNav(8, obs="camera", config=NavConfig(camera_stabilised=False, **kw))
    a.reset(seed=3)
    b.reset(seed=3)
    for e in (a, b):  # among the spikes, level (reset poses are level), random headings
        e.state.pos[:, 0] = torch.linspace(-2.5, 2.5, 8)
        e.state.pos[:, 2] = torch.linspace(0.2, 1.9, 8)
    ia, ib = a.camera_image(), b.camera_image()
    diff = (ia - ib).abs()
    assert (diff > 1e-4).float().mean() < 1e-3 and diff.median() < 1e-6
    # with roll and pitch they differ, and the stabilised image ignores them (q = q_yaw ⊗ q_pitch ⊗ q_roll
    # keeps the ZYX yaw)
    pitch = quat_from_axis_angle(torch.tensor([[0.0, 1.0, 0.0]]), torch.tensor([0.2]))
    roll = quat_from_axis_angle(torch.tensor([[1.0, 0.0, 0.0]]), torch.tensor([-0.3]))
    for e in (a, b):
        e.state.quat[:] = quat_mul(quat_mul(e.state.quat, pitch), roll)
    still = (a.camera_image() - ia).abs()  # up to the yaw's float32 round-off (~2e-7 rad)
    assert still.amax() < 1e-3 and (still > 1e-4).float().mean() < 1e-3
    assert (b.camera_image() - ia).abs().amax() > 0.2


@pytest.mark.parametrize("roll_deg", [20.0, -10.0])
def test_rigid_roll_tilts_the_horizon(roll_deg):
    cfg = NavConfig(randomize_episode_start=False, camera_stabilised=False, camera_fog_distance=1e9)
    roll = math.radians(roll_deg)
    q = quat_from_axis_angle(torch.tensor([1.0, 0.0, 0.0]), torch.tensor(roll))  # + : left (body +y) side up
    img = _img(_scene([], quat=q, cfg=cfg))
    ground = img[1] > img[2]  # no fog: ground green, sky blue
    first = ground.to(torch.int8).argmax(0).numpy()  # first ground row per column
    # a ray sees the ground iff its world z < 0, i.e. v > −u·tan(roll): the horizon runs through the
    # centre with slope tan(roll), lower on the left for a positive roll
    u = np.arange(W) + 0.5 - W / 2
    v = np.arange(H) + 0.5 - H / 2
    expect = np.array([np.argmax(v > -uj * math.tan(roll)) for uj in u])
    assert np.abs(first - expect).max() <= 1
    assert (first[0] > first[-1]) == (roll_deg > 0)
    level = _img(_scene([], cfg=NavConfig(randomize_episode_start=False, camera_fog_distance=1e9)))
    assert ((level[1] > level[2]).to(torch.int8).argmax(0) == H // 2).all()
    # the stabilised camera keeps the horizon level under the same roll
    stab = _img(_scene([], quat=q, cfg=NavConfig(randomize_episode_start=False, camera_fog_distance=1e9)))
    assert torch.equal(stab, level)


def test_rigid_cylinder_cast_equals_the_generic_one():
    g = torch.Generator().manual_seed(0)
    pos = torch.rand(5, 3, generator=g) * 2
    dirs = torch.randn(5, 300, 3, generator=g)
    dirs[:, :3] = torch.tensor([0.0, 0.0, 1.0])  # vertical rays never hit from outside
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    centres = torch.rand(5, 7, 2, generator=g) * 4 - 1
    radii = torch.rand(5, 7, generator=g) * 0.3 + 0.05
    centres[4, 2] = pos[4, :2] + 0.01  # env 4 starts inside a spike
    t, i = _cylinders_first_chunked(pos, dirs, centres, radii, chunk_elems=700)  # several chunks
    rt, ri = ray_vertical_cylinders_first(pos[:, None], dirs, centres, radii)
    hit = torch.isfinite(rt)
    assert torch.equal(torch.isfinite(t), hit) and hit.float().mean() > 0.2
    assert torch.allclose(t[hit], rt[hit], rtol=1e-5, atol=1e-5) and torch.equal(i[hit], ri[hit])
    assert (t[4] == 0).all() and (i[4] == 2).all()


@pytest.mark.parametrize("stabilised", [True, False])
def test_inside_a_spike_or_below_the_ground_stays_in_range(stabilised):
    cfg = NavConfig(randomize_episode_start=False, camera_stabilised=stabilised)
    for pos in ((2.0, 0.0, 1.0), (0.0, 0.0, -0.05)):
        img = _img(_scene([(2.0, 0.0, 0.15)], pos=pos, cfg=cfg))
        assert torch.isfinite(img).all() and (img >= 0).all() and (img <= 1).all()


def test_single_env_view_check_env_and_side_by_side_render():
    from gymnasium.utils.env_checker import check_env

    e = gym.make("reciperl/NavSpikesCamera-v0", render_mode="rgb_array")
    check_env(e.unwrapped, skip_render_check=True)
    obs, _ = e.reset(seed=0)
    assert obs.shape == (BASE + 3 * H * W,) and obs.dtype == np.float32
    frame = e.render()
    lidar = gym.make("reciperl/NavSpikesLidar-v0", render_mode="rgb_array")
    lidar.reset(seed=0)
    top = lidar.render()
    assert frame.dtype == np.uint8 and frame.shape[0] == top.shape[0] and frame.shape[1] > top.shape[1] + W
    # the right-hand panel is the camera image, scaled up
    cam = e.unwrapped.vec.camera_rgb(0)
    k = top.shape[0] // H
    pad = (top.shape[0] - k * H) // 2
    assert np.array_equal(frame[pad : pad + k * H : k, -k * W :: k], cam)


def test_registry_seed_determinism_and_state_dict():
    from reciperl.envs.registry import make_vec_env

    v = make_vec_env("reciperl/NavSpikesCamera-v0", 2)
    assert v.obs_mode == "camera" and v.single_observation_space.shape == (BASE + 3 * H * W,)
    assert v.env_id == "reciperl/NavSpikesCamera-v0"
    act = torch.rand(12, 4, 4, generator=torch.Generator().manual_seed(0)) * 2 - 1
    a, b = BatchedNav(4, obs="camera"), BatchedNav(4, obs="camera")
    assert torch.equal(a.reset(seed=5), b.reset(seed=5))
    for t in range(6):
        assert torch.equal(a.step(act[t])[0], b.step(act[t])[0])
    c = BatchedNav(4, obs="camera")
    c.load_state_dict(a.state_dict())
    for t in range(6, 12):
        oa, _, _, _, ia = a.step(act[t])
        assert torch.equal(oa, c.step(act[t])[0])
    assert not torch.equal(BatchedNav(4, obs="camera").reset(seed=6), BatchedNav(4, obs="camera").reset(seed=5))


def test_auto_reset_renders_fresh_images_and_keeps_the_final_one():
    env = BatchedNav(3, obs="camera", config=FIXED)
    env.reset(seed=0)
    env.state.pos[1, 2] = 0.05  # env 1 crashes on this step
    hover = torch.zeros(3, 4)
    hover[:, 0] = env.params.hover_action
    obs, _, te, _, info = env.step(hover)
    assert te.tolist() == [False, True, False]
    assert torch.equal(obs[[0, 2]], info["final_obs"][[0, 2]]) and not torch.equal(obs[1], info["final_obs"][1])
    assert torch.equal(env.camera_view(obs), env.camera_image())  # the reset env's image is its new scene's
