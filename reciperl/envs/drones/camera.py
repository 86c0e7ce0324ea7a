"""A pinhole RGB camera for spike navigation (Task A), rendered by analytic ray casting.

Geometry (camera frame = body frame):

- optical axis body +x (ahead), image *left* = body +y, image *up* = body +z. Pixel ``(i, j)`` is row
  ``i`` (0 = top) and column ``j`` (0 = **left**, the body +y side); its centre lies ``u = j + ½ − W/2``
  pixels right of and ``v = i + ½ − H/2`` pixels below the optical axis. Focal length
  ``f = (W/2) / tan(hfov/2)`` pixels, square pixels (vertical FOV ``2 atan(H / 2f)``: 90° at 80×80).
  Ray of the pixel: ``d = (f, −u, −v) / ‖(f, u, v)‖``, one ray through each pixel centre.
- ``stabilised=True`` (gimbal, the default in ``NavConfig``): the camera stays level and turns with the
  drone's heading only, like the LiDAR: ``d_w = R_z(yaw) d``. ``stabilised=False``: rigidly mounted,
  ``d_w = R(q) d``, so roll and pitch tilt the image.
- Origin at the drone's centre.

Scene (the LiDAR's primitives, ``reciperl.envs.drones.raycast``): the spikes (vertical infinite
cylinders), the ground plane z = 0 and the target (one sphere per env). The ceiling is not drawn: a
ray that hits nothing sees the sky.

Shading, linear RGB in [0, 1]:

- Lambert: ``albedo · (ambient + (1 − ambient) · max(0, n·l))`` with ``l`` a fixed unit vector towards
  the light (world frame) and ``n`` the outward normal: horizontal ``(hit − axis) / r`` on a spike,
  ``+z`` on the ground, ``(hit − centre) / r`` on the sphere.
- Ground albedo: a checkerboard of ``checker``-metre cells, colour 0 where ``⌊x/s⌋ + ⌊y/s⌋`` is even.
- Sky: ``sky(d) = horizon + clamp(d_z, 0, 1) · (zenith − horizon)`` (world ``d_z`` = sine of the ray's
  elevation; the horizon colour below the horizon), unlit.
- Fog: ``pixel = sky(d) + e^{−t / fog} · (surface − sky(d))``, ``t`` the distance along the ray to the
  first hit, so surfaces fade into the sky behind them (the horizon colour on the ground) and a miss
  (``t = ∞``) is pure sky.

Output ``[N, 3, H, W]`` channel-first, in the tensor's float dtype, values in [0, 1]; the uint8 image is
``round(255 · x)`` (``to_uint8``).

The stabilised fast path: spikes are vertical, so the distance to one along a pixel's ray is the
distance along that pixel column's *horizontal* ray over ``cos(elevation)``, and the hit point (so the
normal and the Lambert term) lies straight above or below the horizontal hit: the W horizontal rays are
cast once, ``[N, W, K]`` work instead of ``[N, H·W, K]``. The ground is seen only by the rows below the
horizon, where ``t_ground = z · ‖(f, u, v)‖ / v`` and the hit point is ``p_xy + z · R_z(yaw)(f, −u) / v``
(per-pixel tables precomputed once); in the camera frame the sphere's ``(o − c)·d`` is a per-column
plus a per-row term over ``‖(f, u, v)‖``. The rigid path casts every pixel's ray generically (its
cylinder cast in env chunks, in place).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from reciperl.envs.drones.quaternion import quat_to_rotmat, yaw_from_quat
from reciperl.envs.drones.raycast import ray_horizontal_plane, ray_spheres, ray_vertical_cylinders_first

RGB = tuple[float, float, float]


def pinhole_directions(width: int, height: int, hfov_deg: float) -> Tensor:
    """Unit ray directions of the pixel centres in the camera frame, float64 ``[H, W, 3]`` (see the module doc)."""
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    u = torch.arange(width, dtype=torch.float64) + 0.5 - width / 2
    v = torch.arange(height, dtype=torch.float64) + 0.5 - height / 2
    d = torch.stack((torch.full((height, width), f, dtype=torch.float64), -u.expand(height, width),
                     -v[:, None].expand(height, width)), -1)
    return d / torch.linalg.vector_norm(d, dim=-1, keepdim=True)


def to_uint8(img: Tensor) -> Tensor:
    """Float image in [0, 1] → uint8 ``round(255 · x)`` (same shape)."""
    return (img * 255.0).round_().clamp_(0, 255).to(torch.uint8)


class PinholeCamera:
    """Batched renderer of the spike scene; all tables and colour constants are built once, here."""

    def __init__(
        self,
        width: int = 80,
        height: int = 80,
        hfov_deg: float = 90.0,
        *,
        fog_distance: float = 6.0,
        light: Sequence[float] = (-0.5, 0.3, 0.8),
        ambient: float = 0.35,
        spike_rgb: RGB = (0.62, 0.55, 0.5),
        target_rgb: RGB = (0.95, 0.2, 0.1),
        ground_rgb: tuple[RGB, RGB] = ((0.45, 0.58, 0.38), (0.33, 0.45, 0.28)),
        checker: float = 0.5,
        sky_rgb: tuple[RGB, RGB] = ((0.8, 0.86, 0.92), (0.38, 0.56, 0.85)),
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.width, self.height, self.hfov_deg = width, height, hfov_deg
        self.shape = (3, height, width)
        self.device, self.dtype = torch.device(device), dtype
        self.fog_distance, self.ambient = fog_distance, ambient
        self.focal = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        f64 = dict(dtype=torch.float64)

        def put(x: Tensor) -> Tensor:
            return x.to(device=self.device, dtype=dtype).contiguous()

        lv = torch.tensor(light, **f64)
        lv = lv / lv.norm()
        self.light = put(lv)
        # per-channel colour constants as Python floats: scalar operands cost nothing to broadcast
        self._spike = [float(x) for x in spike_rgb]
        self._target = [float(x) for x in target_rgb]
        lam_ground = ambient + (1 - ambient) * max(0.0, float(lv[2]))  # the ground's normal is +z everywhere
        self._ground0 = [lam_ground * float(x) for x in ground_rgb[0]]
        self._ground_step = [lam_ground * (float(b) - float(a)) for a, b in zip(*ground_rgb)]
        hor, zen = torch.tensor(sky_rgb[0], **f64), torch.tensor(sky_rgb[1], **f64)
        self._horizon, self._sky_step = put(hor), put(zen - hor)

        d = pinhole_directions(width, height, hfov_deg)  # [H, W, 3] float64
        self.dirs = put(d)
        self.sky = put(hor[:, None, None] + d[..., 2].clamp(0, 1)[None] * (zen - hor)[:, None, None])  # [3, H, W], level
        f = self.focal
        u = torch.arange(width, **f64) + 0.5 - width / 2
        v = torch.arange(height, **f64) + 0.5 - height / 2
        hn = torch.sqrt(f * f + u * u)
        self.col_dirs = put(torch.stack((f / hn, -u / hn), -1))  # [W, 2] horizontal ray of each column
        norm = torch.sqrt(f * f + u[None] ** 2 + v[:, None] ** 2)  # [H, W] = ‖(f, u, v)‖
        self.sec_el = put(norm / hn)  # 1 / cos(elevation)
        # a camera-frame dot product a·d = (a_x f − a_y u − a_z v) / ‖(f, u, v)‖: column term + row term
        self._neg_u, self._neg_v, self._inv_norm = put(-u), put(-v[:, None]), put(1.0 / norm)
        # rows below the horizon (v > 0) see the ground, the others never do (level camera)
        self.ground_row = int((v <= 0).sum())
        vg = v[self.ground_row:, None]
        self.ground_t = put(norm[self.ground_row:] / vg)  # t_ground / z
        self.ground_ax = put(f / vg / checker)  # [Hg, 1]: hit offset / z (ahead), in checker cells
        self.ground_ay = put(-u[None] / vg / checker)  # [Hg, W]: (left), in checker cells
        self.checker = checker

    # ------------------------------------------------------------------ public
    def render(self, pos: Tensor, quat: Tensor, cyl_centres: Tensor, cyl_radii: Tensor, sph_centre: Tensor,
               sph_radius: float, stabilised: bool = True, out: Tensor | None = None) -> Tensor:
        """Images ``[N, 3, H, W]`` (into ``out`` if given) from drone ``pos [N, 3]``, ``quat [N, 4]``, the
        spikes ``cyl_centres [N, K, 2]``, ``cyl_radii [N, K]`` and one sphere ``sph_centre [N, 3]``."""
        n = pos.shape[0]
        if out is None:
            out = torch.empty(n, *self.shape, device=pos.device, dtype=pos.dtype)
        if stabilised:
            self._render_stabilised(pos, yaw_from_quat(quat), cyl_centres, cyl_radii, sph_centre, sph_radius, out)
        else:
            self._render_rigid(pos, quat, cyl_centres, cyl_radii, sph_centre, sph_radius, out)
        return out

    def column_rays(self, yaw: Tensor) -> Tensor:
        """World directions of the W horizontal column rays of a level camera, ``[N, W, 3]`` (for views)."""
        c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
        hx, hy = self.col_dirs[:, 0], self.col_dirs[:, 1]
        x, y = c * hx - s * hy, s * hx + c * hy
        return torch.stack((x, y, torch.zeros_like(x)), -1)

    # ------------------------------------------------------------------ shading pieces
    def _lambert(self, ndotl: Tensor) -> Tensor:
        return ndotl.clamp_(min=0.0).mul_(1 - self.ambient).add_(self.ambient)

    def _spike_lambert(self, pos: Tensor, dirs: Tensor, t: Tensor, idx: Tensor, centres: Tensor, radii: Tensor) -> Tensor:
        """Lambert factor at the spike hits of rays ``dirs [N, R, 3]`` (any finite value where ``t`` is ∞)."""
        if centres.shape[1] == 0:
            return torch.ones_like(t)
        t0 = torch.where(torch.isfinite(t), t, 0.0)
        cc = centres.gather(1, idx[..., None].expand(-1, -1, 2))  # [N, R, 2], the hit spike's axis
        rr = radii.gather(1, idx)
        nx = (pos[:, None, 0] + t0 * dirs[..., 0] - cc[..., 0]) / rr
        ny = (pos[:, None, 1] + t0 * dirs[..., 1] - cc[..., 1]) / rr
        return self._lambert(nx * self.light[0] + ny * self.light[1])

    def _composite(self, out: Tensor, t_cyl: Tensor, lam_cyl: Tensor, t_ground: Tensor | None, cell: Tensor | None,
                   t_sph: Tensor, lam_sph: Tensor, sky: Tensor) -> None:
        """Nearest surface's colour, fogged towards ``sky [(N,) 3, h, w]``, into ``out [N, 3, h, w]``.

        ``t_*``, ``lam_*`` and ``cell`` (0 or 1: the checker colour) broadcast to ``[N, h, w]``;
        ``t_ground=None``: rows that cannot see the ground."""
        if t_ground is None:
            t = t_cyl
            cyl_first = None
        else:
            cyl_first = t_cyl < t_ground
            t = torch.minimum(t_cyl, t_ground)
        sph_first = t_sph < t
        fog = torch.minimum(t, t_sph).mul_(-1.0 / self.fog_distance).exp_()  # ∞ → 0: pure sky
        for ch in range(3):
            surf = lam_cyl * self._spike[ch]
            if cyl_first is not None:
                surf = torch.where(cyl_first, surf, cell * self._ground_step[ch] + self._ground0[ch])
            surf = torch.where(sph_first, lam_sph * self._target[ch], surf)
            s = sky[:, ch] if sky.dim() == 4 else sky[ch]
            torch.addcmul(s, fog, surf.sub_(s), out=out[:, ch])

    # ------------------------------------------------------------------ ray models
    def _render_stabilised(self, pos: Tensor, yaw: Tensor, centres: Tensor, radii: Tensor, sph_c: Tensor,
                           sph_r: float, out: Tensor) -> None:
        n, h = pos.shape[0], self.height
        c, s = torch.cos(yaw), torch.sin(yaw)
        # spikes: W horizontal rays, t = t_h / cos(el) per pixel, Lambert per column
        cols = self.column_rays(yaw)  # [N, W, 3]
        t_h, idx = ray_vertical_cylinders_first(pos[:, None, :], cols, centres, radii)  # [N, W]
        lam_cyl = self._spike_lambert(pos, cols, t_h, idx, centres, radii)[:, None, :]  # [N, 1, W]
        t_cyl = t_h[:, None, :] * self.sec_el  # [N, H, W]
        # target sphere in the camera (yaw) frame, where b = (o − c)·d is a column term plus a row term
        oc = pos - sph_c
        oc_cam = torch.stack((c * oc[:, 0] + s * oc[:, 1], -s * oc[:, 0] + c * oc[:, 1], oc[:, 2]), -1)
        l_cam = torch.stack((c * self.light[0] + s * self.light[1], -s * self.light[0] + c * self.light[1],
                             self.light[2].expand_as(c)), -1)
        t_sph, lam_sph = self._sphere(oc_cam, l_cam, oc @ self.light, sph_r)
        # ground: rows below the horizon only, t and hit point from the tables
        g = self.ground_row
        z = pos[:, 2, None, None].clamp(min=0.0)  # below the ground (a crash's final obs): t = 0, not < 0
        t_ground = z * self.ground_t  # [N, Hg, W]
        zc, zs = z * c[:, None, None], z * s[:, None, None]
        gx = torch.addcmul(pos[:, 0, None, None] / self.checker + zc * self.ground_ax, zs, self.ground_ay, value=-1.0)
        gy = torch.addcmul(pos[:, 1, None, None] / self.checker + zs * self.ground_ax, zc, self.ground_ay)
        cell = gx.floor_().add_(gy.floor_()).remainder_(2.0)
        self._composite(out[:, :, :g], t_cyl[:, :g], lam_cyl, None, None, t_sph[:, :g], lam_sph[:, :g], self.sky[:, :g])
        self._composite(out[:, :, g:], t_cyl[:, g:], lam_cyl, t_ground, cell, t_sph[:, g:], lam_sph[:, g:],
                        self.sky[:, g:])

    def _dot_dirs(self, a: Tensor) -> Tensor:
        """``a·d`` for camera-frame vectors ``a [N, 3]`` and every pixel ray ``d`` → ``[N, H, W]``."""
        col = torch.addcmul(a[:, 0, None] * self.focal, a[:, 1, None], self._neg_u)  # [N, W]
        return (col[:, None, :] + a[:, 2, None, None] * self._neg_v).mul_(self._inv_norm)

    def _sphere(self, oc_cam: Tensor, l_cam: Tensor, oc_l: Tensor, r: float) -> tuple[Tensor, Tensor]:
        """Sphere entry distance and Lambert factor for every pixel of a level camera, ``[N, H, W]`` each.

        ``oc_cam [N, 3]``: origin − centre in the camera frame, ``l_cam [N, 3]``: the light in it,
        ``oc_l [N]``: ``(o − c)·l``."""
        b = self._dot_dirs(oc_cam)
        cc = (oc_cam.square().sum(-1) - r * r)[:, None, None]
        disc = torch.addcmul(-cc, b, b)
        # from outside (c > 0) both roots have the sign of −b: the entry is ahead iff b < 0
        miss = (disc < 0).logical_or_(b >= 0)
        t = disc.clamp_(min=0.0).sqrt_().add_(b).neg_()  # −b − √disc, finite everywhere
        # n·l = ((o − c) + t d)·l / r at the hit point (meaningless, but finite, on a miss)
        lam = self._lambert(torch.addcmul(oc_l[:, None, None], t, self._dot_dirs(l_cam)).div_(r))
        t = t.masked_fill_(miss, math.inf).masked_fill_(cc <= 0, 0.0)  # inside the sphere: t = 0
        return t, lam

    def _render_rigid(self, pos: Tensor, quat: Tensor, centres: Tensor, radii: Tensor, sph_c: Tensor,
                      sph_r: float, out: Tensor) -> None:
        n, h, w = pos.shape[0], self.height, self.width
        dirs = self.dirs.reshape(-1, 3) @ quat_to_rotmat(quat).transpose(-1, -2)  # [N, H·W, 3] world rays
        o = pos[:, None, :]
        t_cyl, idx = _cylinders_first_chunked(pos, dirs, centres, radii)
        lam_cyl = self._spike_lambert(pos, dirs, t_cyl, idx, centres, radii)
        t_ground = ray_horizontal_plane(o, dirs, 0.0)
        t0 = torch.where(torch.isfinite(t_ground), t_ground, 0.0)
        gx = (pos[:, None, 0] + t0 * dirs[..., 0]).div_(self.checker).floor_()
        gy = (pos[:, None, 1] + t0 * dirs[..., 1]).div_(self.checker).floor_()
        cell = gx.add_(gy).remainder_(2.0)
        t_sph = ray_spheres(o, dirs, sph_c[:, None, :], torch.full((n, 1), sph_r, device=pos.device, dtype=pos.dtype))
        ts0 = torch.where(torch.isfinite(t_sph), t_sph, 0.0)
        lam_sph = self._lambert((((pos - sph_c)[:, None, :] + ts0[..., None] * dirs) @ self.light).div_(sph_r))
        sky = self._horizon[None, :, None] + dirs[..., 2].clamp(0, 1)[:, None, :] * self._sky_step[None, :, None]
        v = (n, h, w)
        self._composite(out, t_cyl.view(v), lam_cyl.view(v), t_ground.view(v), cell.view(v), t_sph.view(v),
                        lam_sph.view(v), sky.view(n, 3, h, w))


def _cylinders_first_chunked(pos: Tensor, dirs: Tensor, centres: Tensor, radii: Tensor,
                             chunk_elems: int = 1 << 20) -> tuple[Tensor, Tensor]:
    """``ray_vertical_cylinders_first`` for one origin per env and many rays, ``dirs [N, R, 3]`` → ``[N, R]``.

    The same entry distance, computed in env chunks of about ``chunk_elems`` (ray, cylinder) pairs so the
    ``[n, R, K]`` temporaries stay in cache, in place, and with the division by ``a = dx² + dy²`` after
    the minimum (``a`` is one per ray): from outside (``c > 0``) the entry root is ≥ 0 iff ``b < 0``.
    """
    n, r = dirs.shape[:2]
    k = centres.shape[1]
    t_out = torch.full((n, r), math.inf, device=dirs.device, dtype=dirs.dtype)
    i_out = torch.zeros((n, r), dtype=torch.long, device=dirs.device)
    if k == 0:
        return t_out, i_out
    rel = pos[:, None, :2] - centres  # [N, K, 2] origin relative to each axis
    c = rel.square().sum(-1) - radii.square()  # [N, K]
    a = dirs[..., 0].square() + dirs[..., 1].square()  # [N, R]
    step = max(1, chunk_elems // (r * k))
    for lo in range(0, n, step):
        sl = slice(lo, lo + step)
        b = torch.bmm(dirs[sl, :, :2], rel[sl].transpose(1, 2))  # [n, R, K]
        disc = torch.addcmul(b * b, a[sl, :, None], c[sl, None, :], value=-1.0)
        miss = (disc < 0).logical_or_(b >= 0)
        num = disc.clamp_(min=0.0).sqrt_().add_(b).neg_().masked_fill_(miss, math.inf)  # −b − √disc
        best = num.min(-1)
        t_out[sl] = best.values.div_(a[sl].clamp(min=1e-12)).masked_fill_(a[sl] <= 1e-12, math.inf)
        i_out[sl] = best.indices
    # from inside a spike every ray hits it at t = 0 (unconditional: no host sync on CUDA)
    inside = c <= 0
    has = inside.any(-1)[:, None]
    t_out = torch.where(has, 0.0, t_out)
    i_out = torch.where(has, torch.argmax(inside.to(torch.int8), -1)[:, None], i_out)
    return t_out, i_out


def camera_strip(img: np.ndarray, height: int) -> np.ndarray:
    """uint8 ``[H, W, 3]`` camera image scaled up (nearest, integer factor) and padded to ``height`` rows."""
    k = max(1, height // img.shape[0])
    big = img.repeat(k, 0).repeat(k, 1)
    pad = height - big.shape[0]
    if pad > 0:
        top = np.full((pad // 2, big.shape[1], 3), 245, np.uint8)
        bottom = np.full((pad - pad // 2, big.shape[1], 3), 245, np.uint8)
        big = np.concatenate((top, big, bottom), 0)
    return big
