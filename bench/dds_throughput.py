"""DDS throughput of our ROS runtime against raw cyclonedds-python, in the same run, on loopback.

1. Small messages: messages/s from a publisher to a subscription (std_msgs/String, 64 chars)
   vs a raw cyclonedds writer/reader of an ``array[uint8, 64]`` struct, same process, reliable,
   keep-all.
2. A Collect service round trip carrying a ~21 MB experience batch (100,000 samples, 41-dim
   observations, 8-dim actions, …) from a server in another process, vs a raw cyclonedds
   request/reply pair whose reply is one ``array[uint8, N]`` blob of the same size.

Prints medians and ratios (ours / raw). Usage: ``python bench/dds_throughput.py [--calls 7]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from goid_curriculum import ros  # noqa: E402

SAMPLES, OBS_DIM, ACT_DIM, GOAL_DIM = 100_000, 41, 8, 2
DOMAIN = 211


def collect_response():
    """A Collect response the size the ant's 100,000-sample update produces."""
    collect = ros.get_type("goid_interfaces/srv/Collect")
    rng = np.random.default_rng(0)
    response = collect.Response(ok=True)
    batch = response.batch
    batch.num_steps, batch.num_envs, batch.obs_dim, batch.act_dim, batch.goal_dim = (
        500,
        200,
        OBS_DIM,
        ACT_DIM,
        2,
    )
    batch.observations = rng.normal(size=SAMPLES * OBS_DIM).astype(np.float32)
    batch.actions = rng.normal(size=SAMPLES * ACT_DIM).astype(np.float32)
    batch.log_probs = rng.normal(size=SAMPLES).astype(np.float32)
    batch.rewards = np.zeros(SAMPLES, np.float32)
    batch.terminated = np.zeros(SAMPLES, np.uint8)
    batch.truncated = np.zeros(SAMPLES, np.uint8)
    batch.achieved_goals = rng.normal(size=SAMPLES * GOAL_DIM).astype(np.float32)
    return response


def raw_types(blob_size: int):
    """Raw cyclonedds structs: a small request, a reply with one fixed-size byte blob, a 64-byte message."""
    from cyclonedds.idl import make_idl_struct
    from cyclonedds.idl.types import array, uint8, uint32

    raw_request = make_idl_struct("RawRequest", "bench.RawRequest", {"seq": uint32})
    raw_reply = make_idl_struct(
        "RawReply", "bench.RawReply", {"seq": uint32, "blob": array[uint8, blob_size]}
    )
    raw_small = make_idl_struct("RawSmall", "bench.RawSmall", {"blob": array[uint8, 64]})
    return raw_request, raw_reply, raw_small


def raw_participant():
    from cyclonedds.domain import Domain, DomainParticipant

    domain = Domain(DOMAIN, ros.cyclone_config())
    return domain, DomainParticipant(DOMAIN)


def reliable_qos(keep_all: bool = False):
    profile = ros.QoSProfile(depth=10, history="keep_all" if keep_all else "keep_last")
    return profile.to_dds()


# -- servers (run in a child process) -----------------------------------------------------------


def serve_ours() -> None:
    ros.init([])
    node = ros.Node("bench_server")
    response_template = collect_response()

    def handle(_request, response):
        return response_template

    node.create_service(ros.get_type("goid_interfaces/srv/Collect"), "/bench/collect", handle)
    print("READY", flush=True)
    ros.spin(node)
    ros.shutdown()


def serve_raw(blob_size: int) -> None:
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    raw_request, raw_reply, _ = raw_types(blob_size)
    _domain, participant = raw_participant()
    reader = DataReader(participant, Topic(participant, "raw_request", raw_request), reliable_qos())
    writer = DataWriter(participant, Topic(participant, "raw_reply", raw_reply), reliable_qos())
    blob = bytes(blob_size)
    waitset = WaitSet(participant)
    waitset.attach(ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any))
    print("READY", flush=True)
    while True:
        waitset.wait(1_000_000_000)
        for sample in reader.take(N=10):
            if not hasattr(sample, "seq"):
                continue  # an invalid sample: the client left
            writer.write(raw_reply(seq=sample.seq, blob=blob))


# -- measurements -------------------------------------------------------------------------------


