"""What both frame sources draw alike: the view of the arena, the colours of the markers, the caption band."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# Markers drawn over the model: the goal (translucent green), the agent's path and a halo around the agent.
GOAL_RGBA = (0.1, 0.75, 0.25, 0.55)
TRAIL_RGBA = (0.85, 0.3, 0.05, 1.0)
HALO_RGBA = (0.95, 0.45, 0.05, 0.6)
MAX_TRAIL_SEGMENTS = 200


def view_bounds(env: str) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) x, y of what a frame shows: the goal space and every wall."""
    from goid_curriculum.runs.plots import arena_for_env

    arena = arena_for_env(env)
    boxes = np.asarray(arena.walls, dtype=np.float64).reshape(-1, 4)
    low = np.minimum(arena.low, (boxes[:, :2] - boxes[:, 2:]).min(axis=0)) if len(boxes) else np.asarray(arena.low)
    high = np.maximum(arena.high, (boxes[:, :2] + boxes[:, 2:]).max(axis=0)) if len(boxes) else np.asarray(arena.high)
    return np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)


def draw_caption(frame: np.ndarray, lines: Sequence[str]) -> np.ndarray:
    """The frame with `lines` written in white on a dark band at its top (PIL)."""
    from PIL import Image, ImageDraw

    height = frame.shape[0]
    size = max(8, round(height / 30))
    font = _font(size)
    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image, "RGBA")
    band = round(len(lines) * size * 1.3 + size * 0.5)
    draw.rectangle((0, 0, frame.shape[1], band), fill=(0, 0, 0, 150))
    for k, line in enumerate(lines):
        draw.text((round(size * 0.4), round(size * 0.25 + k * size * 1.3)), line, fill=(255, 255, 255, 255),
                  font=font)
    return np.asarray(image)


_FONTS: dict[int, object] = {}


def _font(size: int):
    from PIL import ImageFont

    if size not in _FONTS:
        try:
            _FONTS[size] = ImageFont.load_default(size=size)  # FreeType's bundled font (Pillow >= 10.1)
        except (TypeError, OSError, ImportError):
            _FONTS[size] = ImageFont.load_default()
    return _FONTS[size]
