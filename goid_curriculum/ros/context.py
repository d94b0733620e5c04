"""The process-wide ROS context: one DDS participant, one receive thread, the graph, shutdown.

As rmw does per context, every Node of the process shares one DDS participant (USER_DATA
``enclave=/;``) and one ``ros_discovery_info`` writer that lists every node with its endpoint GIDs.

One receive thread waits on all readers of the process. It hands subscription samples and service
requests to the owning node's callback queue (executors run them), and completes service-client
futures directly: a client's reply never waits for an executor, so a service call made inside a
callback cannot deadlock on its own reply.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from cyclonedds._clayer import ddspy_take, ddspy_write
from cyclonedds.builtin import (
    BuiltinDataReader,
    BuiltinTopicDcpsParticipant,
    BuiltinTopicDcpsPublication,
    BuiltinTopicDcpsSubscription,
)
from cyclonedds.core import (
    GuardCondition,
    InstanceState,
    Policy,
    Qos,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from goid_curriculum.ros import cdr, config, idl
from goid_curriculum.ros.arguments import RosArguments, parse_ros_args
from goid_curriculum.ros.qos import QoSProfile
from goid_curriculum.ros.typesys import get_type, type_hash

ANY_STATE = SampleState.Any | ViewState.Any | InstanceState.Any
_TAKE_BATCH = 64
DISCOVERY_TOPIC = "ros_discovery_info"
DUPLICATE_WINDOW_S = 10.0  # a node this young that finds its name taken is the newcomer, and stops
DISCOVERY_TYPE = "rmw_dds_common/msg/ParticipantEntitiesInfo"
DISCOVERY_QOS = QoSProfile(depth=1, durability="transient_local")
# How long after a first SIGINT / SIGTERM a repeated one counts as the same stop request: a terminal's
# Ctrl-C reaches every process of the group at once and a launcher then sends its own signal.
REPEATED_SIGNAL_WINDOW_S = 3.0


def discovery_user_data() -> bytes:
    """USER_DATA of the ``ros_discovery_info`` writer and reader, as rmw_cyclonedds_cpp sets it.

    ``typehash=RIHS01_<hash of rmw_dds_common/msg/ParticipantEntitiesInfo>;``: without it every
    rmw_cyclonedds peer warns "Failed to parse type hash for topic 'ros_discovery_info'".
    """
    return f"typehash={type_hash(DISCOVERY_TYPE)};".encode()


def discovery_qos(depth: int = 1) -> Qos:
    """QoS of the ``ros_discovery_info`` endpoints: transient local, reliable, with the type hash."""
    return Qos(*DISCOVERY_QOS.with_depth(depth).to_dds(), Policy.Userdata(discovery_user_data()))


class NotInitialized(RuntimeError):
    """The ROS context was shut down (or never started) when something needed it."""


class ReaderEntry:
    """A reader the receive thread drains; ``on_sample(data, info)`` gets each valid sample."""

    __slots__ = ("reader", "condition", "on_sample")

    def __init__(self, reader: DataReader, condition: ReadCondition, on_sample: Callable[[bytes, Any], None]):
        self.reader = reader
        self.condition = condition
        self.on_sample = on_sample


class Context:
    """One DDS participant and its receive thread; created by :func:`goid_curriculum.ros.init`."""

    def __init__(self, ros_args: RosArguments, env: dict[str, str] | None = None):
        env = dict(os.environ if env is None else env)
        self.ros_args = ros_args
        self.domain_id = config.domain_id(env)
        self.config_xml = config.cyclone_config(env)
        self._domain = Domain(self.domain_id, self.config_xml)
        self.participant = DomainParticipant(self.domain_id, qos=Qos(Policy.Userdata(b"enclave=/;")))
        self.gid = self.participant.guid.bytes
        self.lock = threading.RLock()
        # Executors wait on this condition; nodes notify it when work arrives or shuts down.
        self.work_available = threading.Condition(self.lock)
        self.shutdown_requested = False
        self.shutdown_requested_at: float | None = None  # time.monotonic() of the first request
        self.invalid_samples_skipped = 0  # no-data samples (a writer left), counted for tests
        self.nodes: list[Any] = []
        self._topics: dict[tuple[str, str], Topic] = {}
        self._readers: dict[int, ReaderEntry] = {}
        self._waitset = WaitSet(self.participant)
        self._wakeup = GuardCondition(self.participant)
        self._waitset.attach(self._wakeup)
        self._discovery_writer: DataWriter | None = None
        self._discovery_samples: dict[bytes, Any] = {}
        self._announced_since: dict[bytes, dict[tuple[str, str], int]] = {}  # GID -> node -> oldest stamp
        self._graph_readers: dict[str, BuiltinDataReader] = {}
        # Per builtin reader: (condition on samples not read yet, condition on live instances).
        self._graph_conditions: dict[str, tuple[ReadCondition, ReadCondition]] = {}
        self._graph_cache: dict[str, list[Any]] = {}
        self._graph_generation: dict[str, int] = {}  # bumped on every re-read of a builtin topic
        self._graph_lock = threading.Lock()
        self._start_discovery()
        self._running = True
        self._thread = threading.Thread(target=self._receive_loop, name="ros-receive", daemon=True)
        self._thread.start()

    # -- topics, readers, writers ------------------------------------------------------------------

    def topic(self, dds_name: str, ros_type: str) -> Topic:
        """The (cached) DDS topic of a name and a ROS type (``pkg/msg/T`` or ``pkg/srv/T_Request``)."""
        key = (dds_name, ros_type)
        with self.lock:
            found = self._topics.get(key)
            if found is None:
                found = self._topics[key] = Topic(self.participant, dds_name, idl.idl_class(ros_type))
            return found

    def add_reader(self, reader: DataReader, on_sample: Callable[[bytes, Any], None]) -> None:
        """Let the receive thread drain ``reader`` and call ``on_sample(data, info)`` per valid sample."""
        condition = ReadCondition(reader, ANY_STATE)
        with self.lock:
            self._readers[reader._ref] = ReaderEntry(reader, condition, on_sample)
            self._waitset.attach(condition)
        self._wakeup.set(True)

    def remove_reader(self, reader: DataReader) -> None:
        """Stop draining a reader (before deleting it)."""
        with self.lock:
            entry = self._readers.pop(reader._ref, None)
            if entry is not None:
                self._waitset.detach(entry.condition)

    def _receive_loop(self) -> None:
        while self._running:
            try:
                self._waitset.wait(1_000_000_000)
            except Exception:  # noqa: BLE001 - a deleted waitset during shutdown ends the loop
                if not self._running:
                    return
                raise
            self._wakeup.take()
            with self.lock:
                entries = list(self._readers.values())
            for entry in entries:
                self._drain(entry)

    def _drain(self, entry: ReaderEntry) -> None:
        while True:
            with self.lock:
                if entry.reader._ref not in self._readers:
                    return
                samples = ddspy_take(entry.reader._ref, ANY_STATE, _TAKE_BATCH)
            if isinstance(samples, int):
                return
            for data, info in samples:
                # A writer that leaves produces an invalid sample (no data): skip it.
                if not info.valid_data:
                    self.invalid_samples_skipped += 1
                    continue
                try:
                    entry.on_sample(data, info)
                except Exception as error:  # noqa: BLE001 - one bad sample must not kill the thread
                    print(
                        f"[ERROR] [ros]: dropping a sample on {entry.reader.topic.name}: {error!r}",
                        file=sys.stderr,
                    )
            if len(samples) < _TAKE_BATCH:
                return

    # -- ros_discovery_info and the graph ----------------------------------------------------------

    def _start_discovery(self) -> None:
        topic = self.topic(DISCOVERY_TOPIC, DISCOVERY_TYPE)
        self._discovery_writer = DataWriter(self.participant, topic, discovery_qos())
        self._discovery_reader = DataReader(self.participant, topic, discovery_qos(depth=100))
        self.add_reader(self._discovery_reader, self._on_discovery)
        for name, builtin in (
            ("participants", BuiltinTopicDcpsParticipant),
            ("publications", BuiltinTopicDcpsPublication),
            ("subscriptions", BuiltinTopicDcpsSubscription),
        ):
            reader = self._graph_readers[name] = BuiltinDataReader(self.participant, builtin)
            self._graph_conditions[name] = (
                ReadCondition(reader, SampleState.NotRead | ViewState.Any | InstanceState.Any),
                ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Alive))

    def _on_discovery(self, data: bytes, info: Any) -> None:
        try:
            sample = cdr.deserialize(data, get_type(DISCOVERY_TYPE))
        except cdr.SerializationError:
            return  # a peer's broken announcement: its nodes stay out of the graph
        gid = bytes(sample.gid.data)
        if gid == bytes(self.gid):
            return
        announced = {(n.node_namespace, n.node_name) for n in sample.node_entities_info_seq}
        with self.lock:
            self._discovery_samples[gid] = sample
            earlier, stamp = self._announced_since.get(gid, {}), info.source_timestamp
            since = self._announced_since[gid] = {key: min(earlier.get(key, stamp), stamp) for key in announced}
            nodes = list(self.nodes)
        # A node of ours that started moments ago under a name another participant already had stops.
        # An announcement's stamp is never older than the nodes it lists (ours: the newest one's making;
        # rmw's: the write), so one stamped before our node was made proves theirs the older, and a
        # newcomer's leaves ours serving.
        now = time.time_ns()
        for node in nodes:
            key = (node.get_namespace(), node.get_name())
            young = now - node.created_wall_ns < DUPLICATE_WINDOW_S * 1e9
            if young and not key[1].startswith("_") and since.get(key, node.created_wall_ns) < node.created_wall_ns:
                node.refuse_as_duplicate(gid)

    def node_elsewhere(self, namespace: str, name: str) -> bytes | None:
        """The GID of another live participant that announces the node `namespace`/`name`, None if none does."""
        if name.startswith("_"):
            return None  # hidden nodes (the ros2 daemon's) may repeat
        key = (namespace, name)
        for gid, _sample in self._live_announcements():
            if gid != bytes(self.gid) and key in self._announced_since.get(gid, {}):
                return gid
        return None

    def dead_local_participants(self) -> set[bytes]:
        """Participants of processes on this host that have ended (a SIGKILLed node's lingers until its lease ends).

        Cyclone announces each participant's ``__Hostname`` and ``__Pid``; a node restarted at once under
        its old name must not be refused for the lease's 10 s.
        """
        host = socket.gethostname()
        dead = set()
        for sample in self._alive("participants"):
            properties = {policy.key: policy.value for policy in sample.qos if isinstance(policy, Policy.Property)}
            pid = properties.get("__Pid", "")
            if properties.get("__Hostname") != host or not pid.isdigit() or int(pid) == os.getpid():
                continue
            try:
                os.kill(int(pid), 0)
            except ProcessLookupError:
                dead.add(sample.key.bytes)
            except PermissionError:
                pass  # another user's process: alive
        return dead

    def duplicate_message(self, fully_qualified_name: str, holder: bytes) -> str:
        """One line: which node is taken, by whom, and how to start this one anyway."""
        return (f"node {fully_qualified_name} is already on the graph (participant {holder.hex()[:12]} on "
                f"ROS_DOMAIN_ID {self.domain_id}); start this one under another name (-r __node:=NAME), "
                f"namespace (-r __ns:=/NS) or ROS_DOMAIN_ID")

    def publish_discovery_info(self) -> None:
        """Publish this participant's nodes and their reader / writer GIDs (``ros2 node list``)."""
        entities_type = get_type(DISCOVERY_TYPE)
        node_type = get_type("rmw_dds_common/msg/NodeEntitiesInfo")
        gid_type = get_type("rmw_dds_common/msg/Gid")
        with self.lock:
            nodes = []
            for node in self.nodes:
                readers, writers = node._endpoint_gids()
                nodes.append(
                    node_type(
                        node_namespace=node.get_namespace(),
                        node_name=node.get_name(),
                        reader_gid_seq=[gid_type(data=gid) for gid in readers],
                        writer_gid_seq=[gid_type(data=gid) for gid in writers],
                    )
                )
            sample = entities_type(gid=gid_type(data=self.gid), node_entities_info_seq=nodes)
            # Our own nodes are in the graph at once, not when our sample comes back through DDS.
            self._discovery_samples[bytes(self.gid)] = sample
            if self._discovery_writer is not None:
                # Stamped with the newest listed node's making, not the write: a later endpoint must not
                # make an old node look new to a participant that sees only this latest sample.
                made = max((node.created_wall_ns for node in self.nodes), default=None)
                write_raw(self._discovery_writer, cdr.serialize_to_buffer(sample), made)

    def _alive(self, name: str) -> list[Any]:
        """The live samples of a builtin topic, read again only when it holds samples not read before.

        Why: reading every endpoint converts each one's QoS in Python; the recorder asks every 0.1 s,
        and the full read held the GIL for 8 % of a training run's time, taken from the sims' shards.
        A new, changed or vanished endpoint (an invalid sample of its instance) is a sample not read.
        """
        return self._alive_and_generation(name)[0]

    def _alive_and_generation(self, name: str) -> tuple[list[Any], int]:
        reader = self._graph_readers[name]
        unread, alive = self._graph_conditions[name]
        with self._graph_lock:
            if reader.read(N=100_000, condition=unread) or name not in self._graph_cache:
                self._graph_cache[name] = [sample for sample in reader.read(N=100_000, condition=alive)
                                           if hasattr(sample, "key")]
                self._graph_generation[name] = self._graph_generation.get(name, 0) + 1
            return list(self._graph_cache[name]), self._graph_generation[name]

    def participants_alive(self) -> set[bytes]:
        """GUIDs of the DDS participants currently in the domain (ours included)."""
        return {sample.key.bytes for sample in self._alive("participants")}

    def _live_announcements(self) -> list[tuple[bytes, Any]]:
        """``(participant GID, ParticipantEntitiesInfo)`` of every live participant, ours included."""
        alive = (self.participants_alive() - self.dead_local_participants()) | {self.gid}
        with self.lock:
            return [(gid, s) for gid, s in self._discovery_samples.items() if gid in alive]

    def discovered_nodes(self) -> list[tuple[str, str, Any]]:
        """``(namespace, name, NodeEntitiesInfo)`` of every node announced by a live participant."""
        return [(n.node_namespace, n.node_name, n) for _gid, s in self._live_announcements()
                for n in s.node_entities_info_seq]

    def endpoints(self, kind: str) -> list[Any]:
        """Live discovered ``publications`` or ``subscriptions`` (cyclonedds DcpsEndpoint samples)."""
        return self._alive(kind)

    def endpoints_and_generation(self, kind: str) -> tuple[list[Any], int]:
        """``endpoints(kind)`` and a number that changes whenever that list may have changed."""
        return self._alive_and_generation(kind)

    # -- shutdown ----------------------------------------------------------------------------------

    def request_shutdown(self) -> None:
        """Make spinning executors return (signal handlers call this)."""
        with self.work_available:
            if not self.shutdown_requested:
                self.shutdown_requested_at = time.monotonic()
            self.shutdown_requested = True
            self.work_available.notify_all()

    def seconds_since_shutdown(self) -> float:
        """Seconds since shutdown was first requested; 0.0 while it was not."""
        if self.shutdown_requested_at is None:
            return 0.0
        return time.monotonic() - self.shutdown_requested_at

    def close(self) -> None:
        """Destroy every node, stop the receive thread and delete the participant."""
        self.request_shutdown()
        for node in list(self.nodes):
            node.destroy_node()
        self._running = False
        self._wakeup.set(True)
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)
        # Delete children before the participant so no Python object keeps a stale DDS handle
        # (handles could be reused by a later context's entities).
        with self.lock:
            entries, self._readers = list(self._readers.values()), {}
            topics, self._topics = list(self._topics.values()), {}
            graph_readers, self._graph_readers = list(self._graph_readers.values()), {}
            graph_conditions, self._graph_conditions = list(self._graph_conditions.values()), {}
            writer, self._discovery_writer = self._discovery_writer, None
        self._waitset.__del__()
        children = [entry.condition for entry in entries] + [entry.reader for entry in entries]
        children += [condition for pair in graph_conditions for condition in pair]
        children += [self._wakeup, writer, *graph_readers, *topics]
        for entity in children:
            if entity is not None:
                entity.__del__()
        self.participant.__del__()
        self._domain.__del__()


