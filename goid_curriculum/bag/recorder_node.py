"""`recorder_node`: record every topic of the graph into a rosbag2 MCAP bag until SIGINT/SIGTERM.

    recorder_node --output bags/run1 --include '^/curriculum/' --ros-args -r __ns:=/lab
    ros2 run goid_curriculum recorder_node --ros-args -p output:=bags/run1

SIGINT / SIGTERM finish the bag (summary, metadata.yaml); any number of them: a Ctrl-C under
`ros2 launch` sends two (the terminal's and launch's own), and neither a second nor a SIGTERM after
it cuts the finishing short. After a SIGKILL the bag still reads up to its last flushed chunk
(`goid info` says it was recovered).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import faulthandler
import re
import signal
import sys
import threading
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from goid_curriculum import ros
from goid_curriculum.bag.recorder import Recorder
from goid_curriculum.bag.writer import BagWriteError
from goid_curriculum.ros.context import current_context
from goid_curriculum.ros.shell import exit_now, teardown_watchdog


def _regex(value: str) -> bool | str:
    try:
        re.compile(value)
    except re.error as exc:
        return f"is not a valid regular expression ({exc})"
    return True


@dataclass(frozen=True)
class RecorderParams:
    """The recorder's parameters, read once at start-up."""

    output: str = ""
    include: str = ""
    exclude: str = ""
    flush_interval_s: float = 1.0
    chunk_size: int = 1024 * 1024
    discovery_period_s: float = 0.1


PARAMETERS: dict[str, tuple[str, Any]] = {
    "output": ("new bag directory; empty = bags/rosbag2_<date>_<time>", lambda v: True),
    "include": ("record only topics matching this regex; empty = all non-hidden topics", _regex),
    "exclude": ("skip topics matching this regex; empty = none", _regex),
    "flush_interval_s": (
        "close a chunk at least this often, so a killed recorder loses little",
        lambda v: v > 0 or "must be > 0",
    ),
    "chunk_size": ("close a chunk once it holds this many bytes", lambda v: v > 0 or "must be > 0"),
    "discovery_period_s": ("how often to look for new topics", lambda v: v > 0 or "must be > 0"),
}


def default_output() -> str:
    """`bags/rosbag2_YYYY_MM_DD-HH_MM_SS`, the name `ros2 bag record` would pick."""
    return str(Path("bags") / datetime.datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))


class RecorderNode(ros.Node):
    """A node that records the graph with a Recorder; destroy_node() finishes the bag."""

    def __init__(
        self,
        name: str = "recorder",
        namespace: str | None = None,
        cli_args: list[str] | None = None,
        parameter_overrides: dict[str, Any] | None = None,
    ) -> None:
        """Declare and read the parameters, then start recording."""
        super().__init__(
            name, namespace=namespace, cli_args=cli_args, parameter_overrides=parameter_overrides
        )
        defaults = RecorderParams()
        values = {}
        for field in fields(RecorderParams):
            description, validator = PARAMETERS[field.name]
            parameter = self.declare_parameter(
                field.name, getattr(defaults, field.name), description=description, validator=validator
            )
            values[field.name] = parameter.value
        self.params = RecorderParams(**values)
        self.recorder = Recorder(
            self,
            self.params.output or default_output(),
            include=[self.params.include] if self.params.include else None,
            exclude=[self.params.exclude] if self.params.exclude else None,
            discovery_period_s=self.params.discovery_period_s,
            flush_interval_s=self.params.flush_interval_s,
            chunk_size=self.params.chunk_size,
        )
        self.recorder.start()

    def destroy_node(self) -> None:
        """Finish the bag, then destroy the node."""
        self.recorder.stop()
        super().destroy_node()


