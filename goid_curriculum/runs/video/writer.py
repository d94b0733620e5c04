"""The clip writer: MP4 (H.264 through imageio-ffmpeg) or GIF (pillow), under a temporary name until complete."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from goid_curriculum.runs.video.clips import VideoError

VIDEO_SUFFIXES = (".mp4", ".gif")


def check_output(path: str | Path, width: int, height: int, fps: float) -> Path:
    """The output path, checked with the frame size and rate before anything is rendered."""
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise VideoError(f"-o {path}: the name must end in {' or '.join(VIDEO_SUFFIXES)}")
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise VideoError(f"--width {width} --height {height}: each must be 16..4096 pixels")
    if path.suffix.lower() == ".mp4" and (width % 2 or height % 2):
        raise VideoError(f"--width {width} --height {height}: MP4 (H.264, 4:2:0) needs even sizes")
    if not 0 < fps <= 120:
        raise VideoError(f"--fps {fps:g} must be in (0, 120]")
    if not path.parent.is_dir():
        raise VideoError(f"-o {path}: the directory {path.parent} does not exist")
    return path


class VideoWriter:
    """Frames appended one by one to an MP4 (libx264) or a GIF; the file appears under its name on close."""

    def __init__(self, path: str | Path, fps: float):
        import imageio.v2 as imageio

        self.path = Path(path)
        self.partial = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.frames = 0
        if self.path.suffix.lower() == ".gif":
            self.writer = imageio.get_writer(self.partial, mode="I", duration=1000.0 / fps, loop=0)
        else:
            self.writer = imageio.get_writer(self.partial, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                             quality=8, pixelformat="yuv420p", macro_block_size=1)

    def append(self, frame: np.ndarray) -> None:
        """Add one (H, W, 3) uint8 frame."""
        self.writer.append_data(frame)
        self.frames += 1

    def close(self) -> Path:
        """Finish the file and give it its name."""
        self.writer.close()
        os.replace(self.partial, self.path)
        return self.path

    def stored_frames(self) -> int:
        """Frames the finished file holds: a GIF merges identical consecutive frames (Pillow), an MP4 keeps all."""
        if self.path.suffix.lower() != ".gif":
            return self.frames
        from PIL import Image

        with Image.open(self.path) as image:
            return int(image.n_frames)

    def abort(self) -> None:
        """Drop the unfinished file."""
        try:
            self.writer.close()
        except Exception:  # noqa: BLE001 - the file is being thrown away
            pass
        self.partial.unlink(missing_ok=True)
