"""`goid video`: a tiny `goid train` run, then videos of its logged policies (MP4, GIF, --topdown without GL).

The run is a `goid` subprocess on loopback DDS in its own domain (point mass, tiny budget, 2 iterations
of 2 updates); each `goid video` that renders is a subprocess too, since MuJoCo reads MUJOCO_GL once,
when it is first imported. The commands that fail before rendering run in this process.
"""

from __future__ import annotations

import ctypes.util
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from e2e_helpers import TINY_BUDGET, run_goid

from goid_curriculum.bag.reader import open_bag
from goid_curriculum.bag.writer import BagWriter
from goid_curriculum.cli.main import main as goid_main
from goid_curriculum.common.tasks import make_task
from goid_curriculum.curriculum.labels import LABEL_NAMES
from goid_curriculum.runs.run_data import POLICY_TOPIC, load_run
from goid_curriculum.runs.video import (
    ClipGoal,
    Episode,
    TopdownFrames,
    VideoError,
    frame_indices,
    frame_stride,
    iteration_ranges,
    parse_goal,
    parse_labels,
)

e2e = pytest.mark.e2e
UPDATES = 2  # K: TRPO updates per outer iteration, as tests/test_train.py runs them

WROTE = re.compile(r"^wrote (?P<path>\S+): (?P<frames>\d+) frames(?: \((?P<stored>\d+) stored[^)]*\))?, "
                   r"(?P<width>\d+)x(?P<height>\d+), (?P<fps>[\d.]+) fps", re.M)
CLIP = re.compile(r"^clip (?P<number>\d+)/(?P<clips>\d+) (?P<goal>.+?): (?P<outcome>.+); (?P<frames>\d+) frames "
                  r"\(every .*\) rendered in (?P<seconds>[\d.]+) s \((?P<fps>[\d.]+) frames/s\)$", re.M)
TOTAL = re.compile(r"^total: (?P<frames>\d+) frames rendered in (?P<seconds>[\d.]+) s \((?P<fps>[\d.]+) frames/s\)",
                   re.M)


@pytest.fixture(scope="module")
def trained_run(ros_module_env, tmp_path_factory):
    """One `goid train --iterations 2` run (policies of iterations 0..2) for every test here."""
    run_dir = tmp_path_factory.mktemp("video") / "run"
    result = run_goid(ros_module_env, "train", *TINY_BUDGET, "--updates-per-iteration", str(UPDATES),
                      "--iterations", "2", "--out", str(run_dir))
    assert result.returncode == 0, result.stderr[-3000:]
    return run_dir


def goid_video(env: dict[str, str], run_dir: Path, *args: str, gl: str = "egl"):
    """`goid video RUN ARGS` as a subprocess with MUJOCO_GL=gl."""
    return run_goid({**env, "MUJOCO_GL": gl}, "video", str(run_dir), *args, timeout=180)


def measured(stdout: str) -> tuple[re.Match, list[re.Match], re.Match]:
    """The command's wrote line, clip lines and total line; the clips add up to the total."""
    wrote, total = WROTE.search(stdout), TOTAL.search(stdout)
    clips = list(CLIP.finditer(stdout))
    assert wrote and total and clips, stdout
    assert sum(int(c["frames"]) for c in clips) == int(total["frames"]) == int(wrote["frames"])
    assert all(float(c["fps"]) > 0 for c in clips) and float(total["fps"]) > 0
    return wrote, clips, total


def read_frames(path: Path) -> np.ndarray:
    """Every frame of a video file, (N, H, W, 3) uint8, read back with imageio."""
    import imageio.v2 as imageio

    reader = imageio.get_reader(path)
    try:
        return np.stack([np.asarray(frame)[..., :3] for frame in reader])
    finally:
        reader.close()


def assert_moving_frames(frames: np.ndarray) -> None:
    """Frames that show something (the maze) and an agent that moves between them."""
    assert all(frame.std() > 20 for frame in frames), "a blank frame"
    # Pixels that change by more than the codec's noise between consecutive frames.
    changed = (np.abs(np.diff(frames.astype(int), axis=0)).max(axis=-1) > 40).sum(axis=(1, 2))
    assert np.mean(changed >= 3) >= 0.75, f"consecutive frames barely differ: {changed.tolist()}"
    assert (np.abs(frames[-1].astype(int) - frames[0]).max(axis=-1) > 40).sum() > 20


