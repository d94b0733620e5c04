"""The whole video: one clip per goal (its episode, then its frames), concatenated into one file."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from goid_curriculum.runs.video.clips import (
    ClipGoal,
    Episode,
    LoggedPolicy,
    caption_lines,
    frame_indices,
    frame_stride,
    run_episode,
)
from goid_curriculum.runs.video.mujoco_frames import MujocoFrames, disable_gl
from goid_curriculum.runs.video.topdown_frames import TopdownFrames
from goid_curriculum.runs.video.writer import VideoWriter, check_output


@dataclass(frozen=True)
class ClipStats:
    """What one clip took: frames rendered and the seconds spent rendering them (not encoding)."""

    number: int
    episode: Episode
    frames: int
    stride: int  # control steps per frame
    seconds: float

    @property
    def fps(self) -> float:
        """Frames rendered per second."""
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


@dataclass(frozen=True)
class VideoResult:
    """A written video: its clips, frames and timings."""

    path: Path
    clips: list[ClipStats]
    frames: int  # rendered
    stored_frames: int  # in the file: fewer in a GIF whose consecutive frames were identical
    render_seconds: float
    episode_seconds: float
    total_seconds: float
    width: int
    height: int
    fps: float

    @property
    def render_fps(self) -> float:
        """Frames rendered per second over all clips."""
        return self.frames / self.render_seconds if self.render_seconds > 0 else float("inf")


def make_video(task, policy: LoggedPolicy, goals: Sequence[ClipGoal], out: str | Path, *, width: int = 640,
               height: int = 480, fps: float = 25.0, every: int | None = None, topdown: bool = False,
               seed: int = 0, sample: bool = False, on_start=None, on_clip=None) -> VideoResult:
    """One clip per goal (episode, then its frames), concatenated into `out`.

    `every`: control steps per frame (default: real time at `fps`, see frame_stride). Clip k's
    episode uses seed + k - 1. `on_start(renderer)` is called once the renderer (MujocoFrames or
    TopdownFrames) exists, `on_clip(stats)` after each clip.
    """
    import time

    started = time.perf_counter()
    out = check_output(out, width, height, fps)
    if topdown:
        disable_gl()
    frames = (TopdownFrames if topdown else MujocoFrames)(task, width, height)
    writer = None
    clips: list[ClipStats] = []
    episode_seconds = 0.0
    try:
        writer = VideoWriter(out, fps)
        if on_start is not None:
            on_start(frames)
        for number, goal in enumerate(goals, start=1):
            tick = time.perf_counter()
            episode = run_episode(task, policy.actor, goal, seed=seed + number - 1, sample=sample)
            episode_seconds += time.perf_counter() - tick
            stride = every or frame_stride(episode.control_dt, fps)
            indices = frame_indices(episode.steps, stride)
            lines = caption_lines(policy.env, policy.iteration, episode)
            rendering = 0.0
            tick = time.perf_counter()
            for frame in frames.frames(episode, indices, lines):
                rendering += time.perf_counter() - tick
                writer.append(frame)
                tick = time.perf_counter()
            stats = ClipStats(number=number, episode=episode, frames=len(indices), stride=stride,
                              seconds=rendering)
            clips.append(stats)
            if on_clip is not None:
                on_clip(stats)
        path = writer.close()
        finished, writer = writer, None
        stored = finished.stored_frames()
    finally:
        if writer is not None:
            writer.abort()
        frames.close()
    total = sum(c.frames for c in clips)
    return VideoResult(path=path, clips=clips, frames=total, stored_frames=stored,
                       render_seconds=sum(c.seconds for c in clips), episode_seconds=episode_seconds,
                       total_seconds=time.perf_counter() - started,
                       width=width, height=height, fps=fps)
