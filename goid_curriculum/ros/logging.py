"""Node loggers: rcutils-style lines on stderr and ``rcl_interfaces/msg/Log`` samples on ``/rosout``."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

LEVELS = {"debug": 10, "info": 20, "warn": 30, "warning": 30, "error": 40, "fatal": 50}
_NAMES = {10: "DEBUG", 20: "INFO", 30: "WARN", 40: "ERROR", 50: "FATAL"}


def level_number(level: str | int) -> int:
    """A severity as its rcl_interfaces/Log number (``"info"`` -> 20)."""
    if isinstance(level, int):
        return level
    try:
        return LEVELS[level.lower()]
    except KeyError:
        raise ValueError(f"unknown log level {level!r}; use one of {sorted(LEVELS)}") from None


# Where log lines go besides /rosout; `goid train` routes them around its progress bar.
_console: dict[str, Any] = {"level": 0, "write": None}


def set_console(write: Callable[[str], None] | None = None, level: str | int = 0) -> None:
    """Send stderr lines at or above `level` through `write` (None: print to stderr)."""
    _console["write"] = write
    _console["level"] = level_number(level)


class Logger:
    """A named logger; ``publish(level, text, file, function, line)`` sends the line to /rosout."""

    def __init__(self, name: str, level: int = 20, publish: Callable[..., None] | None = None):
        self.name = name
        self.level = level
        self._publish = publish

    def set_level(self, level: str | int) -> None:
        """Drop lines below this severity."""
        self.level = level_number(level)

    def get_effective_level(self) -> int:
        """The severity threshold."""
        return self.level

    def is_enabled_for(self, level: str | int) -> bool:
        """Whether a line of this severity would be written."""
        return level_number(level) >= self.level

    def get_child(self, suffix: str) -> Logger:
        """A logger named ``<name>.<suffix>`` with the same threshold and /rosout publisher."""
        return Logger(f"{self.name}.{suffix}", self.level, self._publish)

    def log(self, message: Any, level: str | int, *, _depth: int = 1) -> bool:
        """Write one line at ``level``; returns whether it was written."""
        number = level_number(level)
        if number < self.level:
            return False
        now = time.time()
        text = str(message)
        if number >= _console["level"]:
            line = f"[{_NAMES.get(number, number)}] [{now:.9f}] [{self.name}]: {text}"
            if _console["write"] is not None:
                _console["write"](line)
            else:
                print(line, file=sys.stderr, flush=True)
        if self._publish is not None:
            frame = sys._getframe(_depth)
            try:
                self._publish(number, text, frame.f_code.co_filename, frame.f_code.co_name, frame.f_lineno)
            except Exception as error:  # noqa: BLE001 - logging must never raise into the caller
                print(f"[WARN] [{self.name}]: /rosout publish failed: {error!r}", file=sys.stderr)
        return True

    def debug(self, message: Any) -> bool:
        """Log at DEBUG."""
        return self.log(message, 10, _depth=2)

    def info(self, message: Any) -> bool:
        """Log at INFO."""
        return self.log(message, 20, _depth=2)

    def warning(self, message: Any) -> bool:
        """Log at WARN."""
        return self.log(message, 30, _depth=2)

    warn = warning

    def error(self, message: Any) -> bool:
        """Log at ERROR."""
        return self.log(message, 40, _depth=2)

    def fatal(self, message: Any) -> bool:
        """Log at FATAL."""
        return self.log(message, 50, _depth=2)
