"""QoS profiles with rclpy's vocabulary, mapped onto Cyclone DDS policies the way rmw_cyclonedds does."""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum

from cyclonedds.core import Policy, Qos

# Cyclone's default max blocking time for reliable writers (rmw keeps DDS's default, 100 ms).
_MAX_BLOCKING_NS = 100_000_000
_INFINITE_NS = 0x7FFFFFFFFFFFFFFF


class ReliabilityPolicy(Enum):
    """Delivery guarantee."""

    RELIABLE = "reliable"
    BEST_EFFORT = "best_effort"


class DurabilityPolicy(Enum):
    """Whether late subscribers get the last samples (TRANSIENT_LOCAL = latched)."""

    VOLATILE = "volatile"
    TRANSIENT_LOCAL = "transient_local"


class HistoryPolicy(Enum):
    """Keep the last ``depth`` samples or all of them."""

    KEEP_LAST = "keep_last"
    KEEP_ALL = "keep_all"


@dataclass(frozen=True)
class QoSProfile:
    """A QoS profile (rclpy's ``QoSProfile``); strings like ``"reliable"`` are accepted for the enums."""

    depth: int = 10
    reliability: ReliabilityPolicy | str = ReliabilityPolicy.RELIABLE
    durability: DurabilityPolicy | str = DurabilityPolicy.VOLATILE
    history: HistoryPolicy | str = HistoryPolicy.KEEP_LAST
    lifespan_ns: int = 0  # 0 = infinite

    def __post_init__(self) -> None:
        object.__setattr__(self, "reliability", ReliabilityPolicy(_enum_value(self.reliability)))
        object.__setattr__(self, "durability", DurabilityPolicy(_enum_value(self.durability)))
        object.__setattr__(self, "history", HistoryPolicy(_enum_value(self.history)))
        if self.history == HistoryPolicy.KEEP_LAST and self.depth < 1:
            raise ValueError(f"KEEP_LAST needs depth >= 1, got {self.depth}")

    def with_depth(self, depth: int) -> QoSProfile:
        """The same profile with another depth."""
        return replace(self, depth=depth)

    def to_dds(self) -> Qos:
        """Cyclone QoS for a reader or writer of this profile (XCDR1 only, as rmw_cyclonedds)."""
        policies = [
            Policy.DataRepresentation(use_cdrv0_representation=True),
            Policy.Reliability.Reliable(_MAX_BLOCKING_NS)
            if self.reliability == ReliabilityPolicy.RELIABLE
            else Policy.Reliability.BestEffort,
            Policy.Durability.TransientLocal
            if self.durability == DurabilityPolicy.TRANSIENT_LOCAL
            else Policy.Durability.Volatile,
            Policy.History.KeepLast(self.depth)
            if self.history == HistoryPolicy.KEEP_LAST
            else Policy.History.KeepAll,
        ]
        if self.lifespan_ns:
            policies.append(Policy.Lifespan(self.lifespan_ns))
        return Qos(*policies)

    def to_bag_dict(self) -> dict:
        """The profile as rosbag2 writes it in ``offered_qos_profiles`` (metadata.yaml / MCAP)."""
        infinite = {"sec": 9223372036, "nsec": 854775807}
        lifespan = (
            {"sec": self.lifespan_ns // 1_000_000_000, "nsec": self.lifespan_ns % 1_000_000_000}
            if self.lifespan_ns
            else infinite
        )
        return {
            "history": self.history.value,
            "depth": self.depth,
            "reliability": self.reliability.value,
            "durability": self.durability.value,
            "deadline": dict(infinite),
            "lifespan": lifespan,
            "liveliness": "automatic",
            "liveliness_lease_duration": dict(infinite),
            "avoid_ros_namespace_conventions": False,
        }


def _enum_value(value: Enum | str) -> str:
    return value.value if isinstance(value, Enum) else str(value).lower()


def as_profile(qos: QoSProfile | int) -> QoSProfile:
    """A profile from a profile or an int depth (rclpy accepts both)."""
    if isinstance(qos, QoSProfile):
        return qos
    if isinstance(qos, int) and not isinstance(qos, bool):
        return QoSProfile(depth=qos)
    raise TypeError(f"qos must be a QoSProfile or an int depth, got {qos!r}")


def from_dds(qos: Qos) -> QoSProfile:
    """Best-effort reading of a discovered endpoint's Cyclone QoS back into a profile."""
    reliability, durability, history, depth = "reliable", "volatile", "keep_last", 1
    for policy in qos:
        text = repr(policy)
        if text.startswith("Policy.Reliability.BestEffort"):
            reliability = "best_effort"
        elif text.startswith("Policy.Durability.TransientLocal") or text.startswith(
            "Policy.Durability.Transient"
        ):
            durability = "transient_local"
        elif text.startswith("Policy.History.KeepAll"):
            history = "keep_all"
        elif text.startswith("Policy.History.KeepLast"):
            depth = getattr(policy, "depth", 1)
    return QoSProfile(depth=depth, reliability=reliability, durability=durability, history=history)


DEFAULT = QoSProfile()
SERVICES = QoSProfile()
SENSOR_DATA = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE_KEEP_ALL = QoSProfile(depth=1, history=HistoryPolicy.KEEP_ALL)
# rcl's /rosout profile: reliable, transient_local, depth 1000, lifespan 10 s.
ROSOUT = QoSProfile(depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL, lifespan_ns=10_000_000_000)
