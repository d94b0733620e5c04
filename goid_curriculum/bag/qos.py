"""QoS profiles as rosbag2 stores them: in metadata.yaml and in MCAP channel metadata.

rosbag2 writes metadata version 9 with policy names (`keep_last`, `reliable`, ...); versions up to 8
(and the MCAP channel metadata of older recorders) hold the rmw enum integers. Both are read here.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import yaml

# rmw enum values (rmw/types.h) in index order, so int -> name is a list lookup.
HISTORY_NAMES = ("system_default", "keep_last", "keep_all", "unknown")
RELIABILITY_NAMES = ("system_default", "reliable", "best_effort", "unknown", "best_available")
DURABILITY_NAMES = ("system_default", "transient_local", "volatile", "unknown", "best_available")
LIVELINESS_NAMES = (
    "system_default",
    "automatic",
    "manual_by_node",
    "manual_by_topic",
    "unknown",
    "best_available",
)

# RMW_DURATION_INFINITE as rosbag2 Jazzy writes it: {sec: 9223372036, nsec: 854775807}.
INFINITE_NS = 0x7FFF_FFFF_FFFF_FFFF
# Foxy-era recorders wrote these as "infinite" (rosbag2_storage/qos.cpp translates them too).
_LEGACY_INFINITE = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)}


@dataclass(frozen=True)
class TopicQos:
    """One offered QoS profile of a topic, with rosbag2's policy names and durations in ns."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = "automatic"
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    @property
    def latched(self) -> bool:
        """True for a transient-local ("latched") profile."""
        return self.durability == "transient_local"

    def short(self) -> str:
        """A one-line summary such as `reliable, transient_local, keep_last 1`."""
        history = f"keep_last {self.depth}" if self.history == "keep_last" else self.history
        return f"{self.reliability}, {self.durability}, {history}"


DEFAULT_QOS = TopicQos()
LATCHED_QOS = TopicQos(depth=1, durability="transient_local")


def _policy_name(value: Any, names: Sequence[str]) -> str:
    """An rmw policy as its rosbag2 name, from either an int (metadata <= 8) or a name (9)."""
    if isinstance(value, bool):
        return "unknown"
    if isinstance(value, int):
        return names[value] if 0 <= value < len(names) else "unknown"
    text = str(value).strip().lower()
    return text if text in names else "unknown"


def _duration_ns(node: Any) -> int:
    """A `{sec, nsec}` node as nanoseconds, mapping every known spelling of "infinite"."""
    if not isinstance(node, dict):
        return INFINITE_NS
    sec, nsec = int(node.get("sec", 0)), int(node.get("nsec", 0))
    if (sec, nsec) in _LEGACY_INFINITE:
        return INFINITE_NS
    return min(sec * 1_000_000_000 + nsec, INFINITE_NS)


def _duration_node(ns: int) -> dict[str, int]:
    """Nanoseconds as rosbag2's `{sec, nsec}` node."""
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_from_dict(node: dict[str, Any]) -> TopicQos:
    """One rosbag2 QoS dict (any metadata version) as a TopicQos."""
    return TopicQos(
        history=_policy_name(node.get("history", 1), HISTORY_NAMES),
        depth=int(node.get("depth", 0)),
        reliability=_policy_name(node.get("reliability", 1), RELIABILITY_NAMES),
        durability=_policy_name(node.get("durability", 2), DURABILITY_NAMES),
        deadline_ns=_duration_ns(node.get("deadline")),
        lifespan_ns=_duration_ns(node.get("lifespan")),
        liveliness=_policy_name(node.get("liveliness", 1), LIVELINESS_NAMES),
        liveliness_lease_duration_ns=_duration_ns(node.get("liveliness_lease_duration")),
        avoid_ros_namespace_conventions=bool(node.get("avoid_ros_namespace_conventions", False)),
    )


def qos_to_dict(qos: TopicQos) -> dict[str, Any]:
    """A TopicQos as the dict rosbag2 Jazzy writes (metadata version 9, policy names)."""
    return {
        "history": qos.history,
        "depth": qos.depth,
        "reliability": qos.reliability,
        "durability": qos.durability,
        "deadline": _duration_node(qos.deadline_ns),
        "lifespan": _duration_node(qos.lifespan_ns),
        "liveliness": qos.liveliness,
        "liveliness_lease_duration": _duration_node(qos.liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": qos.avoid_ros_namespace_conventions,
    }


def parse_qos_profiles(value: Any) -> list[TopicQos]:
    """`offered_qos_profiles` as found in a bag: a YAML string (<= 8, MCAP metadata) or a list (9)."""
    if value is None or value == "":
        return []
    if isinstance(value, str):
        value = yaml.safe_load(value)
    if not isinstance(value, list):
        return []
    return [qos_from_dict(item) for item in value if isinstance(item, dict)]


def dump_qos_profiles(profiles: Iterable[TopicQos]) -> str:
    """Profiles as the YAML string rosbag2 puts in the MCAP channel metadata."""
    dicts = [qos_to_dict(profile) for profile in profiles]
    return yaml.safe_dump(dicts, default_flow_style=False, sort_keys=False).strip() if dicts else ""


def request_qos_for_offers(offers: Sequence[TopicQos]) -> TopicQos:
    """The subscription QoS that matches every publisher (rosbag2 `adapt_request_to_offers`).

    Reliable only if all offer reliable, transient_local only if all offer it, so no publisher
    is left unmatched.
    """
    reliable = bool(offers) and all(offer.reliability == "reliable" for offer in offers)
    latched = bool(offers) and all(offer.durability == "transient_local" for offer in offers)
    depth = max([offer.depth for offer in offers if offer.history == "keep_last"] + [10])
    return TopicQos(
        depth=depth,
        reliability="reliable" if reliable else "best_effort",
        durability="transient_local" if latched else "volatile",
    )


def playback_qos(recorded: Sequence[TopicQos]) -> TopicQos:
    """The publisher QoS for replay: the recorded offer when all publishers agreed, else the default.

    Like rosbag2 `adapt_offer_to_recorded_offers`; history depth is kept so latched stays depth 1.
    """
    if not recorded:
        return DEFAULT_QOS
    first = recorded[0]
    same = all(
        (p.reliability, p.durability, p.deadline_ns, p.liveliness, p.liveliness_lease_duration_ns)
        == (
            first.reliability,
            first.durability,
            first.deadline_ns,
            first.liveliness,
            first.liveliness_lease_duration_ns,
        )
        for p in recorded
    )
    if not same:
        return DEFAULT_QOS
    if first.history not in ("keep_last", "keep_all"):
        return replace(first, history="keep_last", depth=max(first.depth, 10))
    return first