def build_parser() -> argparse.ArgumentParser:
    """The `recorder_node` command line; each flag sets the parameter of the same name."""
    parser = argparse.ArgumentParser(
        prog="recorder_node",
        description="Record every topic of the ROS 2 graph into a rosbag2 MCAP bag (ros2 bag record -a).",
        epilog="ROS arguments go after --ros-args, e.g. --ros-args -p output:=bags/run1 -r __ns:=/lab",
    )
    defaults = RecorderParams()
    for field in fields(RecorderParams):
        description, _ = PARAMETERS[field.name]
        parser.add_argument(
            f"--{field.name.replace('_', '-')}",
            dest=field.name,
            type=type(getattr(defaults, field.name)),
            default=None,
            help=f"{description} (parameter {field.name}, default {getattr(defaults, field.name)!r})",
        )
    return parser


def run(
    output: str | None,
    include: list[str] | None = None,
    exclude: list[str] | None = None,
    ros_args: list[str] | None = None,
) -> int:
    """Record until SIGINT/SIGTERM (used by `goid record`); returns an exit code."""
    overrides: dict[str, Any] = {}
    if output:
        overrides["output"] = output
    if include:
        overrides["include"] = "|".join(f"(?:{pattern})" for pattern in include)
    if exclude:
        overrides["exclude"] = "|".join(f"(?:{pattern})" for pattern in exclude)
    return _record(list(ros_args or []), overrides)


def _request_shutdown(_signum: int, _frame: Any) -> None:
    """Every SIGINT / SIGTERM only asks the spin to return; none raises into the bag's finishing."""
    context = current_context()
    if context is not None:
        context.request_shutdown()


def _record(ros_args: list[str], overrides: dict[str, Any], watch_teardown: bool = False) -> int:
    # Not the runtime's handlers: they raise KeyboardInterrupt on a second signal, which killed the
    # recorder inside the metadata.yaml write when `ros2 launch` passed on a terminal Ctrl-C. Ours
    # stay installed until the process exits (a signal after the bag is finished does nothing).
    ros.init(["recorder_node", *ros_args], install_signal_handlers=False)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _request_shutdown)
        signal.signal(signal.SIGTERM, _request_shutdown)
    try:
        node = RecorderNode(parameter_overrides=overrides)
    except (ros.ParameterError, BagWriteError) as exc:
        print(f"recorder_node: error: {exc}", file=sys.stderr)
        ros.shutdown()
        return 2
    try:
        ros.spin(node)
        # A terminal's Ctrl-C stops every node at once: record on while the others finish (the
        # learner's last checkpoint and stats), until they have left the graph or LINGER_S passed.
        ros.spin_after_shutdown(node, LINGER_S, until=lambda: not other_nodes(node))
    finally:
        node.destroy_node()  # finishes the bag: never cut short
        with teardown_watchdog("recorder_node", 0) if watch_teardown else contextlib.nullcontext():
            ros.shutdown()
    return 0


LINGER_S = 1.3  # at most this long after the signal (the learner's checkpoint grace is 1.2 s), stopping within 2 s


def other_nodes(node: RecorderNode) -> list[tuple[str, str]]:
    """The graph's nodes other than this recorder, hidden ones (`_` names: the ros2 CLI's daemon) left out."""
    own = (node.get_name(), node.get_namespace())
    return [entry for entry in node.get_node_names_and_namespaces()
            if entry != own and not entry[0].startswith("_")]


def main(argv: list[str] | None = None) -> int:
    """Console script entry: parse our flags, leave `--ros-args ...` to the runtime, record.

    Run as the program (argv None), the process ends at once once the bag is finished (`os._exit`):
    the interpreter's own teardown resets the signal handlers to the defaults, and a launcher's late
    SIGINT then killed the finished recorder with status -2.
    """
    as_program = argv is None
    if as_program:
        faulthandler.register(signal.SIGUSR1, all_threads=True)  # as every node: stacks on `kill -USR1`
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_start = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    args = build_parser().parse_args(argv[:ros_start])
    overrides = {key: value for key, value in vars(args).items() if value is not None}
    status = _record(argv[ros_start:], overrides, watch_teardown=as_program)
    if as_program:
        exit_now(status)
    return status


if __name__ == "__main__":
    sys.exit(main())