def start_server(mode: str, env: dict, blob_size: int) -> subprocess.Popen:
    process = subprocess.Popen(
        [sys.executable, __file__, "--serve", mode, "--blob", str(blob_size)],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert process.stdout.readline().strip() == "READY"
    return process


def bench_service_ours(calls: int) -> list[float]:
    collect = ros.get_type("goid_interfaces/srv/Collect")
    node = ros.Node("bench_client")
    client = node.create_client(collect, "/bench/collect")
    assert client.wait_for_service(timeout_sec=10.0)
    times = []
    for _ in range(calls + 1):
        start = time.perf_counter()
        response = client.call(collect.Request(num_samples=SAMPLES), timeout_sec=30.0)
        times.append(time.perf_counter() - start)
        assert response.batch.observations.size == SAMPLES * OBS_DIM
    node.destroy_node()
    return times[1:]  # the first call includes discovery of the reply path


def bench_service_raw(calls: int, blob_size: int) -> list[float]:
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    raw_request, raw_reply, _ = raw_types(blob_size)
    participant = ros.get_context().participant  # same Cyclone configuration as ours
    writer = DataWriter(participant, Topic(participant, "raw_request", raw_request), reliable_qos())
    reader = DataReader(participant, Topic(participant, "raw_reply", raw_reply), reliable_qos())
    deadline = time.monotonic() + 10
    while not (writer.get_matched_subscriptions() and reader.get_matched_publications()):
        assert time.monotonic() < deadline, "raw server not found"
        time.sleep(0.01)
    times = []
    for seq in range(calls + 1):
        start = time.perf_counter()
        writer.write(raw_request(seq=seq))
        reply = None
        while reply is None:
            for sample in reader.take(N=1):
                reply = sample if hasattr(sample, "seq") else None
            if reply is None:
                time.sleep(0.0005)
        times.append(time.perf_counter() - start)
        assert len(reply.blob) == blob_size
    return times[1:]


def bench_small_ours(count: int) -> float:
    string_type = ros.get_type("std_msgs/msg/String")
    node = ros.Node("bench_small")
    received = []
    done = threading.Event()

    def on_message(msg):
        received.append(msg)
        if len(received) == count:
            done.set()

    qos = ros.QoSProfile(depth=10, history="keep_all")
    node.create_subscription(string_type, "/bench/small", on_message, qos)
    publisher = node.create_publisher(string_type, "/bench/small", qos)
    assert publisher.wait_for_subscribers(1, 5.0)
    executor = ros.SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=lambda: executor.spin_until_future_complete(_event_future(done), 60.0))
    spinner.start()
    message = string_type(data="x" * 64)
    start = time.perf_counter()
    for _ in range(count):
        publisher.publish(message)
    done.wait(60.0)
    elapsed = time.perf_counter() - start
    executor.shutdown()
    spinner.join(5.0)
    node.destroy_node()
    assert len(received) == count, len(received)
    return count / elapsed


def _event_future(event: threading.Event) -> ros.Future:
    future = ros.Future()
    threading.Thread(target=lambda: (event.wait(60.0), future.set_result(True)), daemon=True).start()
    return future


def bench_small_raw(count: int) -> float:
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    _, _, raw_small = raw_types(64)
    participant = ros.get_context().participant  # same process, same participant as ours
    topic = Topic(participant, "raw_small", raw_small)
    reader = DataReader(participant, topic, reliable_qos(keep_all=True))
    writer = DataWriter(participant, topic, reliable_qos(keep_all=True))
    while not writer.get_matched_subscriptions():
        time.sleep(0.01)
    received = [0]

    def drain():
        waitset = WaitSet(participant)
        waitset.attach(ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any))
        while received[0] < count:
            waitset.wait(1_000_000_000)
            received[0] += len(reader.take(N=256))

    thread = threading.Thread(target=drain)
    thread.start()
    sample = raw_small(blob=b"x" * 64)
    start = time.perf_counter()
    for _ in range(count):
        writer.write(sample)
    thread.join(60.0)
    elapsed = time.perf_counter() - start
    assert received[0] == count
    return count / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=7, help="service round trips per variant")
    parser.add_argument("--small", type=int, default=20_000, help="small messages per variant")
    parser.add_argument("--serve", choices=["ours", "raw"], help=argparse.SUPPRESS)
    parser.add_argument("--blob", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve == "ours":
        serve_ours()
        return
    if args.serve == "raw":
        serve_raw(args.blob)
        return

    env = dict(os.environ, **ros.loopback_env(DOMAIN))
    os.environ.update(env)
    ros.init([])
    payload = len(ros.serialize(collect_response()))
    print(
        f"payload: Collect response {payload / 1e6:.1f} MB ({SAMPLES} samples x {OBS_DIM} obs); "
        f"raw: array[uint8, {payload}]"
    )

    small_ours = [bench_small_ours(args.small) for _ in range(3)]
    small_raw = [bench_small_raw(args.small) for _ in range(3)]
    ours_rate, raw_rate = statistics.median(small_ours), statistics.median(small_raw)
    print(
        f"small messages/s  ours {ours_rate:9.0f}  raw {raw_rate:9.0f}"
        f"  ratio ours/raw {ours_rate / raw_rate:.2f}"
    )

    server = start_server("ours", env, payload)
    try:
        ours = bench_service_ours(args.calls)
    finally:
        server.terminate()
        server.wait(10)
    server = start_server("raw", env, payload)
    try:
        raw = bench_service_raw(args.calls, payload)
    finally:
        server.kill()
        server.wait(10)
    ours_median, raw_median = statistics.median(ours), statistics.median(raw)
    print(
        f"20 MB service round trip median  ours {ours_median * 1e3:7.1f} ms"
        f" ({payload / ours_median / 1e6:.0f} MB/s)"
        f"  raw {raw_median * 1e3:7.1f} ms ({payload / raw_median / 1e6:.0f} MB/s)"
        f"  ratio ours/raw {ours_median / raw_median:.2f}"
    )
    print(f"  ours all: {[round(t * 1e3) for t in ours]} ms; raw all: {[round(t * 1e3) for t in raw]} ms")
    ros.shutdown()


if __name__ == "__main__":
    main()
