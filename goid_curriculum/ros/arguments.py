"""``--ros-args`` command line parsing (rcl's subset): parameters, params files, remaps, log level."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml


class RosArgumentError(ValueError):
    """A malformed ``--ros-args`` item."""


@dataclass
class RosArguments:
    """What ``--ros-args`` sections said, in command-line order (later items win)."""

    # (node name or None for every node, parameter name, value)
    parameters: list[tuple[str | None, str, Any]] = field(default_factory=list)
    params_files: list[Path] = field(default_factory=list)
    # (node name or None, from, to); from is __ns, __node or a topic/service name
    remaps: list[tuple[str | None, str, str]] = field(default_factory=list)
    # (logger name or None for the default, level name)
    log_levels: list[tuple[str | None, str]] = field(default_factory=list)

    def extend(self, other: RosArguments) -> None:
        """Append another set of arguments (they take precedence)."""
        self.parameters += other.parameters
        self.params_files += other.params_files
        self.remaps += other.remaps
        self.log_levels += other.log_levels


def parse_value(text: str) -> Any:
    """A ``-p`` value the way rcl reads it: as YAML (``64`` int, ``0.5`` float, ``true`` bool, ``[1, 2]``)."""
    try:
        return yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        return text


def _split_target(rule: str) -> tuple[str | None, str]:
    """``node:name:=value`` -> (``node``, ``name:=value``); no node prefix -> (None, rule)."""
    head, sep, _tail = rule.partition(":=")
    if not sep:
        raise RosArgumentError(f"expected name:=value, got {rule!r}")
    if ":" in head:
        node, _colon, rest = rule.partition(":")
        return node, rest
    return None, rule


def parse_ros_args(argv: list[str]) -> tuple[RosArguments, list[str]]:
    """Split argv into ROS arguments and the rest (the program's own arguments).

    ROS arguments sit between ``--ros-args`` and ``--`` (or the end); there may be several sections.
    """
    ros = RosArguments()
    rest: list[str] = []
    index = 0
    while index < len(argv):
        item = argv[index]
        if item != "--ros-args":
            rest.append(item)
            index += 1
            continue
        index += 1
        while index < len(argv) and argv[index] != "--":
            flag = argv[index]
            if flag == "--ros-args":
                index += 1
                continue
            value = argv[index + 1] if index + 1 < len(argv) else None
            if flag in ("-p", "--param", "-r", "--remap", "--params-file", "--log-level", "-e", "--enclave"):
                if value is None:
                    raise RosArgumentError(f"{flag} needs a value")
                index += 2
            else:
                raise RosArgumentError(f"unknown --ros-args item {flag!r}")
            if flag in ("-p", "--param"):
                node, rule = _split_target(value)
                name, _sep, text = rule.partition(":=")
                ros.parameters.append((node, name, parse_value(text)))
            elif flag in ("-r", "--remap"):
                node, rule = _split_target(value)
                source, _sep, target = rule.partition(":=")
                ros.remaps.append((node, source, target))
            elif flag == "--params-file":
                path = Path(value)
                if not path.is_file():
                    raise RosArgumentError(f"--params-file {value}: no such file")
                ros.params_files.append(path)
            elif flag == "--log-level":
                if ":=" in value:
                    logger, _sep, level = value.partition(":=")
                    ros.log_levels.append((logger, level))
                else:
                    ros.log_levels.append((None, value))
        index += 1  # skip the closing "--"
    return ros, rest


def _node_key_matches(key: str, fully_qualified_name: str) -> bool:
    """Whether a params-file top-level key (``/ns/node``, ``node``, ``/**``, ``/**/node``) selects a node."""
    key = key if key.startswith("/") else "/" + key
    pattern = ""
    for token in re.split(r"(/\*\*|\*)", key):
        if token == "/**":
            pattern += "(/[^/]+)*"
        elif token == "*":
            pattern += "[^/]*"
        else:
            pattern += re.escape(token)
    return re.fullmatch(pattern, fully_qualified_name) is not None


def _flatten(values: dict, prefix: str = "") -> dict[str, Any]:
    """Nested YAML mappings -> dotted parameter names, as rcl does."""
    flat: dict[str, Any] = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def params_file_values(path: Path, fully_qualified_name: str) -> dict[str, Any]:
    """Parameters a ``/node: ros__parameters:`` YAML file gives one node (later keys win)."""
    try:
        document = yaml.safe_load(Path(path).read_text()) or {}
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(error, "problem", None) or type(error).__name__
        raise RosArgumentError(f"--params-file {path}: not valid YAML{where} ({problem})") from None
    except OSError as error:
        raise RosArgumentError(f"--params-file {path}: {error.strerror or error}") from None
    if not isinstance(document, dict):
        raise RosArgumentError(f"{path}: expected a mapping of node names")
    values: dict[str, Any] = {}
    for key, section in document.items():
        if not isinstance(section, dict) or "ros__parameters" not in section:
            # A namespace level: {ns: {node: {ros__parameters: ...}}}.
            if isinstance(section, dict):
                for sub_key, sub_section in section.items():
                    nested = f"{str(key).rstrip('/')}/{sub_key}"
                    if isinstance(sub_section, dict) and "ros__parameters" in sub_section:
                        if _node_key_matches(nested, fully_qualified_name):
                            values.update(_flatten(sub_section["ros__parameters"] or {}))
            continue
        if _node_key_matches(str(key), fully_qualified_name):
            values.update(_flatten(section["ros__parameters"] or {}))
    return values


def parameter_overrides(
    ros: RosArguments, node_name: str, fully_qualified_name: str
) -> dict[str, tuple[Any, str]]:
    """Every override for one node: name -> (value, where it came from), files first, then ``-p``."""
    overrides: dict[str, tuple[Any, str]] = {}
    for path in ros.params_files:
        for name, value in params_file_values(path, fully_qualified_name).items():
            overrides[name] = (value, f"--params-file {path}")
    for node, name, value in ros.parameters:
        if node is None or node in (node_name, fully_qualified_name):
            overrides[name] = (value, f"--ros-args -p {name}:={value}")
    return overrides
