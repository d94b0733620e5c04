"""Output paths checked before a command does any work: one line naming the flag, the path and what is wrong."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from goid_curriculum.cli.main import CliError


def nearest_existing(path: Path) -> Path:
    """`path` or the closest of its parents that exists."""
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def checked_output_file(path: str | Path, flag: str, suffixes: Sequence[str] = ()) -> Path:
    """A file the command may write (its directory exists and is writable, it is no directory); CliError if not."""
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise CliError(f"{flag} {path}: the name must end in {' or '.join(suffixes)}")
    if path.is_dir():
        raise CliError(f"{flag} {path} is a directory; give a file name in it")
    parent = path.parent
    if not parent.exists():
        raise CliError(f"{flag} {path}: the directory {parent} does not exist; create it or choose another path")
    if not parent.is_dir():
        raise CliError(f"{flag} {path}: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise CliError(f"{flag} {path}: no permission to write there; choose another path")
    return path


def checked_output_dir(path: str | Path, flag: str) -> Path:
    """A directory the command may create or write into; CliError naming what stands in the way."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CliError(f"{flag} {path} is a file; give a directory")
    existing = nearest_existing(path)
    if not existing.is_dir():
        raise CliError(f"{flag} {path}: {existing} is a file, so the directory cannot be made")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise CliError(f"{flag} {path}: no permission to write in {existing}; choose another directory")
    return path
