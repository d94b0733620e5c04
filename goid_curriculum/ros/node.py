"""Node and its entities (publisher, subscription, service, client, timer), rclpy's vocabulary."""

from __future__ import annotations

import itertools
import os
import re
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from cyclonedds.core import Policy, Qos
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader

from goid_curriculum.ros import cdr
from goid_curriculum.ros.arguments import RosArguments, parameter_overrides, parse_ros_args
from goid_curriculum.ros.context import Context, get_context, write_raw
from goid_curriculum.ros.futures import Future, ServiceTimeout
from goid_curriculum.ros.logging import Logger, level_number
from goid_curriculum.ros.names import validate_namespace, validate_node_name
from goid_curriculum.ros.parameter_services import ParameterServices
from goid_curriculum.ros.parameters import Parameter, ParameterError, validate
from goid_curriculum.ros.qos import ROSOUT, SERVICES, QoSProfile, as_profile, from_dds
from goid_curriculum.ros.typesys import Message, ServiceType, get_type, type_hash, type_name_of

_REQUEST_HEADER = struct.Struct("<Qq")  # client guid, sequence number
_U64 = (1 << 64) - 1
# How long a server waits for a client's reply reader to be matched (rmw_cyclonedds waits 100 ms).
REPLY_READER_WAIT_S = 1.0
_CALL_POLL_S = 0.05  # how often a blocking Client.call looks for a shutdown request


@dataclass
class MessageInfo:
    """Per-sample metadata passed to ``with_info`` subscription callbacks."""

    source_timestamp_ns: int
    received_timestamp_ns: int
    publication_handle: int


@dataclass
class TopicEndpointInfo:
    """A discovered publisher or subscription (``node.get_publishers_info_by_topic``)."""

    topic_name: str
    topic_type: str
    topic_type_hash: str
    endpoint_gid: bytes
    qos_profile: QoSProfile
    node_name: str = ""
    node_namespace: str = ""


def _user_data(**items: str) -> Qos:
    text = "".join(f"{key}={value};" for key, value in items.items() if value)
    return Qos(Policy.Userdata(text.encode()))


def _merged(profile: QoSProfile, **user_data: str) -> Qos:
    return Qos(*profile.to_dds(), *_user_data(**user_data))


def parse_user_data(data: bytes | None) -> dict[str, str]:
    """``key=value;`` pairs of an endpoint's USER_DATA."""
    if not data:
        return {}
    text = bytes(data).decode(errors="replace")
    pairs = (item.split("=", 1) for item in text.split(";") if "=" in item)
    return {key.strip(): value for key, value in pairs}


class _Entity:
    """Common bookkeeping of DDS-backed entities of a node."""

    node: Node

    def _gids(self) -> tuple[list[bytes], list[bytes]]:
        """(reader GUIDs, writer GUIDs) of this entity for ros_discovery_info."""
        return [], []

    def destroy(self) -> None:
        """Delete the DDS entities; the node forgets this entity."""
        self.node._forget(self)


class Publisher(_Entity):
    """Publishes messages of one type on one topic."""

    def __init__(self, node: Node, msg_type: type, topic: str, qos: QoSProfile):
        self.node = node
        self.msg_type = msg_type
        self.topic_name = topic
        self.qos_profile = qos
        ros_type = type_name_of(msg_type)
        dds_topic = node.context.topic("rt" + topic, ros_type)
        self._writer = DataWriter(
            node.context.participant, dds_topic, _merged(qos, typehash=type_hash(ros_type))
        )

    def publish(self, msg: Message) -> None:
        """Serialize and send one message."""
        if not isinstance(msg, self.msg_type):
            raise TypeError(
                f"{self.topic_name} publishes {self.msg_type.__msgtype__}, got {type(msg).__name__}"
            )
        write_raw(self._writer, cdr.serialize_to_buffer(msg))

    def publish_raw(self, data: bytes, timestamp_ns: int | None = None) -> None:
        """Send already serialized CDR bytes (header included), e.g. when replaying a bag."""
        write_raw(self._writer, data, timestamp_ns)

    def get_subscription_count(self) -> int:
        """Number of matched subscriptions."""
        return len(self._writer.get_matched_subscriptions())

    def wait_for_subscribers(self, count: int = 1, timeout_sec: float = 5.0) -> bool:
        """Wait until at least ``count`` subscriptions matched (useful before a first publish)."""
        deadline = time.monotonic() + timeout_sec
        while self.get_subscription_count() < count:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def _gids(self):
        return [], [self._writer.guid.bytes]

    def destroy(self) -> None:
        """Delete the writer."""
        super().destroy()
        self._writer.__del__()


class DuplicateNodeError(ValueError):
    """A node whose fully qualified name another participant of the graph already has."""


