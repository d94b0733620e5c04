"""`goid info`, `goid export`, `goid record` and `goid replay`: the bag commands.

Three layers: `register` builds the parsers, the `*_command` functions take typed arguments and turn
library errors into one-line CliErrors (exit status 2), and goid_curriculum.bag does the work. A bag
that opened but fails while verified or played is one line too, with exit status 1.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

from goid_curriculum.bag.export import FORMATS, export_topic
from goid_curriculum.bag.info import describe_bag
from goid_curriculum.bag.reader import Bag, BagError, open_bag
from goid_curriculum.cli.main import CliError
from goid_curriculum.cli.paths import checked_output_file


def _open(path: str) -> Bag:
    try:
        return open_bag(path)
    except BagError as exc:
        raise CliError(str(exc)) from None


def _failed(command: str, error: Exception) -> int:
    """One line for a bag that opened but failed while being read or played: exit status 1, not 2."""
    print(f"goid {command}: error: {error}", file=sys.stderr)
    return 1


def info_command(bag_path: str, verify: bool = False) -> int:
    """Print a `ros2 bag info`-style description of a bag directory, an .mcap file, or each bag of a run.

    With `verify`, every chunk is read and every message decoded first; the first that cannot be is
    one line on stderr and exit status 1.
    """
    from goid_curriculum.runs.run_data import bag_paths

    bags = bag_paths(bag_path)
    if not bags:
        raise CliError(f"{bag_path} is a run directory without bags yet; it has not recorded anything")
    for index, path in enumerate(bags):
        bag = _open(str(path))
        if verify:
            try:
                bag.verify()
            except BagError as exc:
                return _failed("info", exc)
        if len(bags) > 1 or str(path) != str(bag_path):
            print(f"{'' if index == 0 else chr(10)}Bag: {path}")
        print(describe_bag(bag, verified=verify))
    return 0


def export_command(bag_path: str, topic: str, fmt: str, output: str | None) -> int:
    """Write one topic of a bag as CSV or JSON lines to `output` (stdout when None)."""
    bag = _open(bag_path)
    if topic not in bag.topics:
        raise CliError(
            f"topic {topic} is not in {bag_path}; its topics are: {', '.join(bag.topics) or 'none'}"
        )
    if fmt not in FORMATS:
        raise CliError(f"format {fmt!r} is unknown; use one of {', '.join(FORMATS)}")
    out_path = checked_output_file(output, "--output") if output is not None else None
    try:
        if out_path is None:
            try:
                count = export_topic(bag, topic, sys.stdout, fmt)
                sys.stdout.flush()
            except BrokenPipeError:
                # A reader such as `head` closed the pipe: stop quietly, as other CLI tools do.
                sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - replaces the closed stdout for exit
                return 0
        else:
            # Written under a temporary name and renamed when complete: a failed export leaves no file.
            partial = out_path.with_name(f".{out_path.name}.partial")
            try:
                with open(partial, "w", newline="") as out:
                    count = export_topic(bag, topic, out, fmt)
                os.replace(partial, out_path)
            finally:
                partial.unlink(missing_ok=True)
    except BagError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"--output {output}: {exc.strerror or exc}") from None
    print(f"exported {count} rows of {topic}", file=sys.stderr)
    return 0


def _compile(patterns: list[str] | None, flag: str) -> list[re.Pattern[str]]:
    compiled = []
    for pattern in patterns or []:
        try:
            compiled.append(re.compile(pattern))
        except re.error as exc:
            raise CliError(f"{flag} {pattern!r} is not a valid regular expression ({exc})") from None
    return compiled


def record_command(
    out_dir: str, include: list[str] | None, exclude: list[str] | None, ros_args: list[str]
) -> int:
    """Record every topic of the graph (filtered by regex) into a new bag until SIGINT/SIGTERM."""
    from goid_curriculum.bag import recorder_node  # imports the ROS runtime only when recording

    if Path(out_dir).exists():
        raise CliError(f"{out_dir} already exists; choose a new bag path (bags are never overwritten)")
    _compile(include, "--include")
    _compile(exclude, "--exclude")
    return recorder_node.run(out_dir, include=include, exclude=exclude, ros_args=ros_args)


def replay_command(
    bag_path: str,
    rate: float,
    topics: list[str] | None,
    start_offset: float,
    loop: bool,
    ros_args: list[str],
    wait_for_subscribers: float = 0.0,
) -> int:
    """Republish a bag with its recorded QoS and timing until done (or SIGINT with --loop)."""
    from goid_curriculum.bag import replay  # imports the ROS runtime only when replaying

    if not rate > 0:
        raise CliError(f"--rate {rate} must be > 0 (1 is recorded speed)")
    if start_offset < 0:
        raise CliError(f"--start-offset {start_offset} must be >= 0 seconds")
    if wait_for_subscribers < 0:
        raise CliError(f"--wait-for-subscribers {wait_for_subscribers} must be >= 0 seconds")
    bag = _open(bag_path)
    for topic in topics or []:
        if topic not in bag.topics:
            raise CliError(f"topic {topic} is not in {bag_path}; its topics are: {', '.join(bag.topics)}")
    try:
        return replay.run(
            bag,
            rate=rate,
            topics=topics,
            start_offset_s=start_offset,
            loop=loop,
            wait_for_subscribers_s=wait_for_subscribers,
            ros_args=ros_args,
        )
    except replay.ReplayError as exc:
        return _failed("replay", exc)
    except BagError as exc:
        raise CliError(str(exc)) from None


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add info, export, record and replay to the `goid` parser."""
    info = subparsers.add_parser("info", help="describe a bag (like ros2 bag info)")
    info.add_argument("bag", help="bag directory or .mcap file")
    info.add_argument(
        "--verify",
        action="store_true",
        help="read every chunk and decode every message; exit 1 naming the first that cannot be",
    )
    info.set_defaults(func=lambda args: info_command(args.bag, args.verify))

    export = subparsers.add_parser("export", help="write one topic of a bag as CSV or JSON lines")
    export.add_argument("bag", help="bag directory or .mcap file")
    export.add_argument("--topic", required=True, help="topic to export, e.g. /learner/stats")
    export.add_argument("--format", choices=FORMATS, default="csv", help="output format (default csv)")
    export.add_argument("--output", "-o", default=None, help="output file (default stdout)")
    export.set_defaults(func=lambda args: export_command(args.bag, args.topic, args.format, args.output))

    record = subparsers.add_parser(
        "record",
        help="record every topic of the graph into a bag (like ros2 bag record -a)",
        epilog="ROS arguments (domain remaps, parameters) go after --ros-args.",
    )
    record.add_argument("output", help="new bag directory to create")
    record.add_argument("--include", "-e", action="append", help="record only topics matching this regex")
    record.add_argument("--exclude", "-x", action="append", help="skip topics matching this regex")
    record.set_defaults(
        func=lambda args: record_command(args.output, args.include, args.exclude, args.ros_args)
    )

    replay = subparsers.add_parser(
        "replay", help="republish a bag with its QoS and timing (like ros2 bag play)"
    )
    replay.add_argument("bag", help="bag directory or .mcap file")
    replay.add_argument("--rate", "-r", type=float, default=1.0, help="playback speed factor (default 1)")
    replay.add_argument("--topics", nargs="+", default=None, help="replay only these topics")
    replay.add_argument(
        "--start-offset", type=float, default=0.0, help="skip this many seconds from the start (default 0)"
    )
    replay.add_argument("--loop", "-l", action="store_true", help="play again from the start until SIGINT")
    replay.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="before playing, wait up to this long for every topic to have a subscriber (default 0)",
    )
    replay.set_defaults(
        func=lambda args: replay_command(
            args.bag,
            args.rate,
            args.topics,
            args.start_offset,
            args.loop,
            args.ros_args,
            args.wait_for_subscribers,
        )
    )
    for parser in (record, replay):
        # Everything after --ros-args goes to the ROS runtime, as with `ros2 run`.
        parser.add_argument(
            "--ros-args",
            dest="ros_args",
            nargs=argparse.REMAINDER,
            default=[],
            help="ROS arguments (e.g. -r __ns:=/x -p name:=value); must come last",
        )
