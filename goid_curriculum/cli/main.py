"""`goid`: one command for training, launching, recording and inspecting runs.

Each command module exposes `register(subparsers)`, which adds its sub-command with a `func`
default that takes the parsed arguments and returns an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# Command modules, in the order `goid --help` lists them.
COMMAND_MODULES = (
    "goid_curriculum.cli.train_commands",
    "goid_curriculum.cli.video_commands",
    "goid_curriculum.cli.play_commands",
    "goid_curriculum.cli.bag_commands",
)


class CliError(Exception):
    """A user error: printed as one line, exit status 2, no traceback."""


def build_parser() -> argparse.ArgumentParser:
    """The `goid` parser with every available sub-command."""
    parser = argparse.ArgumentParser(
        prog="goid",
        description="GOID perturbation curriculum for goal-conditioned RL on a ROS 2 graph.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `goid` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except CliError as exc:
        print(f"goid {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # `goid info BAG | head`: the reader left; say nothing more (and nothing at exit either).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    # Run as `python -m`, this file is `__main__`; the commands raise goid_curriculum.cli.main's
    # CliError, a different class than this module's, so hand over to the imported module.
    from goid_curriculum.cli import main as cli_main

    sys.exit(cli_main.main())
