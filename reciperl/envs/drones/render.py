"""rgb_array views of the drone tasks: a top view (x, y) and a side view (x, z), PIL-drawn."""

from __future__ import annotations

from typing import Sequence

import numpy as np


def draw_top_side(pos: Sequence[float], goal: Sequence[float], quat: Sequence[float], z_max: float = 2.0,
                  half_width: float = 2.5, size: int = 320) -> np.ndarray:
    """Two panels side by side: top (x right, y up) and side (x right, z up), drone and goal marked."""
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (2 * size, size), (245, 245, 245))
    d = ImageDraw.Draw(img)

    def top(x: float, y: float) -> tuple[float, float]:
        return (size / 2 + x / half_width * size / 2, size / 2 - y / half_width * size / 2)

    def side(x: float, z: float) -> tuple[float, float]:
        return (size + size / 2 + x / half_width * size / 2, size - z / z_max * size)

    d.line([(size, 0), (size, size)], fill=(0, 0, 0))
    d.line([side(-half_width, 0.1), side(half_width, 0.1)], fill=(200, 80, 80))  # termination floor
    for f, (a, b) in ((top, (goal[0], goal[1])), (side, (goal[0], goal[2]))):
        cx, cy = f(a, b)
        d.ellipse([cx - 6, cy - 6, cx + 6, cy + 6], outline=(40, 160, 40), width=3)
    w, x, y, z = quat
    heading = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z)])  # body x axis in the world xy plane
    for f, (a, b), hv in ((top, (pos[0], pos[1]), heading), (side, (pos[0], pos[2]), None)):
        cx, cy = f(a, b)
        d.ellipse([cx - 5, cy - 5, cx + 5, cy + 5], fill=(30, 60, 200))
        if hv is not None:
            d.line([(cx, cy), (cx + 14 * hv[0], cy - 14 * hv[1])], fill=(30, 60, 200), width=2)
    d.text((6, 4), "top (x, y)", fill=(0, 0, 0))
    d.text((size + 6, 4), "side (x, z)", fill=(0, 0, 0))
    return np.asarray(img)


def draw_combat(pos_a: Sequence[float], quat_a: Sequence[float], pos_d: Sequence[float], quat_d: Sequence[float],
                target: Sequence[float], half_width: float = 6.0, z_max: float = 3.0, z_min: float = 0.1,
                target_radius: float = 0.2, size: int = 320) -> np.ndarray:
    """Task B: top (x right, y up) and side (x right, z up) panels of one combat, PIL-drawn.

    Arena box (and the crash floor in the side view), target (green ring of the target radius, at
    least a few pixels), attacker (red) and defender (blue) dots with their headings (body x axis
    in the xy plane; in the side view its x, z components).
    """
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (2 * size, size), (245, 245, 245))
    d = ImageDraw.Draw(img)
    m = 18  # margin in pixels: the arena walls stay visible and the captions clear of them
    sx = (size - 2 * m) / (2 * half_width)  # pixels per metre, x and y (top) and x (side)
    sz = (size - 2 * m) / z_max  # pixels per metre, z (side)

    def top(x: float, y: float) -> tuple[float, float]:
        return (m + (x + half_width) * sx, m + (half_width - y) * sx)

    def side(x: float, z: float) -> tuple[float, float]:
        return (size + m + (x + half_width) * sx, m + (z_max - z) * sz)

    d.line([(size, 0), (size, size)], fill=(0, 0, 0))
    d.rectangle([top(-half_width, half_width), top(half_width, -half_width)], outline=(0, 0, 0))
    d.rectangle([side(-half_width, z_max), side(half_width, 0.0)], outline=(0, 0, 0))
    d.line([side(-half_width, z_min), side(half_width, z_min)], fill=(200, 80, 80))  # crash floor
    for f, (a, b), s in ((top, (target[0], target[1]), sx), (side, (target[0], target[2]), sz)):
        cx, cy = f(a, b)
        rx, ry = max(target_radius * sx, 4.0), max(target_radius * s, 4.0)  # the side view stretches z
        d.ellipse([cx - rx, cy - ry, cx + rx, cy + ry], outline=(40, 160, 40), width=2)
    for pos, quat, col in ((pos_a, quat_a, (210, 40, 40)), (pos_d, quat_d, (30, 60, 200))):
        w, x, y, z = quat
        hx, hy, hz = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)  # body x axis in the world
        for f, (a, b), (ha, hb) in ((top, (pos[0], pos[1]), (hx, hy)), (side, (pos[0], pos[2]), (hx, hz))):
            cx, cy = f(a, b)
            d.ellipse([cx - 5, cy - 5, cx + 5, cy + 5], fill=col)
            d.line([(cx, cy), (cx + 14 * ha, cy - 14 * hb)], fill=col, width=2)
    d.text((6, 4), "top (x, y)  red attacker, blue defender", fill=(0, 0, 0))
    d.text((size + 6, 4), f"side (x, z)  za={pos_a[2]:.2f} zd={pos_d[2]:.2f}", fill=(0, 0, 0))
    return np.asarray(img)
