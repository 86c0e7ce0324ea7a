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
