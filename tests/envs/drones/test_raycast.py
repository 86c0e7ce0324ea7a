"""Analytic ray casting (cylinders, planes, spheres, culling) against brute-force ray marching."""

import math

import torch

from reciperl.envs.drones.raycast import (
    cast_scene,
    cylinder_entry_distances,
    lidar_directions,
    nearest_k_spikes,
    ray_horizontal_plane,
    ray_spheres,
    ray_vertical_cylinders,
    ray_vertical_cylinders_first,
    yaw_rotate,
)

STEP = 2e-3
MAX = 5.0


def _march(origins, dirs, inside):
    """First march distance where ``inside(points [..., R, T, 3]) -> [..., R, T]`` holds, else inf."""
    ts = torch.arange(0.0, MAX, STEP, dtype=torch.float64)
    pts = origins[..., :, None, :] + ts[:, None] * dirs[..., :, None, :]
    ins = inside(pts)
    first = torch.argmax(ins.to(torch.int8), -1)
    return torch.where(ins.any(-1), ts[first], math.inf)


def _rand_dirs(g, *shape):
    d = torch.randn(*shape, 3, generator=g, dtype=torch.float64)
    return d / d.norm(dim=-1, keepdim=True)


def _agree(t, ref):
    hit = torch.isfinite(ref)
    assert torch.equal(torch.isfinite(t), hit) or (t[~hit & torch.isfinite(t)] > MAX - 0.01).all()
    assert (t[hit] - ref[hit]).abs().max() <= STEP + 1e-9
    return int(hit.sum())


def test_cylinders_match_ray_marching():
    g = torch.Generator().manual_seed(0)
    n, r_, p = 4, 64, 6
    origins = torch.zeros(n, 1, 3, dtype=torch.float64)
    origins[..., 2] = 1.0
    dirs = _rand_dirs(g, n, r_)
    centres = (torch.rand(n, p, 2, generator=g, dtype=torch.float64) * 2 - 1) * 3
    centres = torch.where(centres.norm(dim=-1, keepdim=True) < 0.5, centres + 1.0, centres)  # origin outside
    radii = 0.05 + 0.3 * torch.rand(n, p, generator=g, dtype=torch.float64)
    t = ray_vertical_cylinders(origins, dirs, centres, radii)
    assert t.shape == (n, r_)

    def inside(x):
        d = (x[..., None, :2] - centres[:, None, None, :, :]).norm(dim=-1)
        return (d < radii[:, None, None, :]).any(-1)

    assert _agree(t, _march(origins, dirs, inside)) > 20


def test_cylinder_from_inside_and_vertical_ray():
    o = torch.tensor([[[0.0, 0.0, 1.0]]])
    c = torch.tensor([[[0.05, 0.0], [3.0, 0.0]]])
    r = torch.tensor([[0.1, 0.1]])
    d = torch.tensor([[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]])
    t = ray_vertical_cylinders(o, d, c, r)
    assert torch.equal(t, torch.zeros(1, 2))  # inside the first spike: 0 both ways
    t = ray_vertical_cylinders(o, d, c[:, 1:], r[:, 1:])
    assert math.isinf(t[0, 0]) and abs(float(t[0, 1]) - 2.9) < 1e-5


def test_planes_match_ray_marching():
    g = torch.Generator().manual_seed(1)
    origins = torch.rand(3, 1, 3, generator=g, dtype=torch.float64)
    origins[..., 2] = 0.2 + 1.6 * origins[..., 2]
    dirs = _rand_dirs(g, 3, 50)
    t = torch.minimum(ray_horizontal_plane(origins, dirs, 0.0), ray_horizontal_plane(origins, dirs, 2.0))
    ref = _march(origins, dirs, lambda x: (x[..., 2] <= 0.0) | (x[..., 2] >= 2.0))
    assert _agree(t, ref) > 20
    # parallel ray: no hit
    assert math.isinf(ray_horizontal_plane(torch.zeros(1, 3), torch.tensor([[1.0, 0.0, 0.0]]), 1.0)[0])


