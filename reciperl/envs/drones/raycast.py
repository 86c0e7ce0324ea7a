"""Analytic batched ray casting for the drone tasks' LiDAR (specs/drones.md, Task A).

Every function works on broadcastable batches: rays ``origins [..., R, 3]`` (or ``[..., 1, 3]``, one
origin shared by all of an env's rays) and *unit* ``dirs [..., R, 3]``, primitives ``[..., P, k]``;
the leading ``...`` is the env batch. The work is one tensor expression over envs × rays × primitives
(no Python loop over envs), and each function returns the distance along the ray to the first hit,
``[..., R]``, ``inf`` where the ray misses (``cast_scene`` then clips to the sensor range).

Primitives:

- vertical infinite cylinders (the spikes): centre ``(cx, cy)``, radius ``r``; with ``o`` the origin
  relative to the axis, ``a = dx² + dy²``, ``b = ox·dx + oy·dy``, ``c = ox² + oy² − r²`` and the
  entry point ``t = (−b − √(b² − ac)) / a`` (the spec's formula). A ray starting inside a cylinder
  (``c ≤ 0``) hits it at ``t = 0``; a vertical ray (``a = 0``) hits none from outside;
- horizontal planes ``z = h`` (ground ``z = 0``, ceiling ``z = z_max``): ``t = (h − oz) / dz`` for
  ``t ≥ 0``;
- spheres (the target, an opponent): centre ``c``, radius ``r``; ``t = −b − √(b² − c)`` with
  ``b = (o − c)·d``, ``c = ‖o − c‖² − r²``; 0 from inside.

``nearest_k_spikes`` culls each env's spikes to the ``k`` nearest (by horizontal distance from the
sensor to the spike's *surface*, ``‖p_xy − c_xy‖ − r``) before casting: exact for every ray whose
first hit lies within the k-th spike's surface distance, an approximation beyond it.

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


def ray_vertical_cylinders(origins: Tensor, dirs: Tensor, centres: Tensor, radii: Tensor) -> Tensor:
    """First-hit distance of rays against vertical infinite cylinders.

    ``origins [..., R, 3]`` (or ``[..., 1, 3]``), unit ``dirs [..., R, 3]``, ``centres [..., P, 2]``,
    ``radii [..., P]`` → ``[..., R]`` (``inf`` on a miss).
    """
    ox = origins[..., :, None, 0] - centres[..., None, :, 0]  # [..., R, P]
    oy = origins[..., :, None, 1] - centres[..., None, :, 1]
    dx, dy = dirs[..., :, None, 0], dirs[..., :, None, 1]  # [..., R, 1]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - radii[..., None, :].square()
    disc = b * b - a * c
    t = (-b - torch.sqrt(disc.clamp(min=0.0))) / a.clamp(min=1e-12)
    hit = (disc >= 0) & (a > 1e-12) & (t >= 0)
    t = torch.where(hit, t, INF)
    t = torch.where(c <= 0, 0.0, t)  # inside the cylinder
    return t.amin(-1) if t.shape[-1] > 0 else t.new_full(t.shape[:-1], INF)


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
    t = -b - torch.sqrt(disc.clamp(min=0.0))
    t = torch.where((disc >= 0) & (t >= 0), t, INF)
    t = torch.where(c <= 0, 0.0, t)
    return t.amin(-1) if t.shape[-1] > 0 else t.new_full(t.shape[:-1], INF)


def nearest_k_spikes(pos_xy: Tensor, centres: Tensor, radii: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """Each env's ``k`` spikes nearest to ``pos_xy [N, 2]`` by surface distance ``‖p − c‖ − r``.

    ``centres [N, M, 2]``, ``radii [N, M]`` → ``(centres [N, k', 2], radii [N, k'])``, ``k' = min(k, M)``,
    nearest first.
    """
    k = min(k, centres.shape[-2])
    surf = torch.linalg.vector_norm(centres - pos_xy[:, None, :], dim=-1) - radii
    idx = surf.topk(k, dim=-1, largest=False, sorted=True).indices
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
    c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    x, y, z = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    return torch.stack((c * x - s * y, s * x + c * y, z.expand_as(c * x)), -1)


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

    The per-primitive form of ``ray_vertical_cylinders`` (same formula and conventions), for callers that
    need to know *which* cylinder a ray hits (the camera's normals).
    """
    ox = origins[..., :, None, 0] - centres[..., None, :, 0]  # [..., R or 1, P]
    oy = origins[..., :, None, 1] - centres[..., None, :, 1]
    dx, dy = dirs[..., :, None, 0], dirs[..., :, None, 1]  # [..., R, 1]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - radii[..., None, :].square()
    disc = b * b - a * c
    t = (-b - torch.sqrt(disc.clamp(min=0.0))) / a.clamp(min=1e-12)
    t = torch.where((disc >= 0) & (a > 1e-12) & (t >= 0), t, INF)
    return torch.where(c <= 0, 0.0, t)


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
