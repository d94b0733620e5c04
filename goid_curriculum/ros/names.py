"""ROS 2's rules for node names and namespaces, as rmw_validate_node_name / rmw_validate_namespace apply them.

A name that breaks one is refused in one line naming the rule, before anything reaches DDS.
"""

from __future__ import annotations

import re

NODE_NAME_MAX_LENGTH = 255  # RMW_NODE_NAME_MAX_NAME_LENGTH
NAMESPACE_MAX_LENGTH = 245  # RMW_NAMESPACE_MAX_LENGTH: RMW_TOPIC_MAX_NAME_LENGTH (255 - 8) - 2
_TOKEN = re.compile(r"[A-Za-z0-9_]+")


class InvalidNameError(ValueError):
    """A node name or namespace ROS 2 refuses; the message is one line naming the rule."""


def _first_bad(text: str) -> str:
    """The first character of `text` that is no ASCII letter, digit or underscore."""
    return next(c for c in text if not (c.isascii() and (c.isalnum() or c == "_")))


def validate_node_name(name: str) -> str:
    """`name` if ROS 2 accepts it as a node name, else InvalidNameError."""
    if not name:
        raise InvalidNameError("invalid node name '': it must not be empty")
    if not _TOKEN.fullmatch(name):
        raise InvalidNameError(f"invalid node name {name!r}: {_first_bad(name)!r} is not allowed (ASCII letters, "
                               f"digits and underscores only)")
    if name[0].isdigit():
        raise InvalidNameError(f"invalid node name {name!r}: it must not start with a digit")
    if len(name) > NODE_NAME_MAX_LENGTH:
        raise InvalidNameError(f"invalid node name {name[:20]!r}…: {len(name)} characters, at most "
                               f"{NODE_NAME_MAX_LENGTH}")
    return name


def validate_namespace(namespace: str) -> str:
    """`namespace` if ROS 2 accepts it (absolute, tokens of letters, digits, _; no '//', no trailing '/')."""
    if not namespace.startswith("/"):
        raise InvalidNameError(f"invalid namespace {namespace!r}: it must start with '/'")
    if len(namespace) > NAMESPACE_MAX_LENGTH:
        raise InvalidNameError(f"invalid namespace {namespace[:20]!r}…: {len(namespace)} characters, at most "
                               f"{NAMESPACE_MAX_LENGTH}")
    if namespace == "/":
        return namespace
    if "//" in namespace:
        raise InvalidNameError(f"invalid namespace {namespace!r}: it must not contain repeated '/'")
    if namespace.endswith("/"):
        raise InvalidNameError(f"invalid namespace {namespace!r}: it must not end with '/'")
    for token in namespace[1:].split("/"):
        if not _TOKEN.fullmatch(token):
            raise InvalidNameError(f"invalid namespace {namespace!r}: {_first_bad(token)!r} is not allowed (ASCII "
                                   f"letters, digits, underscores and '/')")
        if token[0].isdigit():
            raise InvalidNameError(f"invalid namespace {namespace!r}: its part {token!r} must not start with a digit")
    return namespace
