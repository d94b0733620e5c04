"""Record every topic of the graph into a rosbag2 bag, like `ros2 bag record -a`.

A discovery thread reads DDS's built-in DCPSPublication topic (through the runtime's graph readers)
and subscribes to each new ROS topic with QoS that matches all its publishers: reliable only if all
offer it, transient_local only if all offer it (so latched messages published before the recorder
started are still recorded). Subscriptions are raw: the CDR bytes go into the bag unchanged, with
log time = receive time and publish time = the DDS source timestamp. They are ordinary node
subscriptions, so the node must be spun (recorder_node does; `goid train` spins all its nodes).
"""

from __future__ import annotations

import re
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from goid_curriculum import ros
from goid_curriculum.bag.qos import INFINITE_NS, TopicQos, request_qos_for_offers
from goid_curriculum.bag.writer import BagWriteError, BagWriter
from goid_curriculum.ros import definitions

TOPIC_PREFIX = "rt/"
# DDS-side history of the recorder's best-effort readers (reliable ones keep all).
READER_DEPTH = 1000


def ros_topic_name(dds_topic: str) -> str | None:
    """`rt/chatter` -> `/chatter`; None for DDS topics that are not ROS topics (services, discovery)."""
    if not dds_topic.startswith(TOPIC_PREFIX):
        return None
    return "/" + dds_topic[len(TOPIC_PREFIX) :]


def ros_type_name(dds_type: str) -> str | None:
    """`std_msgs::msg::dds_::String_` -> `std_msgs/msg/String`; None if not a ROS DDS type name."""
    parts = dds_type.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        return None
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def is_hidden(topic: str) -> bool:
    """Hidden topics have a name part starting with `_`; `ros2 bag record -a` leaves them out too."""
    return any(part.startswith("_") for part in topic.split("/") if part)


def offered_qos(dds_qos: Iterable[Any]) -> TopicQos:
    """A discovered writer's Cyclone QoS as the profile rosbag2 records for it."""
    values: dict[str, Any] = {}
    for policy in dds_qos:
        text = repr(policy)
        if text.startswith("Policy.Reliability."):
            values["reliability"] = "best_effort" if "BestEffort" in text else "reliable"
        elif text.startswith("Policy.Durability."):
            values["durability"] = "volatile" if "Volatile" in text else "transient_local"
        elif text.startswith("Policy.History.KeepAll"):
            values["history"] = "keep_all"
        elif text.startswith("Policy.History.KeepLast"):
            values["history"], values["depth"] = "keep_last", int(policy.depth)
        elif text.startswith("Policy.Lifespan("):
            values["lifespan_ns"] = min(int(policy.lifespan), INFINITE_NS)
        elif text.startswith("Policy.Deadline("):
            values["deadline_ns"] = min(int(policy.deadline), INFINITE_NS)
        elif text.startswith("Policy.Liveliness."):
            values["liveliness"] = "manual_by_topic" if "ManualByTopic" in text else "automatic"
            values["liveliness_lease_duration_ns"] = min(int(policy.lease_duration), INFINITE_NS)
    return TopicQos(**values)


def runtime_qos(qos: TopicQos, depth: int | None = None) -> ros.QoSProfile:
    """A bag QoS as the runtime's QoSProfile (for subscribing and for replay)."""
    keep_all = qos.history == "keep_all"
    return ros.QoSProfile(
        depth=depth if depth is not None else max(qos.depth, 1),
        reliability="best_effort" if qos.reliability == "best_effort" else "reliable",
        durability="transient_local" if qos.durability == "transient_local" else "volatile",
        history="keep_all" if keep_all else "keep_last",
        lifespan_ns=0 if qos.lifespan_ns >= INFINITE_NS else qos.lifespan_ns,
    )


def reader_qos(request: TopicQos) -> ros.QoSProfile:
    """The recorder's subscription QoS: KEEP_ALL when reliable, so a burst is never overwritten.

    (rosbag2 subscribes with keep_last 10 and can lose messages of a burst it cannot keep up with.)
    """
    profile = runtime_qos(request, depth=READER_DEPTH)
    if request.reliability == "reliable":
        return ros.QoSProfile(
            depth=READER_DEPTH,
            reliability=profile.reliability,
            durability=profile.durability,
            history="keep_all",
        )
    return profile


class TopicFilter:
    """Which topics to record: all (non-hidden) ones, or those matching `include`, minus `exclude`."""

    def __init__(self, include: Iterable[str] | None = None, exclude: Iterable[str] | None = None) -> None:
        """Compile the regexes (matched with `re.search`, as rosbag2's --regex / --exclude-regex)."""
        self.include = [re.compile(p) for p in include or []]
        self.exclude = [re.compile(p) for p in exclude or []]

    def __call__(self, topic: str) -> bool:
        """True if `topic` is to be recorded."""
        if self.include and not any(p.search(topic) for p in self.include):
            return False
        if any(p.search(topic) for p in self.exclude):
            return False
        return not is_hidden(topic) or bool(self.include)


@dataclass
class _Subscription:
    msgtype: str
    request: TopicQos
    subscription: ros.Subscription


