"""Message types for bags: rosbags' ROS 2 Jazzy typestore plus goid_interfaces from interfaces/.

The reader decodes and the writer takes schema text and type hashes from here, so a bag's
`ros2msg` schemas and its decoded messages come from the same definitions.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

INTERFACES_PACKAGE = "goid_interfaces"


def interfaces_dir() -> Path | None:
    """Where the goid_interfaces .msg/.srv files are: the source tree, else the installed share/."""
    candidates = [
        Path(__file__).resolve().parents[2] / "interfaces",
        Path(sys.prefix) / "share" / INTERFACES_PACKAGE,
    ]
    for candidate in candidates:
        if (candidate / "msg").is_dir():
            return candidate
    return None


def goid_interface_definitions(root: Path | None = None) -> dict[str, str]:
    """`{type name: .msg text}` for every goid_interfaces message and service half."""
    root = root if root is not None else interfaces_dir()
    definitions: dict[str, str] = {}
    if root is None:
        return definitions
    for path in sorted((root / "msg").glob("*.msg")):
        definitions[f"{INTERFACES_PACKAGE}/msg/{path.stem}"] = path.read_text()
    for path in sorted((root / "srv").glob("*.srv")):
        request, _, response = path.read_text().partition("\n---")
        definitions[f"{INTERFACES_PACKAGE}/srv/{path.stem}_Request"] = request
        definitions[f"{INTERFACES_PACKAGE}/srv/{path.stem}_Response"] = response.lstrip("-\n")
    return definitions


def new_typestore() -> Typestore:
    """A fresh Jazzy typestore with goid_interfaces registered (callers may register more)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, text in goid_interface_definitions().items():
        # rosbags files a `pkg/srv/X` name under `pkg/srv/msg/X`; keep the name we asked for.
        (definition,) = get_types_from_msg(text, name).values()
        types[name] = definition
    store.register(types)
    return store


@functools.cache
def shared_typestore() -> Typestore:
    """The process-wide typestore for known types (never extended by bag contents)."""
    return new_typestore()


def known_type(msgtype: str) -> bool:
    """True if `msgtype` (e.g. `std_msgs/msg/String`) is a Jazzy or goid_interfaces type."""
    return msgtype in shared_typestore().fielddefs


def msgdef(msgtype: str) -> str:
    """The `ros2msg` schema text of a known type, with its dependencies (rosbag2's format)."""
    text, _ = shared_typestore().generate_msgdef(msgtype, ros_version=2)
    return text


def type_hash(msgtype: str) -> str:
    """The RIHS01 type description hash of a known type."""
    return shared_typestore().hash_rihs01(msgtype)
