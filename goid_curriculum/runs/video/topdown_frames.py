"""Frames of episodes drawn with matplotlib, no GL (`goid video --topdown`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from goid_curriculum.runs.video.clips import Episode
from goid_curriculum.runs.video.drawing import GOAL_RGBA, TRAIL_RGBA, draw_caption, view_bounds


class TopdownFrames:
    """Frames of episodes drawn with matplotlib, no GL.

    Walls, the goal as a circle of the success radius, the agent as a dot with its trail; the static
    parts are drawn once per clip and the dot and trail blitted onto them.
    """

    kind = "matplotlib"
    backend = "no GL"
    DPI = 100

    def __init__(self, task, width: int, height: int):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle, Rectangle

        from goid_curriculum.runs.plots import WALL_COLOUR, arena_for_env

        self.task, self.width, self.height = task, width, height
        self.figure = Figure(figsize=(width / self.DPI, height / self.DPI), dpi=self.DPI, facecolor="#f2f2f2")
        self.canvas = FigureCanvasAgg(self.figure)
        ax = self.figure.add_axes((0, 0, 1, 1))
        ax.set_axis_off()
        arena = arena_for_env(task.name)
        for cx, cy, hx, hy in arena.walls:
            ax.add_patch(Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, color=WALL_COLOUR, lw=0, zorder=2))
        ax.plot(*arena.start, marker="*", color="black", markersize=max(4, height / 50), zorder=3)
        # The view: goal space and walls with a margin, widened along one axis to the frame's aspect.
        low, high = view_bounds(task.name)
        centre, half = (low + high) / 2, (high - low) / 2 * 1.04
        half = np.maximum(half, (half[1] * width / height, half[0] * height / width))
        ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
        ax.set_ylim(centre[1] - half[1], centre[1] + half[1])
        ax.set_aspect("equal")
        self.goal = Circle((0, 0), task.success_radius, facecolor=GOAL_RGBA, edgecolor="#127a2a", lw=1,
                           zorder=3)  # above the walls: some labelled goals lie inside a wall cell
        ax.add_patch(self.goal)
        scale = height / 480
        (self.trail,) = ax.plot([], [], color=TRAIL_RGBA, lw=max(0.8, 2 * scale), animated=True, zorder=4)
        (self.dot,) = ax.plot([], [], marker="o", color="#e0661a", markeredgecolor="black",
                              markersize=max(3, 9 * scale), animated=True, zorder=5)
        self.ax = ax

    def frames(self, episode: Episode, indices: np.ndarray, lines: Sequence[str]):
        """Yield the captioned frame (H, W, 3) uint8 of each recorded state in `indices`."""
        self.goal.center = episode.goal.goal
        self.canvas.draw()
        background = self.canvas.copy_from_bbox(self.figure.bbox)
        positions = episode.positions
        for index in indices:
            self.canvas.restore_region(background)
            self.trail.set_data(positions[: index + 1, 0], positions[: index + 1, 1])
            self.dot.set_data([positions[index, 0]], [positions[index, 1]])
            self.ax.draw_artist(self.trail)
            self.ax.draw_artist(self.dot)
            pixels = np.asarray(self.canvas.buffer_rgba())[:, :, :3]
            yield draw_caption(np.ascontiguousarray(pixels), lines)

    def close(self) -> None:
        """Nothing to free (the figure is not registered with pyplot)."""