def one_error_line(result, *needles: str) -> str:
    """The failed command's stderr: exit 1, one line naming every needle, no traceback."""
    assert result.returncode == 1, (result.returncode, result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("goid video: error: "), result.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


# -- pure pieces ---------------------------------------------------------------------------------

def test_parsing_and_frame_choice():
    assert parse_goal("1,0") == (1.0, 0.0) and parse_goal(" -2.5 , 3e0") == (-2.5, 3.0)
    for bad in ("1", "1,2,3", "a,b", "nan,0", ""):
        with pytest.raises(VideoError, match="--goal"):
            parse_goal(bad)
    assert parse_labels("GOID, easy,goid") == ["goid", "easy"]
    with pytest.raises(VideoError, match="'medium'"):
        parse_labels("easy,medium")
    assert iteration_ranges([0, 1, 2, 5, 7, 8]) == "0..2, 5, 7..8" and iteration_ranges([]) == "none"
    # point_mass_multipath: 0.02 s per action, so 25 fps real time is every 2nd state; ants 0.05 s: every one.
    assert frame_stride(0.02, 25) == 2 and frame_stride(0.05, 25) == 1 and frame_stride(0.02, 5) == 10
    assert frame_indices(400, 10).tolist() == list(range(0, 401, 10))
    assert frame_indices(25, 10).tolist() == [0, 10, 20, 25] and frame_indices(0, 3).tolist() == [0]


def test_topdown_frames_are_drawn_at_the_asked_size():
    task = make_task("point_mass_multipath")
    path = np.linspace([0.0, 0.0], [2.0, 0.5], 21)
    episode = Episode(goal=ClipGoal((4.0, 0.0), "goid", 0.5), qpos=path, reached=False, unhealthy=False,
                      control_dt=0.02)
    frames = np.stack(list(TopdownFrames(task, 90, 64).frames(episode, np.array([0, 10, 20]), ["a", "b"])))
    assert frames.shape == (3, 64, 90, 3) and frames.dtype == np.uint8
    assert_moving_frames(frames)


# -- end to end ----------------------------------------------------------------------------------

@e2e
def test_mp4_of_one_goal_matches_what_the_command_says(trained_run, ros_module_env, tmp_path):
    out = tmp_path / "x.mp4"
    # --sample: the tiny run's mean action moves the point about 0.1 m in 400 steps, too little to see.
    result = goid_video(ros_module_env, trained_run, "--iteration", "1", "--goal", "1,0", "--sample",
                        "--width", "320", "--height", "240", "--every", "20", "-o", str(out))
    assert result.returncode == 0, result.stderr[-3000:]
    assert "drawn with MuJoCo (MUJOCO_GL=egl)" in result.stdout
    assert f"policy version {UPDATES} (iteration 1), sampled actions" in result.stdout
    wrote, clips, _ = measured(result.stdout)
    assert len(clips) == 1 and clips[0]["goal"] == "goal (1.00, 0.00)"
    assert Path(wrote["path"]) == out and (int(wrote["width"]), int(wrote["height"])) == (320, 240)
    frames = read_frames(out)
    assert frames.shape == (int(wrote["frames"]), 240, 320, 3)
    assert_moving_frames(frames)
    assert not list(tmp_path.glob(".*partial*"))


@e2e
def test_topdown_needs_no_gl(trained_run, ros_module_env, tmp_path):
    out = tmp_path / "top.mp4"
    # MuJoCo refuses to even import with an unknown MUJOCO_GL; --topdown never asks it for GL.
    result = goid_video(ros_module_env, trained_run, "--iteration", "1", "--goal", "1,0", "--sample", "--topdown",
                        "--width", "320", "--height", "240", "--every", "20", "-o", str(out), gl="bogus")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "drawn with matplotlib (no GL)" in result.stdout
    wrote, clips, _ = measured(result.stdout)
    frames = read_frames(out)
    assert frames.shape == (int(wrote["frames"]), 240, 320, 3)
    assert_moving_frames(frames)


@e2e
def test_without_a_gl_context_one_line_names_the_backend_and_topdown(trained_run, ros_module_env, tmp_path):
    out = tmp_path / "none.mp4"
    result = goid_video(ros_module_env, trained_run, "--iteration", "1", "--goal", "1,0", "-o", str(out), gl="bogus")
    one_error_line(result, "MUJOCO_GL='bogus'", "--topdown")
    if ctypes.util.find_library("OSMesa") is None:  # an installed backend whose library is missing
        result = goid_video(ros_module_env, trained_run, "--iteration", "1", "--goal", "1,0", "-o", str(out),
                            gl="osmesa")
        one_error_line(result, "MUJOCO_GL=osmesa", "--topdown")
    assert not out.exists() and not list(tmp_path.iterdir())


@e2e
def test_goals_by_label_one_clip_per_available_label(trained_run, ros_module_env, tmp_path):
    _, _, codes = load_run(trained_run).labels[1]
    available = [name for name in ("easy", "goid", "hard")
                 if np.any(codes == next(c for c, n in LABEL_NAMES.items() if n == name))]
    out = tmp_path / "labels.mp4"
    result = goid_video(ros_module_env, trained_run, "--iteration", "1", "--goals", "easy,goid,hard",
                        "--width", "96", "--height", "64", "--fps", "5", "-o", str(out))
    assert result.returncode == 0, result.stderr[-3000:]
    wrote, clips, _ = measured(result.stdout)
    assert [c["goal"].split()[0] for c in clips] == available
    assert all(c["clips"] == str(len(available)) for c in clips)
    for name in {"easy", "goid", "hard"} - set(available):
        assert f"note: iteration 1 has no {name} goals; no {name} clip" in result.stderr
    assert read_frames(out).shape == (int(wrote["frames"]), 64, 96, 3)


@e2e
def test_gif_output(trained_run, ros_module_env, tmp_path):
    from PIL import Image

    out = tmp_path / "x.gif"
    result = goid_video(ros_module_env, trained_run, "--iteration", "2", "--goal", "1,0", "--sample", "--topdown",
                        "--width", "160", "--height", "120", "--every", "20", "--fps", "10", "-o", str(out))
    assert result.returncode == 0, result.stderr[-3000:]
    wrote, _, _ = measured(result.stdout)
    frames = read_frames(out)
    # Pillow merges identical consecutive GIF frames into one longer one; the command says how many it kept.
    assert len(frames) == int(wrote["stored"] or wrote["frames"]) and frames.shape[1:] == (120, 160, 3)
    with Image.open(out) as image:
        durations = []
        for k in range(image.n_frames):
            image.seek(k)
            durations.append(image.info["duration"])
    assert sum(durations) == pytest.approx(int(wrote["frames"]) * 100, abs=10 * len(durations))


@e2e
def test_bad_values_are_one_line_and_exit_1(trained_run, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")
    out = str(tmp_path / "x.mp4")

    def fails(*args: str) -> str:
        code = goid_main(["video", str(trained_run), *args, "-o", out])
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert code == 1 and len(lines) == 1 and lines[0].startswith("goid video: error: "), captured
        return lines[0]

    line = fails("--iteration", "7", "--goal", "1,0")
    assert "--iteration 7" in line and "iterations 0..2" in line
    assert "iterations 0..2" in fails("--iteration", "-1", "--goal", "1,0")
    assert "'1'" in fails("--iteration", "1", "--goal", "1")
    assert "'a,b'" in fails("--iteration", "1", "--goal", "a,b")
    assert "'medium'" in fails("--iteration", "1", "--goals", "easy,medium")
    _, _, codes = load_run(trained_run).labels[1]
    missing = [name for code, name in LABEL_NAMES.items() if name != "unlabeled" and not np.any(codes == code)]
    for name in missing:  # the tiny run labels every goal easy
        line = fails("--iteration", "1", "--goals", name)
        assert f"--goals {name}" in line and "iteration 1 has no goals of that label" in line
    assert "--width 95" in fails("--iteration", "1", "--goal", "1,0", "--width", "95")
    assert not Path(out).exists()


@e2e
def test_a_run_without_policies_is_one_line_and_exit_1(trained_run, tmp_path, capsys):
    # The same run with every topic but /learner/policy, as a recording without the learner's topics.
    run_dir = tmp_path / "no_policies"
    run_dir.mkdir()
    shutil.copy(trained_run / "run.json", run_dir / "run.json")
    with open_bag(trained_run / "bag") as bag, BagWriter(run_dir / "bag") as writer:
        for name, info in bag.topics.items():
            if name != POLICY_TOPIC:
                writer.add_topic(name, info.type, **({"qos": info.qos} if info.qos else {}))
        for item in bag.messages(decode=False):
            if item.topic != POLICY_TOPIC:
                writer.write(item.topic, item.data, item.log_time_ns, item.publish_time_ns)
    assert goid_main(["video", str(run_dir), "--iteration", "1", "-o", str(tmp_path / "x.mp4")]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and POLICY_TOPIC in lines[0] and str(run_dir) in lines[0], lines