def write_raw(writer: DataWriter, data: bytes | bytearray, timestamp_ns: int | None = None) -> None:
    """Write serialized CDR bytes (header included) through a writer, padded to 4 like cyclonedds."""
    padding = (-len(data)) % 4
    if padding:
        data = bytes(data) + b"\x00" * padding
    elif not isinstance(data, bytes):
        data = bytes(data)
    from cyclonedds._clayer import ddspy_write_ts

    result = (
        ddspy_write(writer._ref, data)
        if timestamp_ns is None
        else ddspy_write_ts(writer._ref, data, timestamp_ns)
    )
    if result < 0:
        raise RuntimeError(f"DDS write failed on {writer.topic.name} (code {result})")


_context: Context | None = None
_context_lock = threading.Lock()


def get_context() -> Context:
    """The current context, started on first use without parsing any command line."""
    global _context
    with _context_lock:
        if _context is None:
            _context = Context(RosArguments())
        return _context


def current_context() -> Context | None:
    """The current context or None when none is running."""
    return _context


def init(args: list[str] | None = None, *, install_signal_handlers: bool = True) -> list[str]:
    """Start ROS: parse ``--ros-args … --`` out of ``args`` (sys.argv by default), return the rest.

    SIGINT / SIGTERM then make every spin return so the program can shut down cleanly. Repeats within
    ``REPEATED_SIGNAL_WINDOW_S`` of the first are the same request (a terminal's Ctrl-C and the
    launcher's own SIGINT); a later one raises KeyboardInterrupt and restores the default handler.
    """
    global _context, _first_signal_at
    argv = list(sys.argv if args is None else args)
    ros_args, rest = parse_ros_args(argv)
    with _context_lock:
        if _context is None:
            _context = Context(ros_args)
            _first_signal_at = None
        else:
            _context.ros_args.extend(ros_args)
    if install_signal_handlers and threading.current_thread() is threading.main_thread():
        _install_signal_handlers()
    return rest


_first_signal_at: float | None = None


def _install_signal_handlers() -> None:
    def handler(signum: int, _frame: Any) -> None:
        global _first_signal_at
        now = time.monotonic()
        if _first_signal_at is not None and now - _first_signal_at < REPEATED_SIGNAL_WINDOW_S:
            # The same stop again (the terminal's Ctrl-C reached the whole process group and the
            # launcher sent its own): the shutdown under way goes on undisturbed.
            return
        context = _context
        if context is None or context.shutdown_requested:
            # A later signal while already shutting down: fall back to the default behaviour.
            signal.signal(signum, signal.SIG_DFL)
            raise KeyboardInterrupt
        _first_signal_at = now
        context.request_shutdown()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def ok() -> bool:
    """True while the context runs and no shutdown was requested."""
    return _context is not None and not _context.shutdown_requested


def shutdown() -> None:
    """Destroy all nodes and the participant; ``init`` may be called again afterwards."""
    global _context
    with _context_lock:
        context, _context = _context, None
    if context is not None:
        context.close()
