"""Simple rgb_array renderers for the native environments (PIL drawing, no display needed)."""

from __future__ import annotations

from typing import Any

import numpy as np


def draw_cartpole(x: float, theta: float, p: Any, width: int = 600, height: int = 400) -> np.ndarray:
    """Gymnasium's CartPole picture: track, cart, pole and axle, as an ``[H, W, 3]`` uint8 array."""
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (width, height), (255, 255, 255))
    d = ImageDraw.Draw(img)
    scale = width / (2 * p.x_threshold)
    carty = height - 100  # Gymnasium draws y up from the bottom; PIL's y grows downward
    cartx = x * scale + width / 2
    d.line([(0, carty), (width, carty)], fill=(0, 0, 0))
    d.rectangle([cartx - 25, carty - 15, cartx + 25, carty + 15], fill=(0, 0, 0))
    polelen = scale * 2 * p.length
    axle = (cartx, carty - 7.5)
    tip = (axle[0] + polelen * np.sin(theta), axle[1] - polelen * np.cos(theta))
    d.line([axle, tip], fill=(202, 152, 101), width=10)
    d.ellipse([axle[0] - 5, axle[1] - 5, axle[0] + 5, axle[1] + 5], fill=(129, 132, 203))
    return np.asarray(img)
