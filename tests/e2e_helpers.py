"""Helpers of the end-to-end tests (test_train, test_launch, test_cluster): run `goid`, read what it left.

Bags are read two ways: with the project's reader (`open_bag`) and with the independent `mcap`
reader plus `mcap_ros2`'s decoder, so a bug in our reader cannot hide a bug in our writer.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from goid_curriculum.bag.reader import open_bag
from goid_curriculum.common.policy import actor_metadata

# Every topic of docs/design.md §3 and its type, as `ros2 bag info` names them (point mass, one sim at /sim).
GRAPH_TOPICS = {
    "/sim/agent_pose": "geometry_msgs/msg/PoseStamped",
    "/sim/goal": "geometry_msgs/msg/PointStamped",
    "/sim/scene": "visualization_msgs/msg/MarkerArray",
    "/sim/stats": "diagnostic_msgs/msg/DiagnosticArray",
    "/curriculum/reports": "sensor_msgs/msg/PointCloud2",
    "/curriculum/goals": "sensor_msgs/msg/PointCloud2",
    "/curriculum/labels": "sensor_msgs/msg/PointCloud2",
    "/curriculum/goid_buffer": "sensor_msgs/msg/PointCloud2",
    "/curriculum/easy_buffer": "sensor_msgs/msg/PointCloud2",
    "/curriculum/markers": "visualization_msgs/msg/MarkerArray",
    "/curriculum/coverage_map": "sensor_msgs/msg/PointCloud2",
    "/curriculum/stats": "diagnostic_msgs/msg/DiagnosticArray",
    "/learner/policy": "std_msgs/msg/UInt8MultiArray",
    "/learner/stats": "diagnostic_msgs/msg/DiagnosticArray",
    "/rosout": "rcl_interfaces/msg/Log",
}

# A tiny budget: point mass, 1000 samples per update from 200 envs (5 steps each), 30 goals,
# coverage with one rollout per grid goal after every iteration. About 10 s a run on 2 busy cores.
TINY_BUDGET = ("--samples-per-update", "1000", "--num-envs", "200", "--num-goid", "20", "--num-easy", "10",
               "--coverage-every", "1", "--coverage-rollouts", "1")


def load_script(relative_path: str, name: str):
    """A file of the repository that is no package module (bench/*.py, launch/*.py), imported as `name`.

    It is registered in sys.modules, where dataclasses look up their module's names.
    """
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[1] / relative_path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def goid_argv(*args: str) -> list[str]:
    """argv of the `goid` console script of this interpreter's environment (as a user runs it)."""
    script = Path(sys.executable).parent / "goid"
    if script.is_file():
        return [str(script), *args]
    return [sys.executable, "-m", "goid_curriculum.cli.main", *args]


def run_goid(env: dict[str, str], *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run `goid ARGS` to the end with `env`; stdout and stderr as text."""
    return subprocess.run(goid_argv(*args), env=env, capture_output=True, text=True, timeout=timeout)


def start_goid(env: dict[str, str], *args: str, **popen) -> subprocess.Popen:
    """Start `goid ARGS` in its own process group (so its children can be found and ended)."""
    return subprocess.Popen(goid_argv(*args), env=env, text=True, start_new_session=True, **popen)


def finish(process: subprocess.Popen, timeout: float = 30.0) -> None:
    """SIGINT a process we started if it still runs, then SIGKILL its group if it does not stop."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def terminate(process: subprocess.Popen, timeout: float = 20.0) -> int | None:
    """SIGTERM a node process; SIGKILL it if it has not ended within `timeout`, so no test leaves it on the graph.

    Returns its exit status, or None when it had to be killed (a test that needs a clean stop asserts it).
    """
    if process.poll() is None:
        process.terminate()
    try:
        process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.communicate()
        return None
    return process.returncode


def manifest_iteration(run_dir: Path) -> int:
    """The iteration of the run's checkpoint manifest (0 when there is none or it is being written)."""
    try:
        return int(json.loads((run_dir / "checkpoint" / "manifest.json").read_text())["iteration"])
    except (OSError, ValueError, KeyError):
        return 0


def wait_for(predicate, timeout: float, what: str, process: subprocess.Popen | None = None) -> None:
    """Poll `predicate` every 20 ms; fail naming `what` on timeout or if `process` exits first."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if process is not None and process.poll() is not None:
            raise AssertionError(f"exited with {process.returncode} before {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.02)


def mcap_files(bag_dir: Path) -> list[Path]:
    """The .mcap files of a bag directory."""
    files = sorted(Path(bag_dir).glob("*.mcap"))
    assert files, f"no .mcap file in {bag_dir}"
    return files


def mcap_topics(bag_dir: Path) -> dict[str, tuple[str, int]]:
    """topic -> (schema name, message count), read with the independent `mcap` reader's summary."""
    from mcap.reader import make_reader

    topics: dict[str, tuple[str, int]] = {}
    for file in mcap_files(bag_dir):
        with open(file, "rb") as stream:
            summary = make_reader(stream).get_summary()
        assert summary is not None and summary.statistics is not None, f"{file} has no summary"
        for channel_id, channel in summary.channels.items():
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            count = summary.statistics.channel_message_counts.get(channel_id, 0)
            _, previous = topics.get(channel.topic, (schema.name, 0))
            topics[channel.topic] = (schema.name, previous + count)
    return topics


def mcap_decoded(bag_dir: Path, topics: Sequence[str]) -> list[tuple[str, object]]:
    """(topic, message) of `topics`, decoded by `mcap_ros2` from the schemas stored in the file."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    decoded = []
    for file in mcap_files(bag_dir):
        with open(file, "rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for _schema, channel, _message, message in reader.iter_decoded_messages(topics=list(topics)):
                decoded.append((channel.topic, message))
    return decoded


def diagnostic_values(message) -> dict[str, str]:
    """key -> value of the first status of a diagnostic_msgs/DiagnosticArray."""
    return {item.key: item.value for item in message.status[0].values}


def learner_stats(bag_dir: Path) -> list[dict[str, str]]:
    """The /learner/stats values of one bag, in order (our reader)."""
    with open_bag(bag_dir) as bag:
        return [diagnostic_values(item.message) for item in bag.messages(["/learner/stats"])]


def policy_versions(bag_dir: Path) -> list[int]:
    """The versions of the /learner/policy messages of one bag, in order (from the safetensors metadata)."""
    with open_bag(bag_dir) as bag:
        return [int(actor_metadata(np.asarray(item.message.data, dtype=np.uint8).tobytes())["version"])
                for item in bag.messages(["/learner/policy"])]


def topic_counts(bag_dir: Path) -> dict[str, int]:
    """topic -> number of messages actually read back by our reader (not the summary's count)."""
    with open_bag(bag_dir) as bag:
        return dict(collections.Counter(item.topic for item in bag.messages(decode=False)))


def assert_real_png(path: Path, min_size: int = 200) -> None:
    """A PNG a person can look at: decodes, is at least min_size pixels each way, is not one flat colour."""
    from matplotlib import image

    assert path.is_file() and path.stat().st_size > 1000, f"{path} is missing or tiny"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    pixels = image.imread(str(path))
    assert pixels.ndim == 3 and pixels.shape[2] in (3, 4), f"{path}: shape {pixels.shape}"
    height, width = pixels.shape[:2]
    assert height >= min_size and width >= min_size, f"{path}: {width}x{height} pixels"
    rgb = pixels[..., :3].reshape(-1, 3)
    # A blank figure is one colour; a drawn one has ink and several colours.
    assert rgb.std() > 0.05, f"{path} is blank"
    assert len(np.unique(np.round(rgb * 255).astype(np.uint8), axis=0)) >= 8, f"{path} has almost no colours"
    assert (rgb.mean(axis=1) < 0.5).mean() > 0.005, f"{path} has no dark ink"


def children_of(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of the direct children of `pid`, from /proc."""
    children = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
        except OSError:
            continue
        # Field 4 of /proc/PID/stat (after the parenthesised name) is the parent pid.
        parent = int(stat.rsplit(")", 1)[1].split()[1])
        if parent == pid and cmdline:
            children.append((int(entry.name), cmdline))
    return children


def alive(pids: Iterable[int]) -> list[int]:
    """The pids that still exist (zombies count as gone)."""
    living = []
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            living.append(pid)
    return living


class ProcessOutput:
    """Lines of a process's merged stdout/stderr, read in a thread."""

    def __init__(self, process: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self.thread = threading.Thread(target=self._read, args=(process,), daemon=True)
        self.thread.start()

    def _read(self, process: subprocess.Popen) -> None:
        for line in process.stdout:
            self.lines.append(line)

    def has(self, text: str) -> bool:
        return any(text in line for line in list(self.lines))

    def text(self) -> str:
        self.thread.join(timeout=5)
        return "".join(self.lines)
