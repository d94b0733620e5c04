"""What every node shell shares: parameters from a dataclass, their flags, the console-script main.

A node's parameters are one dataclass whose fields carry a ``description`` and a ``validator`` in their
metadata (the application's `parameter(default, description, validator)` makes such fields);
`declare_all` declares each on the node (overrides from --ros-args, params files and flags applied)
and reads them back into the dataclass; `parameter_parser` makes `--help` list them; `run_node_main`
parses, starts ROS, builds the node, spins (or runs it) and shuts down cleanly.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import faulthandler
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

from goid_curriculum.ros.arguments import RosArgumentError, parse_ros_args
from goid_curriculum.ros.context import init, shutdown
from goid_curriculum.ros.executors import spin, spin_after_shutdown
from goid_curriculum.ros.parameters import ParameterError

__all__ = ["declare_all", "exit_now", "parameter_parser", "run_node_main", "teardown_watchdog"]

# A node's teardown (its entities, the DDS participant) takes well under a second; past this, the process
# ends with its status anyway (its work is done by then), its threads' stacks left in its log.
TEARDOWN_LIMIT_S = 4.0


def declare_all(cls: type, node: Any) -> Any:
    """Declare every field of `cls` on `node` and read the values into a `cls` (tuples travel as lists)."""
    values = {}
    for f in dataclasses.fields(cls):
        default = list(f.default) if isinstance(f.default, tuple) else f.default
        declared = node.declare_parameter(f.name, default, description=f.metadata["description"],
                                          validator=f.metadata["validator"])
        values[f.name] = tuple(declared.value) if isinstance(declared.value, list) else declared.value
    return cls(**values)


def parse_bool(text: str) -> bool:
    """'true' / 'false' (any case, or 1 / 0, yes / no) for boolean flags."""
    lowered = text.lower()
    if lowered in ("true", "1", "yes"):
        return True
    if lowered in ("false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"{text!r} is not true or false")


def parameter_parser(cls: type, prog: str, description: str) -> argparse.ArgumentParser:
    """`prog --help`: every field of `cls` as a flag with its description and default."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description=f"{description} Flags set parameters; ROS arguments (--ros-args -p name:=value "
                    "--params-file f.yaml -r __ns:=/x --) work as in any ROS 2 node.",
        epilog="A flag overrides the same parameter given with --ros-args.")
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        help_text = f"{f.metadata['description']} (default: {f.default})"
        kind = str(f.type)
        if kind == "bool":
            parser.add_argument(flag, dest=f.name, type=parse_bool, default=None, metavar="true|false",
                                help=help_text)
        elif kind.startswith("tuple"):
            parser.add_argument(flag, dest=f.name, nargs="+", default=None, help=help_text)
        else:
            parser.add_argument(flag, dest=f.name, type={"int": int, "float": float, "str": str}[kind],
                                default=None, help=help_text)
    return parser


def run_node_main(prog: str, parser: argparse.ArgumentParser, make_node: Callable[[dict[str, Any]], Any],
                  argv: list[str] | None = None, run: Callable[[Any], int] | None = None,
                  setup_errors: tuple[type[BaseException], ...] = (),
                  linger_while: Callable[[Any], bool] | None = None, linger_s: float = 0.0,
                  exit_process: bool | None = None) -> int:
    """Parse flags (ROS arguments left to the runtime), start ROS, build the node, spin or `run` it.

    Returns the exit status: 2 with one line on stderr for bad arguments or parameters, else what
    `run(node)` returns (0 after a plain spin ends by SIGINT / SIGTERM).

    `linger_while(node)`: after the plain spin ends by SIGINT / SIGTERM, the node goes on serving
    while this is true, at most `linger_s` seconds after the signal (a node the others still need
    while they stop, as the curriculum answering the learner's last checkpoint request).

    `exit_process` (default: when `argv` is None, i.e. run as the program): once the node is destroyed
    and ROS is shut down, the process ends at once with that status (`os._exit`, stdout and stderr
    flushed) instead of returning: the interpreter's teardown of torch and MuJoCo alone takes over a
    second, and every node must stop within 2 s of SIGINT.
    """
    if exit_process is None:
        exit_process = argv is None
    status = _run_node(prog, parser, make_node, argv, run, setup_errors, linger_while, linger_s, exit_process)
    if exit_process:
        exit_now(status)
    return status