class Subscription(_Entity):
    """Calls ``callback(msg)`` (or ``callback(msg, info)``) for every message, in an executor."""

    def __init__(
        self,
        node: Node,
        msg_type: type,
        topic: str,
        callback: Callable,
        qos: QoSProfile,
        raw: bool = False,
        with_info: bool = False,
    ):
        self.node = node
        self.msg_type = msg_type
        self.topic_name = topic
        self.callback = callback
        self.qos_profile = qos
        self.raw = raw
        self.with_info = with_info
        self.dropped = 0  # samples that did not decode (each dropped, WARNed at most every DROP_WARN_S)
        self._dropped_since_warning = 0
        self._last_drop_warning = -float("inf")
        ros_type = type_name_of(msg_type)
        dds_topic = node.context.topic("rt" + topic, ros_type)
        self._reader = DataReader(
            node.context.participant, dds_topic, _merged(qos, typehash=type_hash(ros_type))
        )
        node.context.add_reader(self._reader, self._on_sample)

    def _on_sample(self, data: bytes, info: Any) -> None:
        received = time.time_ns()
        self.node._enqueue(lambda: self._deliver(data, info, received))

    def _deliver(self, data: bytes, info: Any, received_ns: int) -> None:
        try:
            msg = data if self.raw else cdr.deserialize(data, self.msg_type)
        except cdr.SerializationError as error:
            self._drop(info, error)
            return
        if self.with_info:
            self.callback(msg, MessageInfo(info.source_timestamp, received_ns, info.publication_handle))
        else:
            self.callback(msg)

    DROP_WARN_S = 5.0

    def _drop(self, info: Any, error: Exception) -> None:
        """A sample that does not decode is dropped, with one WARN per DROP_WARN_S naming topic, writer and why."""
        self.dropped += 1
        self._dropped_since_warning += 1
        now = time.monotonic()
        if now - self._last_drop_warning < self.DROP_WARN_S:
            return
        try:
            writer = str(self._reader.get_matched_publication_data(info.publication_handle).key)
        except Exception:  # noqa: BLE001 - the writer may be gone already; the drop is reported anyway
            writer = f"handle {getattr(info, 'publication_handle', '?')}"
        count = self._dropped_since_warning
        self._dropped_since_warning, self._last_drop_warning = 0, now
        more = f" ({count} dropped since the last warning)" if count > 1 else ""
        self.node.get_logger().warning(f"dropped a sample on {self.topic_name} from writer {writer}: {error}{more}")

    def get_publisher_count(self) -> int:
        """Number of matched publishers."""
        return len(self._reader.get_matched_publications())

    def _gids(self):
        return [self._reader.guid.bytes], []

    def destroy(self) -> None:
        """Stop receiving and delete the reader."""
        super().destroy()
        self.node.context.remove_reader(self._reader)
        self._reader.__del__()


