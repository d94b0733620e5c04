"""`goid video`: the logged policy of one iteration driving the task's MuJoCo model toward goals, as a video.

Pure pieces, each usable alone: `clips` (the goals, the logged policy, one episode, which states become
frames), the two frame sources `mujoco_frames.MujocoFrames` (MuJoCo's offscreen renderer, the goal and
the agent's trail drawn into the scene) and `topdown_frames.TopdownFrames` (matplotlib, no GL), both
captioned by `drawing`, the clip writer `writer.VideoWriter`, and `make.make_video`, which joins them.
"""

from goid_curriculum.runs.video.clips import (
    GIVEN,
    LABEL_CODES,
    ClipGoal,
    Episode,
    LoggedPolicy,
    VideoError,
    frame_indices,
    frame_stride,
    iteration_ranges,
    labelled_goals,
    parse_goal,
    parse_labels,
    policy_of_iteration,
    run_episode,
)
from goid_curriculum.runs.video.make import ClipStats, VideoResult, make_video
from goid_curriculum.runs.video.mujoco_frames import MujocoFrames
from goid_curriculum.runs.video.topdown_frames import TopdownFrames
from goid_curriculum.runs.video.writer import VIDEO_SUFFIXES, VideoWriter, check_output

__all__ = [
    "GIVEN",
    "LABEL_CODES",
    "VIDEO_SUFFIXES",
    "ClipGoal",
    "ClipStats",
    "Episode",
    "LoggedPolicy",
    "MujocoFrames",
    "TopdownFrames",
    "VideoError",
    "VideoResult",
    "VideoWriter",
    "check_output",
    "frame_indices",
    "frame_stride",
    "iteration_ranges",
    "labelled_goals",
    "make_video",
    "parse_goal",
    "parse_labels",
    "policy_of_iteration",
    "run_episode",
]
