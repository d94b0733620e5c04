"""Frames of episodes from MuJoCo's offscreen renderer: an orthographic camera straight down at the maze."""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Sequence

import numpy as np

from goid_curriculum.runs.video.clips import Episode, VideoError
from goid_curriculum.runs.video.drawing import (
    GOAL_RGBA,
    HALO_RGBA,
    MAX_TRAIL_SEGMENTS,
    TRAIL_RGBA,
    draw_caption,
    view_bounds,
)


def gl_backend() -> str:
    """MUJOCO_GL as MuJoCo will read it: set to egl (headless) when unset and mujoco is not imported yet."""
    if "mujoco" not in sys.modules:
        os.environ.setdefault("MUJOCO_GL", "egl")
    return os.environ.get("MUJOCO_GL", "") or "glfw"


def disable_gl() -> None:
    """MUJOCO_GL=disable before mujoco is imported: physics only, no GL library is loaded (--topdown)."""
    if "mujoco" not in sys.modules:
        os.environ["MUJOCO_GL"] = "disable"


class MujocoFrames:
    """Frames of episodes from MuJoCo's offscreen renderer, looking straight down at the whole maze.

    The task's own model (a copy built from its MJCF; the training model is untouched) with a
    larger offscreen buffer when needed; the goal is a translucent green column of the success radius,
    the agent has an orange halo and its path is a line, all added to the renderer's scene after
    `update_scene`. VideoError naming the GL backend when no GL context can be made.
    """

    kind = "MuJoCo"

    def __init__(self, task, width: int, height: int):
        backend = gl_backend()
        self.backend = f"MUJOCO_GL={backend}"
        try:
            import mujoco
        except RuntimeError as error:  # mujoco refuses an unknown MUJOCO_GL at import
            raise VideoError(f"MuJoCo cannot render with MUJOCO_GL={backend!r} ({error}); set MUJOCO_GL=egl "
                             f"(or osmesa), or use --topdown to draw without GL") from None
        self.mujoco = mujoco
        self.task = task
        model = mujoco.MjModel.from_xml_string(task.xml)
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
        # Lighting of this copy only, so that floor and wall tops differ: the point masses have no light
        # but the headlight, the ants a light from above that with the headlight washes both out.
        if model.nlight == 0:
            model.vis.headlight.ambient[:] = 0.45
            model.vis.headlight.diffuse[:] = 0.6
        else:
            model.light_diffuse[:] = 0.45
            model.vis.headlight.ambient[:] = 0.15
            model.vis.headlight.diffuse[:] = 0.25
        low, high = view_bounds(task.name)
        centre, half = (low + high) / 2, (high - low) / 2 * 1.04
        aspect = width / height
        boxes = model.geom_type == mujoco.mjtGeom.mjGEOM_BOX
        # The walls' tops: the height of the goal's column.
        self.wall_top = float((model.geom_pos[boxes, 2] + model.geom_size[boxes, 2]).max()) if boxes.any() else 0.0
        self.model, self.data = model, mujoco.MjData(model)
        try:
            self.renderer = mujoco.Renderer(model, height, width)
        except Exception as error:  # each backend fails its own way (ImportError, FatalError, ...)
            detail = str(error).splitlines()[0] if str(error) else ""
            raise VideoError(f"no GL context with MUJOCO_GL={backend} ({type(error).__name__}: {detail[:160]}); "
                             f"use --topdown to draw without GL") from None
        # No shadows: straight down under a light from above they hardly show, and cost 5x a frame.
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.lookat[:] = (centre[0], centre[1], 0.0)
        # An orthographic view straight down, like a map: every point at its x, y whatever its height. Its
        # height is 2 distance tan(fovy / 2), as a perspective view's at the lookat point.
        camera.orthographic = 1
        camera.distance = max(half[1], half[0] / aspect) / math.tan(math.radians(float(model.vis.global_.fovy)) / 2)
        camera.azimuth, camera.elevation = 90.0, -90.0  # +x to the right, +y up
        self.camera = camera
        # A ring around the agent, visible where the agent is a few pixels wide (the point mass).
        self.halo_radius = 0.03 * float(max(half))
        self.line_width = max(1.5, height / 200)  # pixels

    def frames(self, episode: Episode, indices: np.ndarray, lines: Sequence[str]):
        """Yield the captioned frame (H, W, 3) uint8 of each recorded state in `indices`."""
        mujoco, model, data, scene = self.mujoco, self.model, self.data, self.renderer.scene
        eye = np.eye(3).ravel()
        # The goal: a translucent column of the success radius up to just above the walls, so that a
        # goal inside a wall cell (the labeling has some) shows too.
        radius, half_height = self.task.success_radius, (self.wall_top + 0.02) / 2
        goal, disc = np.array([*episode.goal.goal, half_height]), np.array([radius, half_height, 0.0])
        halo = np.array([self.halo_radius, 0.003, 0.0])  # a cylinder's size: radius, half-height
        line = mujoco.mjtGeom.mjGEOM_LINE

        def add(geom_type, size, pos, rgba):
            if scene.ngeom >= scene.maxgeom:
                return None
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(geom, geom_type, size, pos, eye, np.asarray(rgba, dtype=np.float32))
            scene.ngeom += 1
            return geom

        for index in indices:
            data.qpos[:] = episode.qpos[index]
            mujoco.mj_forward(model, data)
            self.renderer.update_scene(data, camera=self.camera)
            add(mujoco.mjtGeom.mjGEOM_CYLINDER, disc, goal, GOAL_RGBA)
            x, y = episode.positions[index]
            add(mujoco.mjtGeom.mjGEOM_CYLINDER, halo, np.array([x, y, 0.008]), HALO_RGBA)
            # The path so far as line segments through at most MAX_TRAIL_SEGMENTS + 1 of its points.
            past = episode.positions[: index + 1]
            step = max(1, math.ceil((len(past) - 1) / MAX_TRAIL_SEGMENTS))
            points = past[::step] if (len(past) - 1) % step == 0 else np.vstack([past[::step], past[-1:]])
            for (x0, y0), (x1, y1) in zip(points[:-1], points[1:]):
                geom = add(line, np.zeros(3), np.zeros(3), TRAIL_RGBA)
                if geom is not None:
                    mujoco.mjv_connector(geom, line, self.line_width, np.array([x0, y0, 0.012]),
                                         np.array([x1, y1, 0.012]))
            yield draw_caption(self.renderer.render(), lines)

    def close(self) -> None:
        """Free the GL context."""
        self.renderer.close()