class Service(_Entity):
    """Serves ``handler(request, response) -> response`` on ``rq/<name>Request`` / ``rr/<name>Reply``.

    A handler that raises gets a reply with ``ok=False`` and the error text when the response type
    has ``ok`` / ``error`` fields (every goid_interfaces service does); the service keeps serving.

    The request reader exists from the start, so requests are kept from then on; the reply writer is
    made when the node can serve (its constructor returned, see :meth:`Node._start_serving`). A client
    sees a service as ready only with both matched, so a ready service answers without delay.
    """

    def __init__(self, node: Node, srv_type: type, name: str, handler: Callable, qos: QoSProfile,
                 deferred: bool = False):
        self.node = node
        self.srv_type = srv_type
        self.srv_name = name
        self.handler = handler
        self.deferred = deferred  # handler(request, reply): it answers later, from any thread, by reply(response)
        ros_type = type_name_of(srv_type)
        context = node.context
        hash_text = type_hash(ros_type)
        self._request_reader = DataReader(
            context.participant,
            context.topic(f"rq{name}Request", f"{ros_type}_Request"),
            _merged(qos, typehash=hash_text),
        )
        self._reply_topic = context.topic(f"rr{name}Reply", f"{ros_type}_Response")
        self._reply_qos = _merged(qos, typehash=hash_text)
        self._reply_writer: DataWriter | None = None  # made by open() once the node can serve
        self._matched_client_ids: set[str] = set()
        context.add_reader(self._request_reader, self._on_request)

    def open(self) -> bool:
        """Create the reply writer: from now on clients see the service as ready. False if it was already."""
        with self.node._lock:
            if self._reply_writer is not None or self.node._destroyed:
                return False
            self._reply_writer = DataWriter(self.node.context.participant, self._reply_topic, self._reply_qos)
            return True

    def _on_request(self, data: bytes, info: Any) -> None:
        self.node._enqueue(lambda: self._serve(data, info))

    def _serve(self, data: bytes, info: Any) -> None:
        if self._reply_writer is None:
            self.node._start_serving()  # an executor spins the node inside its own constructor: it serves
        guid, sequence = _REQUEST_HEADER.unpack_from(data, 4)
        response = self.srv_type.Response()
        if self.deferred:
            self._serve_later(data, info, guid, sequence)
            return
        try:
            request = cdr.deserialize(data, self.srv_type.Request, offset=16)
            result = self.handler(request, response)
            if result is None:
                raise RuntimeError(f"the handler of {self.srv_name} returned None instead of a response")
            response = result
        except Exception as error:  # noqa: BLE001 - a failing request must not stop the service
            self.node.get_logger().error(f"service {self.srv_name}: {type(error).__name__}: {error}")
            if not (hasattr(response, "ok") and hasattr(response, "error")):
                return
            response = self.srv_type.Response(ok=False, error=f"{type(error).__name__}: {error}")
        self._wait_for_reply_reader(info.publication_handle)
        write_raw(self._reply_writer, cdr.serialize_to_buffer(response, _REQUEST_HEADER.pack(guid, sequence)))

    def _serve_later(self, data: bytes, info: Any, guid: int, sequence: int) -> None:
        """A deferred service: the handler gets `reply`, which answers this request once, from any thread."""
        answered = threading.Event()

        def reply(response: Any) -> None:
            if answered.is_set() or self._reply_writer is None or self.node._destroyed:
                return
            answered.set()
            self._wait_for_reply_reader(info.publication_handle)
            write_raw(self._reply_writer, cdr.serialize_to_buffer(response, _REQUEST_HEADER.pack(guid, sequence)))

        try:
            self.handler(cdr.deserialize(data, self.srv_type.Request, offset=16), reply)
        except Exception as error:  # noqa: BLE001 - a failing request must not stop the service
            self.node.get_logger().error(f"service {self.srv_name}: {type(error).__name__}: {error}")

    def _wait_for_reply_reader(self, publication_handle: int) -> None:
        """Like rmw_cyclonedds: if the client names a ``clientid``, wait until its reply reader matched."""
        try:
            endpoint = self._request_reader.get_matched_publication_data(publication_handle)
        except Exception:  # noqa: BLE001 - the client may have left already
            return
        client_id = parse_user_data(_user_data_of(endpoint)).get("clientid") if endpoint else None
        if not client_id or client_id in self._matched_client_ids:
            return
        deadline = time.monotonic() + REPLY_READER_WAIT_S
        while time.monotonic() < deadline:
            for handle in self._reply_writer.get_matched_subscriptions():
                try:
                    reader = self._reply_writer.get_matched_subscription_data(handle)
                except Exception:  # noqa: BLE001
                    continue
                if reader and parse_user_data(_user_data_of(reader)).get("clientid") == client_id:
                    self._matched_client_ids.add(client_id)
                    return
            time.sleep(0.005)

    def get_client_count(self) -> int:
        """Number of matched clients (their request writers)."""
        return len(self._request_reader.get_matched_publications())

    def _gids(self):
        writers = [] if self._reply_writer is None else [self._reply_writer.guid.bytes]
        return [self._request_reader.guid.bytes], writers

    def destroy(self) -> None:
        """Stop serving."""
        super().destroy()
        self.node.context.remove_reader(self._request_reader)
        self._request_reader.__del__()
        if self._reply_writer is not None:
            self._reply_writer.__del__()


def _user_data_of(endpoint: Any) -> bytes | None:
    policy = endpoint.qos[Policy.Userdata] if endpoint.qos is not None else None
    return policy.data if policy is not None else None