def test_spheres_match_ray_marching():
    g = torch.Generator().manual_seed(2)
    origins = torch.zeros(2, 1, 3, dtype=torch.float64)
    dirs = _rand_dirs(g, 2, 200)
    centres = (torch.rand(2, 5, 3, generator=g, dtype=torch.float64) * 2 - 1) * 2.5
    centres = torch.where(centres.norm(dim=-1, keepdim=True) < 1.0, centres * 2, centres)
    radii = 0.3 + 0.4 * torch.rand(2, 5, generator=g, dtype=torch.float64)
    t = ray_spheres(origins, dirs, centres, radii)

    def inside(x):
        return ((x[..., None, :] - centres[:, None, None]).norm(dim=-1) < radii[:, None, None]).any(-1)

    assert _agree(t, _march(origins, dirs, inside)) > 10


def test_cast_scene_takes_the_nearest_and_clips_to_range():
    o = torch.tensor([[[0.0, 0.0, 1.0]]])
    d = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]])
    t = cast_scene(o, d, 4.0, torch.tensor([[[2.0, 0.0], [1.0, 0.0]]]), torch.tensor([[0.1, 0.2]]), planes=(0.0, 2.0),
                   sph_centres=torch.tensor([[[0.0, 2.0, 1.0]]]), sph_radii=torch.tensor([[0.5]]))
    assert torch.allclose(t, torch.tensor([[0.8, 1.5, 1.0]]))
    t = cast_scene(o, d[:, :2], 4.0)
    assert torch.equal(t, torch.full((1, 2), 4.0))


def test_culling_keeps_the_nearest_by_surface_distance():
    g = torch.Generator().manual_seed(3)
    pos = torch.rand(16, 2, generator=g)
    c = torch.rand(16, 20, 2, generator=g) * 6 - 3
    r = torch.rand(16, 20, generator=g) * 0.1 + 0.05
    kc, kr = nearest_k_spikes(pos, c, r, 5)
    assert kc.shape == (16, 5, 2) and kr.shape == (16, 5)
    surf = (c - pos[:, None]).norm(dim=-1) - r
    ref = surf.sort(-1).values[:, :5]
    assert torch.allclose((kc - pos[:, None]).norm(dim=-1) - kr, ref)
    # with enough k the culled cast equals the full one for rays that hit a kept spike
    o = torch.cat((pos, torch.ones(16, 1)), -1)[:, None]
    dirs = yaw_rotate(lidar_directions(range(0, 360, 10), (0.0,)).reshape(-1, 3), torch.zeros(16))
    full = ray_vertical_cylinders(o, dirs, c, r)
    culled = ray_vertical_cylinders(o, dirs, kc, kr)
    near = culled <= ref[:, -1:]
    assert torch.allclose(full[near], culled[near])


def test_lidar_directions_order_and_convention():
    d = lidar_directions(range(0, 360, 10), (-10.0, 0.0, 10.0, 20.0))
    assert d.shape == (36, 4, 3)
    assert torch.allclose(d.norm(dim=-1), torch.ones(36, 4))
    assert torch.allclose(d[0, 1], torch.tensor([1.0, 0.0, 0.0]))  # azimuth 0, elevation 0: ahead
    assert torch.allclose(d[9, 1], torch.tensor([0.0, 1.0, 0.0]), atol=1e-6)  # 90°: left (+y)
    assert d[0, 0, 2] < 0 < d[0, 3, 2]  # −10° down, +20° up
    w = yaw_rotate(d.reshape(-1, 3), torch.tensor([math.pi / 2]))
    assert torch.allclose(w[0, 1], torch.tensor([0.0, 1.0, 0.0]), atol=1e-6)  # heading +y: ahead is +y


