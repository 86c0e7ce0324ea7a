"""Analytic batched ray casting for the LiDAR of spike navigation (Task A).

Every function works on broadcastable batches: rays ``origins [..., R, 3]`` (or ``[..., 1, 3]``, one
origin shared by all of an env's rays) and *unit* ``dirs [..., R, 3]``, primitives ``[..., P, k]``;
the leading ``...`` is the env batch. The work is one tensor expression over envs × rays × primitives
(no Python loop over envs), and each function returns the distance along the ray to the first hit,
``[..., R]``, ``inf`` where the ray misses (``cast_scene`` then clips to the sensor range).

Primitives:

- vertical infinite cylinders (the spikes): centre ``(cx, cy)``, radius ``r``; with ``o`` the origin
  relative to the axis, ``a = dx² + dy²``, ``b = ox·dx + oy·dy``, ``c = ox² + oy² − r²`` and the
  entry point ``t = (−b − √(b² − ac)) / a``. A ray starting inside a cylinder
  (``c ≤ 0``) hits it at ``t = 0``; a vertical ray (``a = 0``) hits none from outside;
- horizontal planes ``z = h`` (the ground ``z = 0``; the ceiling ``z = z_max`` where a caller adds it, an
  option of the nav LiDAR, which by default sees the terrain only): ``t = (h − oz) / dz`` for ``t ≥ 0``;
- spheres (the target, an opponent): centre ``c``, radius ``r``; ``t = −b − √(b² − c)`` with
  ``b = (o − c)·d``, ``c = ‖o − c‖² − r²``; 0 from inside.

``nearest_k_spikes`` culls each env's spikes to the ``k`` nearest (by horizontal distance from the
sensor to the spike's *surface*, ``‖p_xy − c_xy‖ − r``) before casting: exact for every ray whose
first hit is nearer than the first culled spike's surface, an approximation beyond it (the nav LiDAR
casts every spike by default and offers this cull as ``lidar_cull="nearest"``, its measured error in
``reciperl.envs.drones.nav``). Dropping only the spikes whose surface is beyond the sensor range is
exact (a ray's horizontal travel within range is at most the range). Its two parts are
public so that a caller with the distances at hand (the nav step's collision check) computes them once:
``spike_surface_distances`` (x and y handled as separate ``[N, M]`` components, ``√(dx² + dy²) − r``:
~5× faster on CPU than ``vector_norm`` over the interleaved ``[N, M, 2]``, round-off apart equal) and
``nearest_k_indices`` (nearest first, exact ties by index, NaN last).

``ray_vertical_cylinders_envs`` is the cylinder cast for one origin per env laid out env-innermost
(the LiDAR's fast path); all casts floor the discriminant at ``_DISC_FLOOR`` before the square root.

``cylinder_entry_distances`` (per primitive, ``[..., R, P]``) and ``ray_vertical_cylinders_first``
(``(t, index of the cylinder hit)``) serve the camera (``reciperl.envs.drones.camera``), which needs
the hit cylinder's axis for its normal.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor

INF = float("inf")
# Discriminants are floored at this (not at 0) before the square root: misses (disc < 0) are masked out
# anyway, and on x86 CPUs ``sqrt`` of 0 (or of a negative) takes a slow path ~25× (~80×) the normal cost,
# which made the root the costliest op of a LiDAR cast where most ray–spike pairs miss. A hit's distance
# moves by at most √1e-30 = 1e-15 (a tangent ray, 0 ≤ disc < 1e-30); every other value is unchanged.
_DISC_FLOOR = 1e-30


def ray_vertical_cylinders(origins: Tensor, dirs: Tensor, centres: Tensor, radii: Tensor) -> Tensor:
    """First-hit distance of rays against vertical infinite cylinders.

    ``origins [..., R, 3]`` (or ``[..., 1, 3]``), unit ``dirs [..., R, 3]``, ``centres [..., P, 2]``,
    ``radii [..., P]`` → ``[..., R]`` (``inf`` on a miss).
    """
    t = cylinder_entry_distances(origins, dirs, centres, radii)  # [..., R, P]
    return t.amin(-1) if t.shape[-1] > 0 else t.new_full(t.shape[:-1], INF)


def ray_vertical_cylinders_envs(origins_xy: Tensor, dirs_xy: Tensor, centres: Tensor, radii: Tensor,
                                chunk: int = 256) -> Tensor:
    """``ray_vertical_cylinders`` for one origin per env: ``origins_xy [N, 2]``, ``dirs_xy [N, R, 2]`` (the rays'
    x, y), ``centres [N, P, 2]``, ``radii [N, P]`` → ``[N, R]``; the same formula, bitwise the same distances.

    Evaluated env-innermost (``[R, P, N]``): with the ``[N, R, P]`` layout a small inner axis (P = 12
    spikes) does not vectorise on CPU, and the inside-test and the minimum over P become outer
    reductions. Eager, the envs go in chunks of ``chunk`` so that the temporaries stay in cache (2.7× the
    speed of ``ray_vertical_cylinders`` at 1024 envs × 36 rays × 12 spikes); under ``torch.compile`` one piece.
    """
    n = origins_xy.shape[0]
    if not torch.compiler.is_compiling() and n > chunk:
        return torch.cat([ray_vertical_cylinders_envs(origins_xy[i : i + chunk], dirs_xy[i : i + chunk],
                                                      centres[i : i + chunk], radii[i : i + chunk], chunk)
                          for i in range(0, n, chunk)])
    if centres.shape[1] == 0:
        return dirs_xy.new_full(dirs_xy.shape[:2], INF)
    ct = centres.permute(2, 1, 0)  # [2, P, N]
    ox = (origins_xy[:, 0] - ct[0]).contiguous()  # [P, N]
    oy = (origins_xy[:, 1] - ct[1]).contiguous()
    d = dirs_xy.permute(2, 1, 0).contiguous()[:, :, None, :]  # [2, R, 1, N]
    dx, dy = d[0], d[1]
    a = dx * dx + dy * dy  # [R, 1, N]
    b = ox * dx + oy * dy  # [R, P, N]
    c = ox * ox + oy * oy - radii.t().square()  # [P, N]
    disc = b * b - a * c
    # (−b − √disc) / a, written (b + √disc) / (−a); a vertical ray (a ≈ 0) divides by NaN and so misses
    t = (b + torch.sqrt(disc.clamp(min=_DISC_FLOOR))) / torch.where(a > 1e-12, -a, torch.nan)
    t = torch.where((disc >= 0) & (t >= 0), t, INF)
    return torch.where((c <= 0).any(0), 0.0, t.amin(1)).t()  # inside a cylinder: 0


def ray_horizontal_plane(origins: Tensor, dirs: Tensor, height: float | Tensor) -> Tensor:
    """First-hit distance of rays against the plane ``z = height`` → ``[..., R]`` (``inf`` on a miss)."""
    oz, dz = origins[..., 2], dirs[..., 2]
    oz = oz.expand(torch.broadcast_shapes(oz.shape, dz.shape))
    safe = torch.where(dz.abs() > 1e-12, dz, torch.ones_like(dz))
    t = (height - oz) / safe
    return torch.where((dz.abs() > 1e-12) & (t >= 0), t, INF)


def ray_spheres(origins: Tensor, dirs: Tensor, centres: Tensor, radii: Tensor) -> Tensor:
    """First-hit distance of rays against spheres: ``centres [..., P, 3]``, ``radii [..., P]`` → ``[..., R]``."""
    oc = origins[..., :, None, :] - centres[..., None, :, :]  # [..., R, P, 3]
    b = (oc * dirs[..., :, None, :]).sum(-1)
    c = oc.square().sum(-1) - radii[..., None, :].square()
    disc = b * b - c
    t = -b - torch.sqrt(disc.clamp(min=_DISC_FLOOR))
    t = torch.where((disc >= 0) & (t >= 0), t, INF)
    t = torch.where(c <= 0, 0.0, t)
    return t.amin(-1) if t.shape[-1] > 0 else t.new_full(t.shape[:-1], INF)


def spike_surface_distances(pos_xy: Tensor, centres: Tensor, radii: Tensor) -> Tensor:
    """Horizontal distance from ``pos_xy [N, 2]`` to each spike's surface, ``‖p − c‖ − r`` → ``[N, M]``.

    ``centres [N, M, 2]``, ``radii [N, M]``. Component-wise, ``√(dx·dx + dy·dy) − r`` on ``[N, M]`` x and y
    planes: on CPU ~5× cheaper than ``vector_norm`` over the interleaved ``[N, M, 2]`` (which also rounds
    differently, by at most an ulp).
    """
    dx = centres[..., 0] - pos_xy[:, None, 0]
    dy = centres[..., 1] - pos_xy[:, None, 1]
    return (dx * dx + dy * dy).sqrt() - radii


def nearest_k_indices(dist: Tensor, k: int) -> Tensor:
    """Indices ``[N, k']`` (``k' = min(k, M)``) of each row's ``k`` smallest values of ``dist [N, M]``, smallest first.

    Order: ascending, exact ties by index, NaN last: the order of a stable ascending sort, so the result
    is fully determined (``topk``'s order of exact ties is unspecified; on distinct values the two agree).
    Eager: ``torch.sort(stable=True)``. On CPU at 1024 × 20 it costs ~1.2× ``topk``; pairwise counting
    over ``[N, M, M]``, iterated ``argmin`` and ``numpy`` sorts measured 1.1-8× slower eager (or unstable).
    Under ``torch.compile`` (``torch.compiler.is_compiling()``): the same order by ranks, ``rank_i`` = the
    number of ``j`` sorting before ``i`` (key ``(isnan d, d, index)``), counted by one elementwise pass per
    column ``j`` (inductor fuses the M passes into one loop; ``sort`` / ``topk`` stay library calls and a
    reduction over an inner ``[N, M, M]`` axis compiles badly), then scattered into rank order.
    """
    m = dist.shape[-1]
    k = min(k, m)
    if not torch.compiler.is_compiling():
        return torch.sort(dist, dim=-1, stable=True).indices[..., :k]
    ar = torch.arange(m, device=dist.device)
    nan = dist != dist  # isnan, in a form inductor vectorises
    rank = torch.zeros_like(dist)
    for j in range(m):
        dj, nj = dist[..., j : j + 1], nan[..., j : j + 1]
        # does j sort before i?  i > j: d_j <= d_i, or d_i is NaN;  i <= j: d_j < d_i, or d_i NaN and d_j not
        # (comparisons with NaN are false; i = j gives false)
        ahead = torch.where(ar > j, (dj <= dist) | nan, (dj < dist) | (nan & ~nj))
        rank = rank + ahead.to(dist.dtype)
    r = rank.to(torch.int64)
    return torch.empty_like(r).scatter_(-1, r, ar.expand_as(r))[..., :k]


def nearest_k_spikes(pos_xy: Tensor, centres: Tensor, radii: Tensor, k: int,
                     surface: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Each env's ``k`` spikes nearest to ``pos_xy [N, 2]`` by surface distance ``‖p − c‖ − r``.

    ``centres [N, M, 2]``, ``radii [N, M]`` → ``(centres [N, k', 2], radii [N, k'])``, ``k' = min(k, M)``,
    nearest first (exact ties by index, ``nearest_k_indices``). ``surface [N, M]``: the distances if the
    caller has them already (``spike_surface_distances`` of the same arguments).
    """
    if surface is None:
        surface = spike_surface_distances(pos_xy, centres, radii)
    idx = nearest_k_indices(surface, k)
    return centres.gather(1, idx[..., None].expand(-1, -1, 2)), radii.gather(1, idx)


def lidar_directions(azimuths_deg: Sequence[float], elevations_deg: Sequence[float],
                     device: torch.device | str | None = None, dtype: torch.dtype = torch.float32) -> Tensor:
    """Unit ray directions in the sensor frame, ``[A, E, 3]`` (azimuth-major).

    Azimuth is counter-clockwise from the sensor's +x towards +y (left), elevation positive up:
    ``(cos e cos a, cos e sin a, sin e)``.
    """
    az = torch.tensor([math.radians(a) for a in azimuths_deg], dtype=torch.float64)[:, None]
    el = torch.tensor([math.radians(e) for e in elevations_deg], dtype=torch.float64)[None, :]
    d = torch.stack((torch.cos(el) * torch.cos(az), torch.cos(el) * torch.sin(az), torch.sin(el).expand_as(az * el)), -1)
    return d.to(device=device, dtype=dtype)


def yaw_rotate(dirs: Tensor, yaw: Tensor) -> Tensor:
    """Rotate sensor-frame ``dirs [R, 3]`` by each env's heading ``yaw [N]`` about +z → ``[N, R, 3]``."""
    return heading_rotate(dirs, torch.cos(yaw), torch.sin(yaw))


def heading_rotate(dirs: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """``yaw_rotate`` given each env's ``cos``, ``sin`` of the heading ``[N]``; ``dirs [R, 2]`` (horizontal) or ``[R, 3]``."""
    c, s = cos[:, None], sin[:, None]
    x, y = dirs[:, 0], dirs[:, 1]
    xy = (c * x - s * y, s * x + c * y)
    return torch.stack(xy + ((dirs[:, 2].expand_as(xy[0]),) if dirs.shape[-1] == 3 else ()), -1)


def cast_scene(origins: Tensor, dirs: Tensor, max_range: float, cyl_centres: Tensor | None = None,
               cyl_radii: Tensor | None = None, planes: Sequence[float] = (), sph_centres: Tensor | None = None,
               sph_radii: Tensor | None = None) -> Tensor:
    """Distance to the nearest of all primitives, clipped to ``max_range`` (= nothing in range) → ``[..., R]``."""
    t = torch.full(torch.broadcast_shapes(origins.shape, dirs.shape)[:-1], INF, device=dirs.device, dtype=dirs.dtype)
    if cyl_centres is not None and cyl_radii is not None:
        t = torch.minimum(t, ray_vertical_cylinders(origins, dirs, cyl_centres, cyl_radii))
    for h in planes:
        t = torch.minimum(t, ray_horizontal_plane(origins, dirs, h))
    if sph_centres is not None and sph_radii is not None:
        t = torch.minimum(t, ray_spheres(origins, dirs, sph_centres, sph_radii))
    return t.clamp(max=max_range)


def cylinder_entry_distances(origins: Tensor, dirs: Tensor, centres: Tensor, radii: Tensor) -> Tensor:
    """Entry distance of every ray into every vertical cylinder, ``[..., R, P]`` (``inf`` on a miss, 0 from inside).

    ``ray_vertical_cylinders`` is its minimum over the cylinders; callers that need to know *which*
    cylinder a ray hits (the camera's normals) use it directly.
    """
    ox = origins[..., :, None, 0] - centres[..., None, :, 0]  # [..., R or 1, P]
    oy = origins[..., :, None, 1] - centres[..., None, :, 1]
    dx, dy = dirs[..., :, None, 0], dirs[..., :, None, 1]  # [..., R, 1]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - radii[..., None, :].square()
    disc = b * b - a * c
    t = (-b - torch.sqrt(disc.clamp(min=_DISC_FLOOR))) / a.clamp(min=1e-12)
    t = torch.where((disc >= 0) & (a > 1e-12) & (t >= 0), t, INF)
    return torch.where(c <= 0, 0.0, t)  # 0 from inside the cylinder


def ray_vertical_cylinders_first(origins: Tensor, dirs: Tensor, centres: Tensor, radii: Tensor) -> tuple[Tensor, Tensor]:
    """``ray_vertical_cylinders`` plus which cylinder is hit first: ``(t [..., R], index [..., R])``.

    ``index`` (long) points into the ``P`` axis of ``centres``/``radii``; it is meaningless (but a valid
    index, or 0 with no cylinders at all) where ``t`` is ``inf``.
    """
    t = cylinder_entry_distances(origins, dirs, centres, radii)
    if t.shape[-1] == 0:
        return t.new_full(t.shape[:-1], INF), torch.zeros(t.shape[:-1], dtype=torch.long, device=t.device)
    first = t.min(-1)
    return first.values, first.indices