class Recorder:
    """Records the graph a node sees into a new bag directory; `start()`, later `stop()`.

    Works in-process next to other nodes (`goid train`) or alone (`recorder_node`); the node must
    be spun by an executor for its subscriptions to run.
    """

    def __init__(
        self,
        node: Any,
        out_dir: str | Path,
        include: Iterable[str] | None = None,
        exclude: Iterable[str] | None = None,
        *,
        discovery_period_s: float = 0.1,
        flush_interval_s: float = 1.0,
        chunk_size: int = 1024 * 1024,
    ) -> None:
        """Prepare to record into `out_dir` (created with its parents by start(); it must not exist)."""
        self.node = node
        self.out_dir = Path(out_dir)
        self.filter = TopicFilter(include, exclude)
        self._discovery_period_s = discovery_period_s
        self._seen_generation = -1  # the graph's generation of publications last considered
        self._writer_args = {"flush_interval_s": flush_interval_s, "chunk_size": chunk_size}
        self._context = node.context
        self._writer: BagWriter | None = None
        self._subscriptions: dict[str, _Subscription] = {}
        self._reported: set[tuple[str, str]] = set()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def topics(self) -> dict[str, str]:
        """`{topic: type}` of everything being recorded."""
        with self._lock:
            return {name: sub.msgtype for name, sub in self._subscriptions.items()}

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._writer.message_count if self._writer is not None else 0

    def start(self) -> None:
        """Create the bag and start discovering and recording topics."""
        if self._writer is not None:
            return
        self._writer = BagWriter(self.out_dir, **self._writer_args)
        self._log("info", f"recording into {self.out_dir}")
        self.poll()
        self._thread = threading.Thread(target=self._discovery_loop, name="recorder-discovery", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop recording and finish the bag (summary, metadata.yaml); idempotent."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        with self._lock:
            subscriptions, self._subscriptions = self._subscriptions, {}
        for entry in subscriptions.values():
            self.node.destroy_subscription(entry.subscription)
        if self._writer is not None:
            self._writer.close()
            self._log("info", f"recorded {self._writer.message_count} messages into {self.out_dir}")

    def __enter__(self) -> Recorder:
        """Start recording."""
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Stop recording and finish the bag."""
        self.stop()

    # -- discovery ----------------------------------------------------------------------------

    def _discovery_loop(self) -> None:
        while not self._stop.wait(self._discovery_period_s):
            try:
                self.poll()
            except Exception as error:  # noqa: BLE001 - discovery must outlive one bad sample
                if self._stop.is_set():
                    return
                self._log("error", f"discovery failed: {error!r}")

    def poll(self) -> None:
        """Subscribe to topics that appeared since the last poll; flush the bag when due."""
        endpoints, generation = self._context.endpoints_and_generation("publications")
        if generation != self._seen_generation:
            self._consider_endpoints(endpoints)
            self._seen_generation = generation
        if self._writer is not None:
            self._writer.flush_if_due()

    def _consider_endpoints(self, endpoints: list) -> None:
        offers: dict[str, list[tuple[str, TopicQos]]] = {}
        for endpoint in endpoints:
            topic = ros_topic_name(endpoint.topic_name)
            if topic is None or not self.filter(topic):
                continue
            offers.setdefault(topic, []).append((endpoint.type_name, offered_qos(endpoint.qos)))
        for topic, topic_offers in offers.items():
            if self._stop.is_set():
                return
            self._consider(topic, topic_offers)

    def _report_once(self, topic: str, reason: str) -> None:
        if (topic, reason) not in self._reported:
            self._reported.add((topic, reason))
            self._log("warn", f"not recording {topic}: {reason}")

    def _consider(self, topic: str, topic_offers: list[tuple[str, TopicQos]]) -> None:
        dds_types = sorted({dds_type for dds_type, _ in topic_offers})
        if len(dds_types) > 1:
            self._report_once(topic, f"publishers disagree on its type ({', '.join(dds_types)})")
            return
        msgtype = ros_type_name(dds_types[0])
        msg_class = self._message_class(msgtype)
        if msgtype is None or msg_class is None or not definitions.known_type(msgtype):
            self._report_once(topic, f"type {msgtype or dds_types[0]} is unknown")
            return
        request = request_qos_for_offers([qos for _, qos in topic_offers])
        with self._lock:
            current = self._subscriptions.get(topic)
        if current is not None:
            weaker = (current.request.reliability, current.request.durability) != (
                request.reliability,
                request.durability,
            ) and (request.reliability == "best_effort" or request.durability == "volatile")
            if not weaker:
                return
            # A new publisher offers less than we asked for: downgrade so it matches too.
            self.node.destroy_subscription(current.subscription)
            self._log("info", f"{topic}: re-subscribing as {request.short()} to match a new publisher")
        assert self._writer is not None
        self._writer.add_topic(topic, msgtype, qos=[qos for _, qos in topic_offers])
        subscription = self._subscribe(topic, msg_class, request)
        with self._lock:
            self._subscriptions[topic] = _Subscription(msgtype, request, subscription)
        if current is None:
            self._log("info", f"recording {topic} ({msgtype}, {request.short()})")

    @staticmethod
    def _message_class(msgtype: str | None) -> type | None:
        if msgtype is None:
            return None
        try:
            return ros.get_type(msgtype)
        except ros.TypeNotFound:
            return None

    def _subscribe(self, topic: str, msg_class: type, request: TopicQos) -> ros.Subscription:
        writer = self._writer

        def on_sample(data: bytes, info: ros.MessageInfo) -> None:
            if writer is None or self._stop.is_set():
                return
            try:
                writer.write(topic, bytes(data), info.received_timestamp_ns, info.source_timestamp_ns)
            except BagWriteError:
                if not self._stop.is_set():  # a sample racing stop() may find the bag closed
                    raise

        return self.node.create_subscription(msg_class, topic, on_sample, reader_qos(request), raw=True, with_info=True)

    def _log(self, level: str, text: str) -> None:
        logger = getattr(self.node, "get_logger", None)
        if logger is None:
            return
        getattr(logger(), level)(text)