def test_cylinders_first_reports_which_cylinder_and_matches_the_plain_cast():
    g = torch.Generator().manual_seed(4)
    origins = torch.rand(3, 1, 3, generator=g) * 2
    dirs = _rand_dirs(g, 3, 100).float()
    centres = torch.rand(3, 6, 2, generator=g) * 6 - 3
    radii = 0.1 + 0.3 * torch.rand(3, 6, generator=g)
    per = cylinder_entry_distances(origins, dirs, centres, radii)
    assert per.shape == (3, 100, 6)
    for k in range(6):  # column k is the cast against cylinder k alone
        assert torch.equal(per[..., k], ray_vertical_cylinders(origins, dirs, centres[:, k : k + 1], radii[:, k : k + 1]))
    t, idx = ray_vertical_cylinders_first(origins, dirs, centres, radii)
    assert torch.equal(t, ray_vertical_cylinders(origins, dirs, centres, radii))
    hit = torch.isfinite(t)
    assert hit.float().mean() > 0.2 and idx.dtype == torch.long
    assert torch.equal(per.gather(-1, idx[..., None])[..., 0][hit], t[hit])
    # no cylinders at all: every ray misses
    t0, i0 = ray_vertical_cylinders_first(origins, dirs, centres[:, :0], radii[:, :0])
    assert torch.isinf(t0).all() and t0.shape == (3, 100) and (i0 == 0).all()


# --------------------------------------------------------------------------- nearest spikes (speed paths)
def _tied(g, n=256, m=20):
    d = (torch.rand(n, m, generator=g) * 4).round()  # many exact ties
    d[::7, 3] = float("nan")
    d[::11] = float("nan")  # whole rows NaN (a non-finite drone)
    d[::13, 5] = float("inf")
    d[::17, 2] = -float("nan")
    d[::19, 4], d[::19, 6] = -0.0, 0.0
    d[::23, 1] = -float("inf")
    return d


def _compiling(monkeypatch):
    """Run the ``torch.compile`` branch of ``nearest_k_indices`` eagerly (its logic, without compiling)."""
    monkeypatch.setattr(torch.compiler, "is_compiling", lambda: True)


def test_nearest_k_indices_equals_topk_on_distinct_values(monkeypatch):
    from reciperl.envs.drones.raycast import nearest_k_indices

    g = torch.Generator().manual_seed(5)
    d = torch.rand(512, 20, generator=g) * 6 - 1
    for k in (1, 8, 12, 20):
        ref = d.topk(k, dim=-1, largest=False, sorted=True).indices
        assert torch.equal(nearest_k_indices(d, k), ref)
        with monkeypatch.context() as m:
            _compiling(m)
            assert torch.equal(nearest_k_indices(d, k), ref)
    assert nearest_k_indices(d, 30).shape == (512, 20)


def test_nearest_k_indices_ties_by_index_and_nan_last(monkeypatch):
    from reciperl.envs.drones.raycast import nearest_k_indices

    d = _tied(torch.Generator().manual_seed(6))
    for k in (8, 12, 20):
        ref = torch.sort(d, dim=-1, stable=True).indices[:, :k]  # ascending, ties by index, NaN last
        eager = nearest_k_indices(d, k)
        with monkeypatch.context() as m:
            _compiling(m)
            ranked = nearest_k_indices(d, k)
        assert torch.equal(eager, ref) and torch.equal(ranked, ref)
        # the same distances as topk (which leaves the order among ties unspecified)
        ok = ~torch.isnan(d).any(-1)
        top = d.topk(k, dim=-1, largest=False, sorted=True).values
        assert torch.equal(d.gather(1, eager)[ok], top[ok])
    one = torch.tensor([[1.0, 0.5, 1.0, 0.5, 2.0]])
    assert nearest_k_indices(one, 4).tolist() == [[1, 3, 0, 2]]


def test_spike_surface_distances_match_vector_norm():
    from reciperl.envs.drones.raycast import spike_surface_distances

    g = torch.Generator().manual_seed(7)
    pos = torch.rand(64, 2, generator=g) * 6 - 3
    c = torch.rand(64, 20, 2, generator=g) * 6 - 3
    r = torch.rand(64, 20, generator=g) * 0.1 + 0.05
    ref = torch.linalg.vector_norm(c - pos[:, None], dim=-1) - r
    torch.testing.assert_close(spike_surface_distances(pos, c, r), ref, rtol=0, atol=1e-6)
    kc, kr = nearest_k_spikes(pos, c, r, 5, surface=spike_surface_distances(pos, c, r))
    kc2, kr2 = nearest_k_spikes(pos, c, r, 5)
    assert torch.equal(kc, kc2) and torch.equal(kr, kr2)