class Client(_Entity):
    """Calls a service; replies complete futures on the receive thread (no executor needed)."""

    def __init__(self, node: Node, srv_type: type, name: str, qos: QoSProfile):
        self.node = node
        self.srv_type = srv_type
        self.srv_name = name
        ros_type = type_name_of(srv_type)
        context = node.context
        hash_text = type_hash(ros_type)
        # As rmw_cyclonedds: the same clientid on request writer and reply reader lets a server wait
        # until this client's reply reader is matched before it replies.
        client_id = os.urandom(16).hex()
        self._request_writer = DataWriter(
            context.participant,
            context.topic(f"rq{name}Request", f"{ros_type}_Request"),
            _merged(qos, typehash=hash_text, clientid=client_id),
        )
        self._reply_reader = DataReader(
            context.participant,
            context.topic(f"rr{name}Reply", f"{ros_type}_Response"),
            _merged(qos, typehash=hash_text, clientid=client_id),
        )
        self._guid = self._request_writer.instance_handle & _U64
        self._sequence = itertools.count(1)
        self._pending: dict[int, Future] = {}
        self._lock = threading.Lock()
        context.add_reader(self._reply_reader, self._on_reply)

    def _on_reply(self, data: bytes, _info: Any) -> None:
        guid, sequence = _REQUEST_HEADER.unpack_from(data, 4)
        if guid != self._guid:
            return  # a reply to another client of the same service
        with self._lock:
            future = self._pending.pop(sequence, None)
        if future is None:
            return
        try:
            future.set_result(cdr.deserialize(data, self.srv_type.Response, offset=16))
        except Exception as error:  # noqa: BLE001 - hand decoding errors to the caller
            future.set_exception(error)

    def service_is_ready(self) -> bool:
        """True when a server's request reader and reply writer are both matched."""
        return bool(self._request_writer.get_matched_subscriptions()) and bool(
            self._reply_reader.get_matched_publications()
        )

    def wait_for_service(self, timeout_sec: float | None = None) -> bool:
        """Wait until a server is matched; False after ``timeout_sec`` seconds (None: forever)."""
        deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
        while not self.service_is_ready():
            if deadline is not None and time.monotonic() > deadline:
                return False
            if self.node.context.shutdown_requested:
                return False
            time.sleep(0.01)
        return True

    def call_async(self, request: Message) -> Future:
        """Send a request; the returned future completes with the response."""
        if not isinstance(request, self.srv_type.Request):
            raise TypeError(
                f"{self.srv_name} takes {self.srv_type.Request.__msgtype__}, got {type(request).__name__}"
            )
        future = Future()
        future.timeout_message = f"service {self.srv_name} did not reply"
        sequence = next(self._sequence)
        with self._lock:
            self._pending[sequence] = future
        future.add_done_callback(lambda _f: self._forget_request(sequence))
        write_raw(
            self._request_writer, cdr.serialize_to_buffer(request, _REQUEST_HEADER.pack(self._guid, sequence))
        )
        return future

    def _forget_request(self, sequence: int) -> None:
        with self._lock:
            self._pending.pop(sequence, None)

    def call(self, request: Message, timeout_sec: float | None = None) -> Message:
        """Send a request and wait for its response; raises :class:`ServiceTimeout` after ``timeout_sec``.

        A shutdown request (SIGINT / SIGTERM) ends the wait too, with :class:`ServiceTimeout`: a server
        that stops at the same moment would never answer; so does the server leaving the graph while
        the request is out.
        """
        server_was_there = self.service_is_ready()
        future = self.call_async(request)
        deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
        while not future.done():
            if self.node.context.shutdown_requested:
                future.cancel()
                raise ServiceTimeout(f"service {self.srv_name} ({self.srv_type.__srvtype__}): shut down "
                                     "while waiting for the reply")
            if server_was_there and not self.service_is_ready() and not future.done():
                future.cancel()
                raise ServiceTimeout(f"service {self.srv_name} ({self.srv_type.__srvtype__}): the server left "
                                     "the graph while the request was out")
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                break
            future.wait(_CALL_POLL_S if remaining is None else min(remaining, _CALL_POLL_S))
        try:
            return future.result(timeout=0)
        except ServiceTimeout:
            future.cancel()
            available = "a server is matched" if self.service_is_ready() else "no server is available"
            raise ServiceTimeout(
                f"service {self.srv_name} ({self.srv_type.__srvtype__}) did not reply "
                f"within {timeout_sec} s; {available}"
            ) from None

    def _gids(self):
        return [self._reply_reader.guid.bytes], [self._request_writer.guid.bytes]

    def destroy(self) -> None:
        """Stop the client; pending calls are cancelled."""
        super().destroy()
        self.node.context.remove_reader(self._reply_reader)
        with self._lock:
            pending, self._pending = list(self._pending.values()), {}
        for future in pending:
            future.cancel()
        self._reply_reader.__del__()
        self._request_writer.__del__()


class Timer:
    """Calls ``callback()`` every ``period_sec`` seconds from the executor spinning its node."""

    def __init__(self, node: Node, period_sec: float, callback: Callable[[], Any]):
        if period_sec <= 0:
            raise ValueError(f"timer period must be > 0, got {period_sec}")
        self.node = node
        self.timer_period_ns = int(period_sec * 1e9)
        self.callback = callback
        self._canceled = False
        self.claimed = False  # an executor took it and runs it now
        self.next_due = time.monotonic() + period_sec

    @property
    def period_sec(self) -> float:
        """The period in seconds."""
        return self.timer_period_ns / 1e9

    def is_ready(self, now: float) -> bool:
        """Whether the timer is due and not already running."""
        return not self._canceled and not self.claimed and now >= self.next_due

    def fire(self) -> None:
        """Run the callback once and schedule the next call (skipping missed periods)."""
        self.next_due = max(self.next_due + self.period_sec, time.monotonic())
        try:
            self.callback()
        finally:
            self.claimed = False
            self.node._notify()

    def cancel(self) -> None:
        """Stop calling back."""
        self._canceled = True

    def is_canceled(self) -> bool:
        """True after cancel()."""
        return self._canceled

    def reset(self) -> None:
        """Restart the period from now."""
        self._canceled = False
        self.next_due = time.monotonic() + self.period_sec
        self.node._notify()

    def destroy(self) -> None:
        """Cancel and forget."""
        self.cancel()
        self.node._forget(self)