def ignore_stop_signals() -> None:
    """SIGINT / SIGTERM do nothing from now on: the process is already stopping (SIGKILL still ends it).

    A launcher may signal again while a node finishes (ros2 launch without a terminal sends its own SIGINT
    on top of the launch file's); a node that is tearing down must not die of it with -2.
    """
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)


def exit_now(status: int) -> None:
    """End the process with `status` at once, stdout and stderr flushed, late signals ignored."""
    ignore_stop_signals()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(status)


@contextlib.contextmanager
def teardown_watchdog(prog: str, status: int, limit_s: float | None = None):
    """Around a stopping node's teardown: past `limit_s` (TEARDOWN_LIMIT_S), the process ends with `status`.

    One WARN line and every thread's stack go to stderr first, so a hang is seen and located, not hidden.
    A second, GIL-free dump (faulthandler's own thread) follows a second later for a hang that holds the GIL,
    where the Python timer cannot run; the launcher's kill then ends it.
    """
    limit_s = TEARDOWN_LIMIT_S if limit_s is None else limit_s

    def give_up() -> None:
        print(f"{prog}: warning: teardown did not finish in {limit_s:g} s; exiting with status {status} "
              "(every thread's stack follows)", file=sys.stderr, flush=True)
        faulthandler.dump_traceback(all_threads=True)
        exit_now(status)

    timer = threading.Timer(limit_s, give_up)
    timer.daemon = True
    timer.start()
    faulthandler.dump_traceback_later(limit_s + 1.0)
    try:
        yield
    finally:
        timer.cancel()
        faulthandler.cancel_dump_traceback_later()


def _refused(prog: str, node: Any) -> int:
    """2 with one line on stderr when the node stopped because its name was taken, else 0."""
    refusal = getattr(node, "refusal", None)
    if refusal:
        print(f"{prog}: error: {refusal}", file=sys.stderr)
        return 2
    return 0


def _run_node(prog: str, parser: argparse.ArgumentParser, make_node: Callable[[dict[str, Any]], Any],
              argv: list[str] | None, run: Callable[[Any], int] | None,
              setup_errors: tuple[type[BaseException], ...], linger_while: Callable[[Any], bool] | None,
              linger_s: float, exit_process: bool = False) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if exit_process:
        # `kill -USR1 PID` writes every thread's stack to stderr (the node's log): what a node that
        # does not stop is waiting for (goid launch asks for it before it kills one).
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        _ros_args, own_args = parse_ros_args(argv)
    except RosArgumentError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    args = parser.parse_args(own_args)
    overrides = {name: value for name, value in vars(args).items() if value is not None}
    try:
        init(args=argv)
        node = make_node(overrides)
    except (ParameterError, ValueError, *setup_errors) as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        shutdown()
        return 2
    status = 1  # what the process ends with should the teardown hang while an error is on its way out
    try:
        if run is not None:
            status = run(node)
            status = _refused(prog, node) or status
        else:
            spin(node)
            status = 2 if _refused(prog, node) else 0
            if not status and linger_while is not None and node.context.shutdown_requested:
                remaining = linger_s - node.context.seconds_since_shutdown()
                if remaining > 0:
                    spin_after_shutdown(node, remaining, until=lambda: not linger_while(node))
    except KeyboardInterrupt:
        status = 0
    finally:
        if exit_process:  # tearing down for good: a late signal must not cut it short, nor a hang
            ignore_stop_signals()
            with teardown_watchdog(prog, status):
                node.destroy_node()
                shutdown()
        else:
            node.destroy_node()
            shutdown()
    return status
