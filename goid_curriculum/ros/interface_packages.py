"""The ROS interface packages (``.msg`` / ``.srv`` folders) an application adds to Jazzy's types.

The DDS runtime (``goid_curriculum.ros``) and the bag library (``goid_curriculum.bag``) know ROS 2
Jazzy's common_interfaces and whatever packages are registered here, by name and folder; they name
no package of their own. ``goid_curriculum/__init__.py`` registers ``goid_interfaces`` (docs/design.md §2).
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable
from pathlib import Path

from rosbags.typesys import get_types_from_msg
from rosbags.typesys.base import Nodetype

_lock = threading.Lock()
_packages: dict[str, Path] = {}
_listeners: list[Callable[[str, Path], None]] = []


def add_interface_package(package: str, root: Path) -> None:
    """Register the rosidl package `package` whose ``msg/``, ``srv/`` and ``action/`` folders are under `root`."""
    root = Path(root)
    if not any((root / kind).is_dir() for kind in ("msg", "srv", "action")):
        raise FileNotFoundError(f"{root} has no msg/, srv/ or action/ folder for interface package {package!r}")
    with _lock:
        if _packages.get(package) == root:
            return
        _packages[package] = root
        listeners = list(_listeners)
    for listener in listeners:
        listener(package, root)


def interface_packages() -> dict[str, Path]:
    """Every registered package and its folder."""
    with _lock:
        return dict(_packages)


def on_interface_package(listener: Callable[[str, Path], None]) -> None:
    """Call `listener(package, root)` for each package registered from now on (typestores built earlier)."""
    with _lock:
        _listeners.append(listener)


def find_interface_package(package: str, source: Path | None = None) -> Path | None:
    """`source` if it holds the package's files, else the first ``share/<package>`` above this file.

    That covers a source checkout, a venv (``.venv/share``) and a colcon install (``install/share``).
    """
    here = Path(__file__).resolve()
    candidates = ([source] if source is not None else []) + [parent / "share" / package for parent in here.parents]
    for candidate in candidates:
        if (candidate / "msg").is_dir() or (candidate / "srv").is_dir():
            return candidate
    return None


def package_types(package: str, root: Path) -> dict:
    """Rosbags definitions of every ``.msg``, both halves of every ``.srv`` and every ``.action``'s types.

    An action ``X`` gives what rosidl generates for it (rosidl_parser's Action): ``X_Goal``,
    ``X_Result``, ``X_Feedback``, the services ``X_SendGoal`` and ``X_GetResult`` (their halves) and
    the message ``X_FeedbackMessage``, all under ``pkg/action/``.
    """
    types: dict = {}
    for path in sorted((root / "msg").glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{package}/msg/{path.stem}"))
    for path in sorted((root / "srv").glob("*.srv")):
        request_text, response_text = split_srv(path.read_text())
        for half, text in (("Request", request_text), ("Response", response_text)):
            types.update(srv_half(text, f"{package}/srv/{path.stem}_{half}"))
    for path in sorted((root / "action").glob("*.action")):
        types.update(action_types(f"{package}/action/{path.stem}", path.read_text()))
    return types


UUID = "unique_identifier_msgs/msg/UUID"
TIME = "builtin_interfaces/msg/Time"


def action_types(name: str, text: str) -> dict:
    """The eight types rosidl makes of an action ``pkg/action/X`` from its text (goal --- result --- feedback)."""
    parts = re.split(r"^---[ \t]*$", text, flags=re.MULTILINE)
    if len(parts) != 3:
        raise ValueError(f"{name}: an .action definition needs exactly two '---' lines")
    types: dict = {}
    for part, suffix in zip(parts, ("Goal", "Result", "Feedback")):
        types.update(srv_half(part, f"{name}_{suffix}"))
    def field(kind: Nodetype, detail: object) -> tuple:
        return (kind, detail)

    types.update({
        f"{name}_SendGoal_Request": ([], [("goal_id", field(Nodetype.NAME, UUID)),
                                          ("goal", field(Nodetype.NAME, f"{name}_Goal"))]),
        f"{name}_SendGoal_Response": ([], [("accepted", field(Nodetype.BASE, ("bool", 0))),
                                           ("stamp", field(Nodetype.NAME, TIME))]),
        f"{name}_GetResult_Request": ([], [("goal_id", field(Nodetype.NAME, UUID))]),
        f"{name}_GetResult_Response": ([], [("status", field(Nodetype.BASE, ("int8", 0))),
                                            ("result", field(Nodetype.NAME, f"{name}_Result"))]),
        f"{name}_FeedbackMessage": ([], [("goal_id", field(Nodetype.NAME, UUID)),
                                         ("feedback", field(Nodetype.NAME, f"{name}_Feedback"))]),
    })
    return types


def srv_half(text: str, name: str) -> dict:
    """Parse one half of a service (or part of an action) under its rosidl name ``pkg/srv/X_Request``.

    rosbags' parser forces a ``msg`` path component into every name; parse under a ``msg`` name and
    rename the result so the hash and the DDS name use the real one.
    """
    package, _kind, base = name.split("/")
    parsed = get_types_from_msg(text, f"{package}/msg/{base}")
    return {name: parsed[f"{package}/msg/{base}"]}


def split_srv(text: str) -> tuple[str, str]:
    """Split a ``.srv`` text at its ``---`` line into request and response definitions."""
    parts = re.split(r"^---[ \t]*$", text, maxsplit=1, flags=re.MULTILINE)
    if len(parts) != 2:
        raise ValueError("a .srv definition needs exactly one '---' line")
    return parts[0], parts[1]
