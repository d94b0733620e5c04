"""Recording throughput: publisher process -> DDS -> Recorder -> MCAP on disk, against writing
the same serialized messages straight with the `mcap` writer (and with our BagWriter) in the same run.

    .venv/bin/python bench/record_throughput.py [--count 20000] [--payload 64] [--repeats 3]

Prints msgs/s per stage (median of the repeats) and the ratios. DDS stays on loopback in its own
domain. The publisher uses reliable KEEP_ALL so nothing is dropped and every message is counted.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from goid_curriculum import ros
from goid_curriculum.bag.reader import open_bag
from goid_curriculum.bag.recorder import Recorder
from goid_curriculum.bag.writer import BagWriter
from goid_curriculum.ros import definitions

TOPIC = "/bench"
MSGTYPE = "std_msgs/msg/String"

PUBLISHER = r"""
import sys
from goid_curriculum import ros
count, payload = int(sys.argv[1]), int(sys.argv[2])
ros.init([])
node = ros.Node("bench_publisher")
String = ros.get_type("std_msgs/msg/String")
pub = node.create_publisher(String, "/bench", ros.QoSProfile(depth=1, history="keep_all"))
assert pub.wait_for_subscribers(1, timeout_sec=20)
messages = [ros.serialize(String(data=f"{i:08d}".ljust(payload, "x"))) for i in range(count)]
print("ready", flush=True)
sys.stdin.readline()
for data in messages:
    pub.publish_raw(data)
pub._writer.wait_for_acks(60_000_000_000)
print("done", flush=True)
sys.stdin.readline()
"""


def serialized_messages(count: int, payload: int) -> list[bytes]:
    """The same messages the publisher sends, serialized."""
    store = definitions.shared_typestore()
    string = store.types[MSGTYPE]
    return [store.serialize_cdr(string(data=f"{i:08d}".ljust(payload, "x")), MSGTYPE) for i in range(count)]


def mcap_direct(messages: list[bytes], out: Path) -> float:
    """msgs/s writing with the mcap library's writer alone (zstd chunks of 1 MiB)."""
    start = time.perf_counter()
    with open(out, "wb") as f:
        writer = McapWriter(f, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="bench")
        schema = writer.register_schema(MSGTYPE, "ros2msg", definitions.msgdef(MSGTYPE).encode())
        channel = writer.register_channel(TOPIC, "cdr", schema)
        for i, data in enumerate(messages):
            now = time.time_ns()
            writer.add_message(channel, log_time=now, data=data, publish_time=now, sequence=i)
        writer.finish()
    return len(messages) / (time.perf_counter() - start)


def bagwriter_direct(messages: list[bytes], out: Path) -> float:
    """msgs/s writing through BagWriter (locking, counts, timed flushes, metadata.yaml)."""
    start = time.perf_counter()
    with BagWriter(out) as bag:
        bag.add_topic(TOPIC, MSGTYPE)
        for data in messages:
            now = time.time_ns()
            bag.write(TOPIC, data, now, now)
    return len(messages) / (time.perf_counter() - start)


def end_to_end(count: int, payload: int, out: Path, env: dict[str, str]) -> tuple[float, float]:
    """(recorded msgs/s, publisher-side msgs/s) from "go" until the recorder holds every message."""
    node = ros.Node("bench_recorder")
    recorder = Recorder(node, out, include=[f"^{TOPIC}$"], discovery_period_s=0.05)
    recorder.start()
    executor = ros.SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    publisher = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER, str(count), str(payload)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        assert publisher.stdout.readline().strip() == "ready", "publisher did not match the recorder"
        start = time.perf_counter()
        publisher.stdin.write("go\n")
        publisher.stdin.flush()
        assert publisher.stdout.readline().strip() == "done"
        published_s = time.perf_counter() - start
        deadline = time.monotonic() + 30
        while recorder.message_count < count and time.monotonic() < deadline:
            time.sleep(0.002)
        recorded_s = time.perf_counter() - start
        publisher.stdin.write("\n")
        publisher.stdin.flush()
        publisher.wait(timeout=20)
    finally:
        if publisher.poll() is None:
            publisher.kill()
        executor.shutdown()
        recorder.stop()
        node.destroy_node()
    got = open_bag(out).topics[TOPIC].count
    assert got == count, f"recorded {got} of {count} messages"
    return count / recorded_s, count / published_s


def main() -> None:
    """Run the three measurements `--repeats` times and print medians and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=20000)
    parser.add_argument("--payload", type=int, default=64, help="bytes of string data per message")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    env = dict(os.environ, **ros.loopback_env(200 + os.getpid() % 30))
    os.environ.update(env)
    ros.init([])
    messages = serialized_messages(args.count, args.payload)
    results: dict[str, list[float]] = {"mcap writer": [], "BagWriter": [], "end to end": [], "publisher": []}
    with tempfile.TemporaryDirectory() as tmp:
        # warm-up (imports, zstd context, page cache), not counted
        mcap_direct(messages[:2000], Path(tmp) / "warm.mcap")
        bagwriter_direct(messages[:2000], Path(tmp) / "warm")
        for repeat in range(args.repeats):
            results["mcap writer"].append(mcap_direct(messages, Path(tmp) / f"direct_{repeat}.mcap"))
            results["BagWriter"].append(bagwriter_direct(messages, Path(tmp) / f"bag_{repeat}"))
            recorded, published = end_to_end(args.count, args.payload, Path(tmp) / f"rec_{repeat}", env)
            results["end to end"].append(recorded)
            results["publisher"].append(published)
    ros.shutdown()
    print(
        f"{args.count} std_msgs/String messages of {len(messages[0])} bytes, {args.repeats} repeats, "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}"
    )
    medians = {name: statistics.median(values) for name, values in results.items()}
    for name, values in results.items():
        runs = ", ".join(f"{v:,.0f}" for v in values)
        print(f"  {name:<12} median {medians[name]:>10,.0f} msgs/s   runs: {runs}")
    print(f"  end to end / mcap writer = {medians['end to end'] / medians['mcap writer']:.3f}")
    print(f"  BagWriter  / mcap writer = {medians['BagWriter'] / medians['mcap writer']:.3f}")


if __name__ == "__main__":
    main()
