"""Message types for bags: rosbags' ROS 2 Jazzy typestore plus the registered interface packages.

The reader decodes and the writer takes schema text and type hashes from here, so a bag's
`ros2msg` schemas and its decoded messages come from the same definitions. The packages are the
application's (`goid_curriculum.interface_packages`); this module names none.
"""

from __future__ import annotations

import functools

from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from goid_curriculum.interface_packages import interface_packages, on_interface_package, package_types


def new_typestore() -> Typestore:
    """A fresh Jazzy typestore with every registered interface package (callers may register more)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for package, root in interface_packages().items():
        store.register(package_types(package, root))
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


# A package registered after the shared store was built is seen from then on.
on_interface_package(lambda _package, _root: shared_typestore.cache_clear())