def _join(namespace: str, name: str) -> str:
    return (namespace.rstrip("/") + "/" + name).replace("//", "/")


class _NodeType(type):
    """Makes a node serve once its constructor (a subclass's included) has returned."""

    def __call__(cls, *args: Any, **kwargs: Any) -> Any:
        node = super().__call__(*args, **kwargs)
        node._start_serving()
        return node


USE_SIM_TIME = "use_sim_time"


class Node(metaclass=_NodeType):
    """A ROS node sharing the process's participant; mirrors rclpy's ``Node``.

    Services made while the node is being built (its parameter services, a subclass's own) are
    advertised as ready when the constructor returns: a client that finds one ready gets its answer
    without waiting for the rest of the construction (docs/design.md §2).
    """

    def __init__(
        self,
        node_name: str,
        *,
        namespace: str | None = None,
        cli_args: list[str] | None = None,
        context: Context | None = None,
        enable_rosout: bool = True,
        parameter_overrides: dict[str, Any] | None = None,
        start_parameter_services: bool = True,
    ):
        self.context = context or get_context()
        local_args = RosArguments()
        if cli_args:
            local_args, _rest = parse_ros_args(list(cli_args))
        self._args = RosArguments()
        self._args.extend(self.context.ros_args)
        self._args.extend(local_args)
        name, ns = node_name, namespace or "/"
        for target, source, replacement in self._args.remaps:
            if target not in (None, node_name):
                continue
            if source == "__node" or source == "__name":
                name = replacement
            elif source == "__ns":
                ns = replacement
        if not ns.startswith("/"):
            ns = "/" + ns  # as rclpy's Node: a relative namespace is taken from the root
        self._name = validate_node_name(name)
        self._namespace = validate_namespace(ns)
        self.created_wall_ns = time.time_ns()  # its age, and compared with other participants' announcement stamps
        self.refusal: str | None = None  # why this node stopped: a node of its name was already on the graph
        self._lock = threading.RLock()
        self._queue: deque[Callable[[], None]] = deque()
        self._entities: list[Any] = []
        self.timers: list[Timer] = []
        self._parameters: dict[str, Parameter] = {}
        self._overrides = parameter_overrides_for(self._args, self._name, self.get_fully_qualified_name())
        for key, value in (parameter_overrides or {}).items():
            self._overrides[key] = (value, "parameter_overrides")
        self._destroyed = False
        self._serving = False  # True once the constructor returned: services get their reply writers
        self._logger = Logger(self._logger_name(), self._log_level())
        self._rosout = None
        # On the graph before its first entity, as rmw's nodes: a node made a moment after another of its
        # name then finds that one's announcement older than itself (Context._on_discovery).
        with self.context.lock:
            holder = self.context.node_elsewhere(self._namespace, self._name)
            if holder is None:
                self.context.nodes.append(self)
        if holder is not None:
            raise DuplicateNodeError(self.context.duplicate_message(self.get_fully_qualified_name(), holder))
        self.context.publish_discovery_info()
        if enable_rosout:
            self._rosout = self.create_publisher(get_type("rcl_interfaces/msg/Log"), "/rosout", ROSOUT)
            self._logger = Logger(self._logger_name(), self._log_level(), self._publish_log)
        # As rclpy: ~/list_parameters, ~/get_parameters, … so `ros2 param` reaches this node.
        self._parameter_services = ParameterServices(self, self._parameters) if start_parameter_services else None
        # Every rclpy node has it (its TimeSource); these nodes keep wall time, so only false is accepted.
        try:
            self.declare_parameter(USE_SIM_TIME, False, description="use /clock as the node's time, as rclpy; "
                                                                    "these nodes run on wall time: false only",
                                   validator=lambda v: v is False or "these nodes run on wall time (no /clock); "
                                                                     "set it false")
        except ParameterError:
            self.destroy_node()  # its endpoints must not stay on the graph
            raise

    def refuse_as_duplicate(self, holder: bytes) -> None:
        """Another participant announced this node's name first: say so once and stop the process's graph."""
        if self.refusal is not None:
            return
        self.refusal = self.context.duplicate_message(self.get_fully_qualified_name(), holder)
        self.get_logger().error(self.refusal)
        self.context.request_shutdown()

    # -- names -------------------------------------------------------------------------------------

    def get_name(self) -> str:
        """The node name (after ``-r __node:=`` remapping)."""
        return self._name

    def get_namespace(self) -> str:
        """The namespace (after ``-r __ns:=`` remapping)."""
        return self._namespace

    def get_fully_qualified_name(self) -> str:
        """``/namespace/name``."""
        return _join(self._namespace, self._name)

    def resolve_name(self, name: str) -> str:
        """Absolute topic/service name: relative names go under the namespace, ``~`` under the node."""
        if name.startswith("~"):
            resolved = _join(self.get_fully_qualified_name(), name[1:].lstrip("/"))
        elif name.startswith("/"):
            resolved = name
        else:
            resolved = _join(self._namespace, name)
        for target, source, replacement in self._args.remaps:
            if target in (None, self._name) and not source.startswith("__"):
                if source == resolved or _join(self._namespace, source) == resolved:
                    return replacement if replacement.startswith("/") else _join(self._namespace, replacement)
        return resolved

    # -- entities ----------------------------------------------------------------------------------

    def _add(self, entity: Any) -> Any:
        with self._lock:
            self._entities.append(entity)
        if not self._destroyed and self in self.context.nodes:
            self.context.publish_discovery_info()
        return entity

    def _start_serving(self) -> None:
        """Open the services made so far and every later one at once; announce their reply writers."""
        with self._lock:
            self._serving = True
            services = [entity for entity in self._entities if isinstance(entity, Service)]
        opened = [service.open() for service in services]
        if any(opened) and not self._destroyed and self in self.context.nodes:
            self.context.publish_discovery_info()

    def _forget(self, entity: Any) -> None:
        with self._lock:
            if entity in self._entities:
                self._entities.remove(entity)
            if entity in self.timers:
                self.timers.remove(entity)
        if not self._destroyed:
            self.context.publish_discovery_info()

    def _endpoint_gids(self) -> tuple[list[bytes], list[bytes]]:
        readers: list[bytes] = []
        writers: list[bytes] = []
        with self._lock:
            for entity in self._entities:
                entity_readers, entity_writers = entity._gids()
                readers += entity_readers
                writers += entity_writers
        return readers, writers

    def create_publisher(self, msg_type: type, topic: str, qos_profile: QoSProfile | int = 10) -> Publisher:
        """A publisher of ``msg_type`` on ``topic``."""
        return self._add(Publisher(self, msg_type, self.resolve_name(topic), as_profile(qos_profile)))

    def create_subscription(
        self,
        msg_type: type,
        topic: str,
        callback: Callable,
        qos_profile: QoSProfile | int = 10,
        *,
        raw: bool = False,
        with_info: bool = False,
    ) -> Subscription:
        """Call ``callback(msg)`` per message (``raw``: the CDR bytes; ``with_info``: ``(msg, info)``)."""
        return self._add(
            Subscription(
                self,
                msg_type,
                self.resolve_name(topic),
                callback,
                as_profile(qos_profile),
                raw=raw,
                with_info=with_info,
            )
        )

    def create_service(
        self, srv_type: type, srv_name: str, callback: Callable, qos_profile: QoSProfile = SERVICES,
        deferred: bool = False,
    ) -> Service:
        """Serve ``callback(request, response) -> response``.

        ``deferred``: ``callback(request, reply)`` instead, which may return at once and answer later, from
        any thread, with ``reply(response)`` (an action's get_result waits so for its goal to end, while the
        node goes on serving).
        """
        _require_service(srv_type)
        service = self._add(Service(self, srv_type, self.resolve_name(srv_name), callback, qos_profile,
                                    deferred=deferred))
        # A node that serves already: this service is ready at once (both sides of the race open it once).
        if self._serving and service.open() and not self._destroyed and self in self.context.nodes:
            self.context.publish_discovery_info()
        return service

    def create_client(self, srv_type: type, srv_name: str, qos_profile: QoSProfile = SERVICES) -> Client:
        """A client of a service."""
        _require_service(srv_type)
        return self._add(Client(self, srv_type, self.resolve_name(srv_name), qos_profile))

    def create_timer(self, timer_period_sec: float, callback: Callable[[], Any]) -> Timer:
        """Call ``callback()`` periodically from the executor that spins this node."""
        timer = Timer(self, timer_period_sec, callback)
        with self._lock:
            self.timers.append(timer)
        self._notify()
        return timer

    def destroy_publisher(self, publisher: Publisher) -> None:
        """Rclpy spelling of ``publisher.destroy()``."""
        publisher.destroy()

    def destroy_subscription(self, subscription: Subscription) -> None:
        """Rclpy spelling of ``subscription.destroy()``."""
        subscription.destroy()

    def destroy_client(self, client: Client) -> None:
        """Rclpy spelling of ``client.destroy()``."""
        client.destroy()

    def destroy_service(self, service: Service) -> None:
        """Rclpy spelling of ``service.destroy()``."""
        service.destroy()

    def destroy_timer(self, timer: Timer) -> None:
        """Rclpy spelling of ``timer.destroy()``."""
        timer.destroy()

    def destroy_node(self) -> None:
        """Delete every entity of the node and leave the graph."""
        if self._destroyed:
            return
        self._destroyed = True
        with self._lock:
            entities, self._entities = list(self._entities), []
            timers, self.timers = list(self.timers), []
            self._queue.clear()
        for timer in timers:
            timer.cancel()
        for entity in entities:
            type(entity).destroy(entity)
        with self.context.lock:
            if self in self.context.nodes:
                self.context.nodes.remove(self)
        try:
            self.context.publish_discovery_info()
        except Exception:  # noqa: BLE001 - the participant may be going away too
            pass
        self._notify()

    # -- callbacks for executors -------------------------------------------------------------------

    def _enqueue(self, work: Callable[[], None]) -> None:
        with self.context.work_available:
            if self._destroyed:
                return
            self._queue.append(work)
            self.context.work_available.notify_all()

    def _notify(self) -> None:
        with self.context.work_available:
            self.context.work_available.notify_all()

    def _take_work(self, now: float) -> Callable[[], None] | None:
        """The next ready callback (message, request or due timer), or None. Call with the context lock."""
        if self._queue:
            return self._queue.popleft()
        for timer in self.timers:
            if timer.is_ready(now):
                timer.claimed = True
                return _TimerRun(timer)
        return None

    def _next_timer_due(self) -> float:
        due = [timer.next_due for timer in self.timers if not timer.is_canceled() and not timer.claimed]
        return min(due, default=float("inf"))

    # -- parameters --------------------------------------------------------------------------------

    def declare_parameter(
        self,
        name: str,
        value: Any,
        *,
        description: str = "",
        read_only: bool = False,
        validator: Callable[[Any], Any] | None = None,
    ) -> Parameter:
        """Declare a parameter; a ``--ros-args -p`` / ``--params-file`` override replaces the default.

        The type is the default's; a wrong-typed override or one ``validator`` rejects (it returns
        False or a message) raises :class:`ParameterError` naming the parameter and the source.
        """
        if name in self._parameters:
            raise ParameterError(
                f"parameter {name!r} of {self.get_fully_qualified_name()} is already declared"
            )
        if value is None:
            raise ParameterError(f"parameter {name!r}: a default value is needed to know its type")
        parameter = Parameter(name, value, description=description, read_only=read_only, validator=validator)
        parameter.value = validate(parameter, value, "its default")
        if name in self._overrides:
            override, source = self._overrides[name]
            parameter.value = validate(parameter, override, f"{source} for {self.get_fully_qualified_name()}")
        self._parameters[name] = parameter
        return parameter

    def declare_parameters(self, namespace: str, parameters: list[tuple]) -> list[Parameter]:
        """Declare several ``(name, value[, description])`` under a dotted prefix."""
        prefix = f"{namespace}." if namespace else ""
        declared = []
        for item in parameters:
            name, value, *rest = item
            declared.append(self.declare_parameter(prefix + name, value, description=rest[0] if rest else ""))
        return declared

    def has_parameter(self, name: str) -> bool:
        """Whether ``name`` is declared."""
        return name in self._parameters

    def get_parameter(self, name: str) -> Parameter:
        """A declared parameter (``.value``)."""
        try:
            return self._parameters[name]
        except KeyError:
            raise ParameterError(
                f"parameter {name!r} of {self.get_fully_qualified_name()} is not declared"
            ) from None

    def get_parameters(self, names: list[str]) -> list[Parameter]:
        """Several declared parameters."""
        return [self.get_parameter(name) for name in names]

    def set_parameters(self, parameters: list[Parameter]) -> list[SetParametersResult]:
        """Change declared parameters; each result says whether it was accepted and why not."""
        results = []
        for candidate in parameters:
            try:
                declared = self.get_parameter(candidate.name)
                if declared.read_only:
                    raise ParameterError(f"parameter {candidate.name!r} is read-only")
                declared.value = validate(declared, candidate.value, "set_parameters")
                results.append(SetParametersResult(True, ""))
            except ParameterError as error:
                results.append(SetParametersResult(False, str(error)))
        return results

    # -- logging -----------------------------------------------------------------------------------

    def _logger_name(self) -> str:
        parts = [part for part in self._namespace.split("/") if part] + [self._name]
        return ".".join(parts)

    def _log_level(self) -> int:
        level = 20
        for logger, text in self._args.log_levels:
            if logger is None or logger == self._logger_name():
                level = level_number(text)
        return level

    def _publish_log(self, level: int, text: str, file: str, function: str, line: int) -> None:
        if self._rosout is None or self._destroyed:
            return
        log_type = get_type("rcl_interfaces/msg/Log")
        now = time.time_ns()
        stamp = get_type("builtin_interfaces/msg/Time")(sec=now // 1_000_000_000, nanosec=now % 1_000_000_000)
        self._rosout.publish(
            log_type(
                stamp=stamp,
                level=level,
                name=self._logger.name,
                msg=text,
                file=file,
                function=function,
                line=line,
            )
        )

    def get_logger(self) -> Logger:
        """The node's logger (stderr and /rosout)."""
        return self._logger

    # -- graph -------------------------------------------------------------------------------------

    def get_node_names_and_namespaces(self) -> list[tuple[str, str]]:
        """``(name, namespace)`` of every node in the graph (from ros_discovery_info)."""
        return sorted({(name, namespace) for namespace, name, _info in self.context.discovered_nodes()})

    def get_node_names(self) -> list[str]:
        """Names of every node in the graph."""
        return [name for name, _ns in self.get_node_names_and_namespaces()]

    def get_topic_names_and_types(self) -> list[tuple[str, list[str]]]:
        """ROS topics (``rt/`` DDS topics) with their types, from DDS discovery."""
        return _names_and_types(self.context, "rt", "")

    def get_service_names_and_types(self) -> list[tuple[str, list[str]]]:
        """ROS services (``rq/…Request`` topics) with their types."""
        return _names_and_types(self.context, "rq", "Request")

    def get_publishers_info_by_topic(self, topic_name: str) -> list[TopicEndpointInfo]:
        """Every discovered publisher of a topic with its type, hash, GID and QoS."""
        return _endpoint_infos(self.context, "publications", self.resolve_name(topic_name))

    def get_subscriptions_info_by_topic(self, topic_name: str) -> list[TopicEndpointInfo]:
        """Every discovered subscription of a topic."""
        return _endpoint_infos(self.context, "subscriptions", self.resolve_name(topic_name))

    def count_publishers(self, topic_name: str) -> int:
        """Number of publishers of a topic in the graph."""
        return len(self.get_publishers_info_by_topic(topic_name))

    def count_subscribers(self, topic_name: str) -> int:
        """Number of subscriptions of a topic in the graph."""
        return len(self.get_subscriptions_info_by_topic(topic_name))

    def __repr__(self) -> str:
        return f"Node({self.get_fully_qualified_name()!r})"


@dataclass
class SetParametersResult:
    """Outcome of one ``set_parameters`` item."""

    successful: bool
    reason: str


class _TimerRun:
    """A due timer as a work item."""

    __slots__ = ("timer",)

    def __init__(self, timer: Timer):
        self.timer = timer

    def __call__(self) -> None:
        self.timer.fire()


def _require_service(srv_type: Any) -> None:
    if not (isinstance(srv_type, type) and issubclass(srv_type, ServiceType)):
        raise TypeError(f"{srv_type!r} is not a service type (use ros.get_type('pkg/srv/Name'))")


def parameter_overrides_for(
    args: RosArguments, name: str, fully_qualified_name: str
) -> dict[str, tuple[Any, str]]:
    """Overrides that apply to one node (params files first, then ``-p`` items)."""
    return parameter_overrides(args, name, fully_qualified_name)


def _ros_type_of_dds(dds_type: str) -> str:
    """``pkg::msg::dds_::T_`` -> ``pkg/msg/T``."""
    match = re.fullmatch(r"(\w+)::(msg|srv)::dds_::(\w+)_", dds_type)
    if not match:
        return dds_type
    package, kind, base = match.groups()
    if kind == "srv":
        base = re.sub(r"_(Request|Response)$", "", base)
    return f"{package}/{kind}/{base}"


def _names_and_types(context: Context, prefix: str, suffix: str) -> list[tuple[str, list[str]]]:
    found: dict[str, set[str]] = {}
    kinds = ("publications", "subscriptions")
    for kind in kinds:
        for endpoint in context.endpoints(kind):
            topic = endpoint.topic_name
            if not topic.startswith(prefix + "/") or not topic.endswith(suffix):
                continue
            name = topic[len(prefix) : len(topic) - len(suffix)] if suffix else topic[len(prefix) :]
            found.setdefault(name, set()).add(_ros_type_of_dds(endpoint.type_name))
    return sorted((name, sorted(types)) for name, types in found.items())


def _endpoint_infos(context: Context, kind: str, topic_name: str) -> list[TopicEndpointInfo]:
    # The node of each endpoint, from the nodes' announcements (rmw's graph cache does the same).
    owners: dict[bytes, tuple[str, str]] = {}
    for namespace, name, entities in context.discovered_nodes():
        gids = entities.writer_gid_seq if kind == "publications" else entities.reader_gid_seq
        for gid in gids:
            owners[bytes(bytearray(gid.data))[:16]] = (namespace, name)
    infos = []
    for endpoint in context.endpoints(kind):
        if endpoint.topic_name != "rt" + topic_name:
            continue
        user = parse_user_data(_user_data_of(endpoint))
        namespace, name = owners.get(endpoint.key.bytes, ("", ""))
        infos.append(
            TopicEndpointInfo(
                topic_name=topic_name,
                topic_type=_ros_type_of_dds(endpoint.type_name),
                topic_type_hash=user.get("typehash", ""),
                endpoint_gid=endpoint.key.bytes,
                qos_profile=from_dds(endpoint.qos),
                node_name=name,
                node_namespace=namespace,
            )
        )
    return infos
