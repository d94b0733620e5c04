"""Two OS processes on loopback: topics, latched topics, services, discovery info, raw wire bytes.

The peer process is this file run as a script (``python tests/test_ros_processes.py``); it serves
``/peer/collect``, publishes ``/peer/latched`` once (transient local) and answers ``/peer/ping``
on ``/peer/pong``. It exits cleanly on SIGTERM.
"""

import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from goid_curriculum import ros

OBS_DIM = 41


def run_peer() -> None:
    ros.init(sys.argv)
    node = ros.Node("peer_server", namespace="/")
    string_type = ros.get_type("std_msgs/msg/String")
    collect = ros.get_type("goid_interfaces/srv/Collect")
    latched = node.create_publisher(string_type, "/peer/latched", ros.qos.LATCHED)
    latched.publish(string_type(data="latched-1"))
    pong = node.create_publisher(string_type, "/peer/pong", 10)
    node.create_subscription(
        string_type, "/peer/ping", lambda msg: pong.publish(string_type(data="pong:" + msg.data)), 10
    )

    def handle_collect(request, response):
        if request.num_samples == 0:
            response.ok = False
            response.error = "num_samples must be > 0"
            return response
        time.sleep(0.05)  # overlap concurrent calls
        rows = request.num_samples
        response.ok = True
        response.batch.obs_dim = OBS_DIM
        response.batch.observations = np.full(rows * OBS_DIM, request.seed, np.float32)
        response.batch.terminated = np.arange(rows, dtype=np.uint64).astype(np.uint8)
        return response

    node.create_service(collect, "/peer/collect", handle_collect)
    print("READY", flush=True)
    executor = ros.MultiThreadedExecutor(num_threads=2)
    executor.add_node(node)
    executor.spin()  # returns on SIGTERM
    node.destroy_node()
    ros.shutdown()
    print("CLEAN EXIT", flush=True)


