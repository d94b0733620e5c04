"""`goid video`: a logged policy driving the task's MuJoCo model toward goals, written as MP4 or GIF."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from goid_curriculum.cli.main import CliError
from goid_curriculum.cli.paths import checked_output_file
from goid_curriculum.runs.train import ENVS


def ordinal(k: int) -> str:
    """1 -> '', 2 -> '2nd ', 3 -> '3rd ', 4 -> '4th ' (for 'every 2nd control step')."""
    if k == 1:
        return ""
    suffix = "th" if 10 <= k % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")
    return f"{k}{suffix} "


def cmd_video(args: argparse.Namespace) -> int:
    """Parse, read the run, render; a user error is one line on stderr and exit status 1."""
    from goid_curriculum.bag.reader import BagError
    from goid_curriculum.runs.video import VideoError

    try:
        return run_video(args)
    except (VideoError, BagError) as error:
        print(f"goid video: error: {str(error).splitlines()[0]}", file=sys.stderr)
        return 1


def run_video(args: argparse.Namespace) -> int:
    """`goid video` after parsing: every check that needs no rendering first, then the clips."""
    from goid_curriculum.common.tasks import make_task
    from goid_curriculum.runs.video import (
        GIVEN,
        ClipGoal,
        VideoError,
        check_output,
        labelled_goals,
        make_video,
        parse_goal,
        parse_labels,
        policy_of_iteration,
    )

    if not args.run.exists():
        raise VideoError(f"{args.run} does not exist; give a run directory (bags/NAME) or a bag")
    if args.clips < 1:
        raise VideoError(f"--clips {args.clips} must be at least 1")
    if args.every is not None and args.every < 1:
        raise VideoError(f"--every {args.every} must be at least 1")
    goal = parse_goal(args.goal) if args.goal is not None else None
    labels = parse_labels(args.goals) if goal is None else []
    check_output(args.output, args.width, args.height, args.fps)
    try:
        checked_output_file(args.output, "-o")
    except CliError as error:
        raise VideoError(str(error)) from None

    policy = policy_of_iteration(args.run, args.iteration, env=args.env)
    task = make_task(policy.env)
    if goal is not None:
        feasible = bool(task.is_feasible([goal])[0])
        goals = [ClipGoal(goal=goal, label=GIVEN, feasible=feasible)] * args.clips
        if not feasible:
            print(f"note: goal ({goal[0]:g}, {goal[1]:g}) is outside {policy.env}'s feasible goals "
                  f"(a wall or out of bounds); rendering it anyway", file=sys.stderr)
    else:
        goals, missing = labelled_goals(args.run, args.iteration, labels, clips=args.clips, seed=args.seed,
                                        task=task)
        for name in missing:
            print(f"note: iteration {args.iteration} has no {name} goals; no {name} clip", file=sys.stderr)

    def on_start(renderer) -> None:
        how = "sampled actions" if args.sample else "mean actions"
        print(f"{policy.env}: policy version {policy.version} (iteration {policy.iteration}), {how}; "
              f"{len(goals)} clip{'s' * (len(goals) != 1)} at {args.width}x{args.height}, {args.fps:g} fps, "
              f"drawn with {renderer.kind} ({renderer.backend})", flush=True)

    def on_clip(stats) -> None:
        episode = stats.episode
        print(f"clip {stats.number}/{len(goals)} {episode.goal.describe()}: {episode.outcome()}; "
              f"{stats.frames} frames (every {ordinal(stats.stride)}step of {episode.control_dt:g} s) rendered in "
              f"{stats.seconds:.2f} s ({stats.fps:.1f} frames/s)", flush=True)

    try:
        result = make_video(task, policy, goals, args.output, width=args.width, height=args.height, fps=args.fps,
                            every=args.every, topdown=args.topdown, seed=args.seed, sample=args.sample,
                            on_start=on_start, on_clip=on_clip)
    except OSError as error:  # the encoder's pipe, a disk that fills while writing
        raise VideoError(f"-o {args.output}: the video could not be written ({error.strerror or error})") from None
    print(f"total: {result.frames} frames rendered in {result.render_seconds:.2f} s "
          f"({result.render_fps:.1f} frames/s); episodes {result.episode_seconds:.2f} s, "
          f"all {result.total_seconds:.2f} s")
    merged = (f" ({result.stored_frames} stored: the GIF merges identical consecutive frames)"
              if result.stored_frames != result.frames else "")
    print(f"wrote {result.path}: {result.frames} frames{merged}, {result.width}x{result.height}, {result.fps:g} fps, "
          f"{result.frames / result.fps:.1f} s")
    return 0


def register(subparsers) -> None:
    """Add video to `goid`."""
    video = subparsers.add_parser(
        "video", help="video of a logged policy reaching goals (MP4 or GIF)",
        description="Drive the task's MuJoCo model with the policy /learner/policy logged for an iteration, "
                    "one clip per goal (goals of that iteration's labeling, or one you give), captioned with "
                    "goal, label and outcome. Renders with MuJoCo's offscreen renderer (MUJOCO_GL, egl "
                    "by default) or, with --topdown, with matplotlib and no GL.")
    video.add_argument("run", type=Path, metavar="RUN_OR_BAG")
    video.add_argument("--iteration", type=int, required=True, help="outer iteration whose policy drives")
    which = video.add_mutually_exclusive_group()
    which.add_argument("--goals", default="easy,goid,hard", metavar="LABELS",
                       help="labels of the iteration's goals to show, comma-separated: easy, goid, hard "
                            "(default all three; a label without goals is skipped with a note)")
    which.add_argument("--goal", metavar="X,Y", help="one goal instead, e.g. --goal 1,0")
    video.add_argument("--clips", type=int, default=1,
                       help="clips per label (goals drawn with --seed), or per --goal (default 1)")
    video.add_argument("--seed", type=int, default=0, help="goal choice, reset noise and --sample noise (default 0)")
    video.add_argument("--sample", action="store_true",
                       help="sample actions from the Gaussian policy (default: its mean action)")
    video.add_argument("--topdown", action="store_true",
                       help="draw the trajectory over the maze with matplotlib: no GL needed")
    video.add_argument("--width", type=int, default=640, help="frame width in pixels (default 640)")
    video.add_argument("--height", type=int, default=480, help="frame height in pixels (default 480)")
    video.add_argument("--fps", type=float, default=25.0, help="frames per second of the video (default 25)")
    video.add_argument("--every", type=int, metavar="K",
                       help="a frame every K control steps (default: real time at --fps, e.g. K=2 for "
                            "point_mass_multipath's 0.02 s steps at 25 fps)")
    video.add_argument("--env", choices=ENVS, help="override the env recorded in the bag")
    video.add_argument("-o", "--output", type=Path, required=True, help="the video: NAME.mp4 or NAME.gif")
    video.set_defaults(func=cmd_video)