@pytest.fixture(scope="module")
def peer(ros_module_env):
    process = subprocess.Popen(
        [sys.executable, __file__],
        env=ros_module_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = process.stdout.readline()
    assert line.strip() == "READY", process.stderr.read()
    ros.init([])
    yield process
    if process.poll() is None:
        process.kill()
        process.wait()


def test_latched_topic_reaches_late_subscriber(peer):
    time.sleep(0.3)  # the peer published long before we subscribe
    node = ros.Node("late_listener")
    received = []
    node.create_subscription(
        ros.get_type("std_msgs/msg/String"),
        "/peer/latched",
        lambda m: received.append(m.data),
        ros.qos.LATCHED,
    )
    deadline = time.monotonic() + 5.0
    while not received and time.monotonic() < deadline:
        ros.spin_once(node, timeout_sec=0.2)
    assert received == ["latched-1"]
    node.destroy_node()


def test_publish_subscribe_across_processes(peer):
    string_type = ros.get_type("std_msgs/msg/String")
    node = ros.Node("pinger")
    replies = []
    node.create_subscription(string_type, "/peer/pong", lambda m: replies.append(m.data), 10)
    ping = node.create_publisher(string_type, "/peer/ping", 10)
    deadline = time.monotonic() + 20.0  # discovery can take seconds on a loaded machine
    while "pong:hello" not in replies and time.monotonic() < deadline:
        ping.publish(string_type(data="hello"))
        ros.spin_once(node, timeout_sec=0.1)
    assert "pong:hello" in replies
    node.destroy_node()


def test_concurrent_clients_bad_request_and_absent_service(peer):
    collect = ros.get_type("goid_interfaces/srv/Collect")
    clients = [ros.Node(f"caller_{i}").create_client(collect, "/peer/collect") for i in range(2)]
    assert all(client.wait_for_service(timeout_sec=5.0) for client in clients)
    results = {}

    def call(index):
        request = collect.Request(num_samples=1000 * (index + 1), seed=index + 7)
        results[index] = clients[index].call(request, timeout_sec=10.0)

    threads = [threading.Thread(target=call, args=(i,)) for i in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=15.0)
    for index in range(2):
        response = results[index]
        assert response.ok
        assert response.batch.observations.shape == (1000 * (index + 1) * OBS_DIM,)
        assert np.all(response.batch.observations == index + 7)
    bad = clients[0].call(collect.Request(num_samples=0), timeout_sec=5.0)
    assert not bad.ok and "num_samples" in bad.error
    assert clients[1].call(collect.Request(num_samples=3, seed=1), timeout_sec=5.0).ok  # still serving

    absent = clients[0].node.create_client(collect, "/peer/absent")
    assert not absent.wait_for_service(timeout_sec=0.3)
    start = time.monotonic()
    with pytest.raises(ros.ServiceTimeout, match="/peer/absent.*no server"):
        absent.call(collect.Request(num_samples=1), timeout_sec=0.5)
    assert time.monotonic() - start < 2.0
    for client in clients:
        client.node.destroy_node()


def _raw_reader(topic_name, ros_type, depth=10, durability="volatile"):
    """A plain cyclonedds reader (not our subscription) on a DDS topic, for raw wire bytes."""
    from cyclonedds.sub import DataReader

    context = ros.get_context()
    profile = ros.QoSProfile(depth=depth, durability=durability)
    return DataReader(context.participant, context.topic(topic_name, ros_type), profile.to_dds())


def _take_raw(reader, timeout=5.0, predicate=lambda data: True):
    from cyclonedds._clayer import ddspy_take

    from goid_curriculum.ros.context import ANY_STATE

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for data, info in ddspy_take(reader._ref, ANY_STATE, 64):
            if info.valid_data and predicate(data):
                return data
        time.sleep(0.02)
    raise AssertionError("no raw sample arrived")


def test_request_bytes_carry_guid_and_sequence_header(peer):
    collect = ros.get_type("goid_interfaces/srv/Collect")
    raw_requests = _raw_reader("rq/peer/collectRequest", "goid_interfaces/srv/Collect_Request")
    raw_replies = _raw_reader("rr/peer/collectReply", "goid_interfaces/srv/Collect_Response")
    client = ros.Node("header_check").create_client(collect, "/peer/collect")
    assert client.wait_for_service(timeout_sec=5.0)
    time.sleep(0.2)  # let the raw readers match the peer too
    response = client.call(collect.Request(num_samples=2, seed=5, iteration=3), timeout_sec=5.0)
    assert response.ok
    request_bytes = _raw_take_from(raw_requests, client)
    reply_bytes = _raw_take_from(raw_replies, client)
    guid, sequence = struct.unpack_from("<Qq", request_bytes, 4)
    assert request_bytes[:4] == b"\x00\x01\x00\x00" and sequence == 1
    assert struct.unpack_from("<Qq", reply_bytes, 4) == (guid, sequence)  # the server echoes both
    # The body after the 16-byte header is a plain CDR request (an independent reader agrees).
    from goid_curriculum.ros.typesys import typestore

    body = typestore().deserialize_cdr(
        b"\x00\x01\x00\x00" + request_bytes[20:], "goid_interfaces/srv/Collect_Request"
    )
    assert (body.num_samples, body.seed, body.iteration) == (2, 5, 3)
    client.node.destroy_node()


def _raw_take_from(reader, client):
    return _take_raw(reader, predicate=lambda data: struct.unpack_from("<Q", data, 4)[0] == client._guid)


def test_discovery_info_lists_nodes_and_endpoint_gids(peer):
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication

    from goid_curriculum.ros.typesys import typestore

    reader = _raw_reader(
        "ros_discovery_info",
        "rmw_dds_common/msg/ParticipantEntitiesInfo",
        depth=50,
        durability="transient_local",
    )

    def from_peer(data):
        info = typestore().deserialize_cdr(data, "rmw_dds_common/msg/ParticipantEntitiesInfo")
        return any(node.node_name == "peer_server" for node in info.node_entities_info_seq)

    sample = typestore().deserialize_cdr(
        _take_raw(reader, predicate=from_peer), "rmw_dds_common/msg/ParticipantEntitiesInfo"
    )
    (peer_node,) = [n for n in sample.node_entities_info_seq if n.node_name == "peer_server"]
    assert peer_node.node_namespace == "/"
    writer_gids = {bytes(gid.data) for gid in peer_node.writer_gid_seq}
    reader_gids = {bytes(gid.data) for gid in peer_node.reader_gid_seq}
    # Every DDS writer the peer has for its ROS entities is listed, and carries a typehash.
    publications = BuiltinDataReader(ros.get_context().participant, BuiltinTopicDcpsPublication)
    deadline = time.monotonic() + 5.0
    found = {}
    while time.monotonic() < deadline and len(found) < 10:
        for endpoint in publications.take(N=1000):
            if hasattr(endpoint, "participant_key") and endpoint.participant_key.bytes == bytes(
                sample.gid.data
            ):
                found[endpoint.topic_name] = endpoint
        time.sleep(0.05)
    for topic in ("rt/peer/latched", "rt/peer/pong", "rt/rosout", "rr/peer/collectReply",
                  "rr/peer_server/list_parametersReply", "rr/peer_server/get_parametersReply"):
        assert topic in found, sorted(found)
        assert found[topic].key.bytes in writer_gids
        user_data = found[topic].qos[ros_policy_userdata()].data.decode()
        assert "typehash=RIHS01_" in user_data
    assert found["rt/peer/pong"].qos[ros_policy_userdata()].data.decode() == (
        "typehash=RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18;"
    )
    # /peer/ping subscription, /peer/collect's request reader and the six parameter services' (as rclpy)
    assert len(reader_gids) == 8
    names = ros.Node("graph_probe").get_node_names()
    assert "peer_server" in names and "graph_probe" in names


def ros_policy_userdata():
    from cyclonedds.core import Policy

    return Policy.Userdata


# What rmw_cyclonedds_cpp (Jazzy) puts in the USER_DATA of its ros_discovery_info writer and reader:
# the RIHS01 hash of rmw_dds_common/msg/ParticipantEntitiesInfo (rmw_dds_common's generated
# ParticipantEntitiesInfo.json; the same value in rmw_cyclonedds' and rmw_zenoh's sources).
JAZZY_DISCOVERY_USER_DATA = "typehash=RIHS01_91a0593bacdcc50ea9bdcf849a938b128412cc1ea821245c663bcd26f83c295e;"


def test_discovery_type_hash_is_jazzys():
    from goid_curriculum.ros.context import DISCOVERY_TYPE, discovery_user_data

    assert ros.type_hash(DISCOVERY_TYPE) == JAZZY_DISCOVERY_USER_DATA[len("typehash="):-1]
    assert discovery_user_data().decode() == JAZZY_DISCOVERY_USER_DATA


def test_peer_discovery_endpoints_carry_the_type_hash(peer):
    """The peer process's ros_discovery_info writer and reader, seen through DCPSPublication /
    DCPSSubscription, carry Jazzy's typehash USER_DATA (without it rmw_cyclonedds warns "Failed to
    parse type hash for topic 'ros_discovery_info'" on every ros2 command)."""
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication, BuiltinTopicDcpsSubscription

    participant = ros.get_context().participant
    own = ros.get_context().gid
    found = {}
    readers = {kind: BuiltinDataReader(participant, builtin) for kind, builtin in
               (("writer", BuiltinTopicDcpsPublication), ("reader", BuiltinTopicDcpsSubscription))}
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and len(found) < 2:
        for kind, reader in readers.items():
            for endpoint in reader.read(N=1000):
                if (hasattr(endpoint, "participant_key") and endpoint.topic_name == "ros_discovery_info"
                        and endpoint.participant_key.bytes != own):
                    found[kind] = endpoint
        time.sleep(0.05)
    assert sorted(found) == ["reader", "writer"], found
    for endpoint in found.values():
        assert endpoint.type_name == "rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"
        assert endpoint.qos[ros_policy_userdata()].data.decode() == JAZZY_DISCOVERY_USER_DATA


def test_sigterm_ends_spin_cleanly_and_invalid_samples_are_skipped(peer):
    string_type = ros.get_type("std_msgs/msg/String")
    node = ros.Node("survivor")
    received = []
    node.create_subscription(string_type, "/peer/latched", received.append, ros.qos.LATCHED)
    deadline = time.monotonic() + 5.0
    while not received and time.monotonic() < deadline:
        ros.spin_once(node, timeout_sec=0.2)
    skipped_before = ros.get_context().invalid_samples_skipped
    peer.send_signal(signal.SIGTERM)
    out, err = peer.communicate(timeout=10.0)
    assert peer.returncode == 0, err
    assert "CLEAN EXIT" in out
    deadline = time.monotonic() + 3.0
    while ros.get_context().invalid_samples_skipped == skipped_before and time.monotonic() < deadline:
        ros.spin_once(node, timeout_sec=0.1)
    assert ros.get_context().invalid_samples_skipped > skipped_before  # the writer left: skipped
    assert all(isinstance(msg, string_type) for msg in received)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    run_peer()
