"""SIGINT to the node processes as a terminal's Ctrl-C delivers it: every node stops within 2 s, in the
order that keeps the last checkpoint.

A Ctrl-C reaches every process of the group at once, and `goid launch` (or `ros2 launch`) then sends
its own SIGINT too. So each node copes on its own: a sim aborts a collect under way, the curriculum
keeps answering the learner's checkpoint request while the learner is still there, the learner
finishes the checkpoint of its last complete iteration, and a repeated SIGINT is the same request.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from e2e_helpers import (
    TINY_BUDGET,
    ProcessOutput,
    alive,
    children_of,
    load_script,
    manifest_iteration,
    start_goid,
    wait_for,
)

from goid_curriculum import ros
from goid_curriculum.common.pointcloud import goals_to_cloud
from goid_curriculum.common.policy import GaussianActor, actor_to_bytes

STOP_LIMIT_S = 2.0  # every node stops within this long after SIGINT
SLACK_S = 0.5  # a loaded 2-core machine: the signal's delivery and the exit's bookkeeping


class NodeProcess:
    """A node module run as its own process, its merged output read line by line in a thread."""

    def __init__(self, env: dict[str, str], module: str, *args: str) -> None:
        self.process = subprocess.Popen([sys.executable, "-m", module, *args], env=env, text=True,
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self.lines: list[str] = []
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.append(line)

    def wait_for_line(self, text: str, timeout: float = 60.0) -> None:
        wait_for(lambda: any(text in line for line in list(self.lines)), timeout, repr(text), self.process)

    def text(self) -> str:
        self.thread.join(timeout=5)
        return "".join(self.lines)

    def interrupt_like_a_terminal(self) -> float:
        """SIGINT as a Ctrl-C does, then the launcher's own SIGINT a moment later; returns when the first went."""
        sent = time.monotonic()
        self.process.send_signal(signal.SIGINT)
        time.sleep(0.05)
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        return sent

    def seconds_to_exit(self, since: float, timeout: float = 10.0) -> float:
        self.process.wait(timeout=timeout)
        return time.monotonic() - since

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


def test_sim_aborts_its_collect_on_sigint(ros_env):
    """A collect that would run for many seconds ends at the SIGINT: ok=false, the node gone within 2 s."""
    collect_type = ros.get_type("goid_interfaces/srv/Collect")
    sim = NodeProcess(ros_env, "sim_node.node", "--num-envs", "8", "--horizon", "20", "--nthread", "1",
                      "--shards", "2", "--ros-args", "-r", "__ns:=/sim_0", "-p", "pose_rate:=20.0")
    node = ros.Node("collect_caller")
    poses = []
    node.create_subscription(ros.get_type("geometry_msgs/msg/PoseStamped"), "/sim_0/agent_pose", poses.append,
                             ros.qos.DEFAULT)
    executor = ros.SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        client = node.create_client(collect_type, "/sim_0/collect")
        assert client.wait_for_service(timeout_sec=60.0), sim.text()
        torch.manual_seed(0)
        request = collect_type.Request(policy=np.frombuffer(actor_to_bytes(GaussianActor(6, 2)), np.uint8),
                                       goals=goals_to_cloud(np.array([[3.25, 3.25]], np.float32)),
                                       num_samples=800_000, seed=1, iteration=1)  # 100,000 steps: many seconds
        future = client.call_async(request)
        wait_for(lambda: len(poses) >= 3, 30, "the sim collecting (its poses)", sim.process)
        assert not future.done()
        sent = sim.interrupt_like_a_terminal()
        assert future.wait(STOP_LIMIT_S), "no reply to the aborted collect"
        response = future.result(timeout=0)
        assert not response.ok and "shutting down" in response.error, response.error
        assert sim.seconds_to_exit(sent) < STOP_LIMIT_S + SLACK_S
    finally:
        executor.shutdown()
        node.destroy_node()
        sim.kill()
    assert sim.process.returncode == 0
    assert "Traceback" not in sim.text()


# A node program whose teardown hangs (its destroy_node never returns), with a 1 s teardown limit.
HANGING_TEARDOWN_NODE = """
import argparse
import sys
import time

from goid_curriculum import ros
from goid_curriculum.ros import shell

shell.TEARDOWN_LIMIT_S = 1.0


class HangingNode(ros.Node):
    def __init__(self, overrides):
        super().__init__("hanging_node", parameter_overrides=overrides)
        print("spinning", flush=True)

    def destroy_node(self):
        wait_forever_in_teardown()


def wait_forever_in_teardown():
    while True:
        time.sleep(1.0)


shell.run_node_main("hanging_node", argparse.ArgumentParser(), HangingNode, argv=[], exit_process=True)
"""


def test_a_node_whose_teardown_hangs_still_ends_with_its_status_and_shows_where_it_hung(ros_env):
    """SIGINT, a teardown that never returns: exit 0 after the limit, one warning line and the hung frame in the log."""
    process = subprocess.Popen([sys.executable, "-c", HANGING_TEARDOWN_NODE], env=ros_env, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert process.stdout.readline().strip() == "spinning"
        sent = time.monotonic()
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=15)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, output
    assert 1.0 <= time.monotonic() - sent < 1.0 + STOP_LIMIT_S + SLACK_S, output
    warning = [line for line in output.splitlines() if "teardown did not finish" in line]
    assert warning == ["hanging_node: warning: teardown did not finish in 1 s; exiting with status 0 "
                       "(every thread's stack follows)"], output
    assert "wait_forever_in_teardown" in output  # the stack names the frame it hung in


def checkpoint_client(name: str):
    node = ros.Node(name)
    client = node.create_client(ros.get_type("goid_interfaces/srv/Checkpoint"), "/curriculum/checkpoint")
    return node, client


def test_curriculum_answers_a_checkpoint_request_after_sigint_while_the_learner_is_there(ros_env, tmp_path):
    """SIGINT reached the curriculum and the learner together: the learner's checkpoint request that
    arrives after it is still answered; the curriculum exits as soon as the learner's client is gone."""
    checkpoint_type = ros.get_type("goid_interfaces/srv/Checkpoint")
    curriculum = NodeProcess(ros_env, "goid_curriculum.curriculum_node", "--ros-args", "-p",
                             f"checkpoint_dir:={tmp_path}")
    node, client = checkpoint_client("learner_stand_in")
    try:
        assert client.wait_for_service(timeout_sec=60.0), curriculum.text()
        curriculum.wait_for_line("coverage grid")
        sent = curriculum.interrupt_like_a_terminal()
        time.sleep(0.3)  # the learner writes its own files first
        response = client.call(checkpoint_type.Request(path=str(tmp_path), restore=False, iteration=1),
                               timeout_sec=STOP_LIMIT_S)
        assert response.ok, response.error
        assert (tmp_path / "curriculum.safetensors").is_file()
        assert curriculum.process.poll() is None  # it waits for the learner to leave
        node.destroy_node()  # the learner exits
        left = time.monotonic()
        assert curriculum.seconds_to_exit(sent) < STOP_LIMIT_S + SLACK_S
        assert time.monotonic() - left < 0.5 + SLACK_S
    finally:
        curriculum.kill()
    assert curriculum.process.returncode == 0
    assert "Traceback" not in curriculum.text()


def test_curriculum_grace_is_bounded(ros_env, tmp_path):
    """A checkpoint client that never leaves (a learner that hangs) keeps the curriculum 1.5 s at most."""
    from goid_curriculum.curriculum_node import SHUTDOWN_GRACE_S

    curriculum = NodeProcess(ros_env, "goid_curriculum.curriculum_node", "--ros-args", "-p",
                             f"checkpoint_dir:={tmp_path}")
    node, client = checkpoint_client("hanging_learner")
    try:
        assert client.wait_for_service(timeout_sec=60.0), curriculum.text()
        curriculum.wait_for_line("coverage grid")
        sent = curriculum.interrupt_like_a_terminal()
        seconds = curriculum.seconds_to_exit(sent)
        assert SHUTDOWN_GRACE_S - 0.1 < seconds < STOP_LIMIT_S + SLACK_S
    finally:
        node.destroy_node()
        curriculum.kill()
    assert curriculum.process.returncode == 0


LAUNCH_LABELS = {"recorder": "bag.recorder_node", "curriculum": "curriculum_node", "learner": "learner_node.node",
                 "sim": "sim_node.node"}


def launch_processes(launcher: subprocess.Popen) -> dict[str, int]:
    found = {}
    for pid, cmdline in children_of(launcher.pid):
        for label, marker in LAUNCH_LABELS.items():
            if marker in cmdline:
                found[label] = pid
    return found


def checkpoint_tmp_dirs(checkpoint: Path) -> list[str]:
    try:
        return [entry.name for entry in os.scandir(checkpoint) if entry.name.endswith(".tmp")]
    except OSError:
        return []


@pytest.mark.slow
def test_ctrl_c_on_goid_launch_keeps_the_last_checkpoint(ros_env, tmp_path):
    """SIGINT to the whole process group of `goid launch` (a terminal's Ctrl-C), preferably while the
    learner writes a checkpoint: every node exits within 2 s, the newest completed iteration's
    checkpoint is complete and resumable, no .tmp is left, and the bag is closed."""
    from safetensors.numpy import load_file

    from learner_node.checkpoint import latest_checkpoint, load_checkpoint
    from learner_node.node import LearnerParameters
    from learner_node.trpo import make_critic_optimizer

    run_dir = tmp_path / "run"
    checkpoint = run_dir / "checkpoint"
    launcher = start_goid(ros_env, "launch", "--iterations", "50", *TINY_BUDGET, "--out", str(run_dir),
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        output = ProcessOutput(launcher)
        wait_for(lambda: set(launch_processes(launcher)) == set(LAUNCH_LABELS), 60, "the node processes", launcher)
        pids = launch_processes(launcher)
        wait_for(lambda: manifest_iteration(run_dir) >= 1, 120, "the first checkpoint", launcher)
        # Aim at the moment that lost the checkpoint before: the learner writing it, the curriculum
        # asked to save its part (the .tmp directory exists then). Interrupt anyway if it is missed.
        deadline = time.monotonic() + 30
        while not checkpoint_tmp_dirs(checkpoint) and time.monotonic() < deadline:
            time.sleep(0.001)
        sent = time.monotonic()
        os.killpg(launcher.pid, signal.SIGINT)
        exited: dict[str, float] = {}
        while len(exited) < len(pids) and time.monotonic() - sent < 20:
            for label, pid in pids.items():
                if label not in exited and not alive([pid]):
                    exited[label] = time.monotonic() - sent
            time.sleep(0.005)
        launcher.wait(timeout=60)
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
    text = output.text()
    assert set(exited) == set(pids), (exited, text[-3000:])
    assert max(exited.values()) < STOP_LIMIT_S + SLACK_S, exited
    assert "Traceback" not in text

    logs = {path.stem: path.read_text() for path in (run_dir / "logs").iterdir()}
    for label, log in logs.items():
        assert "Traceback" not in log, (label, log[-2000:])
    learner_log = logs["learner"]
    assert "not written" not in learner_log, learner_log[-2000:]
    # The newest iteration the learner completed is the one the manifest holds, complete.
    checkpointed = [int(line.split("checkpoint: iteration ")[1].split()[0])
                    for line in learner_log.splitlines() if "checkpoint: iteration " in line]
    assert checkpointed and manifest_iteration(run_dir) == max(checkpointed)
    assert checkpoint_tmp_dirs(checkpoint) == []
    assert not list(checkpoint.glob("*.tmp"))
    directory = latest_checkpoint(checkpoint)
    state = load_checkpoint(directory, lambda critic: make_critic_optimizer(
        critic, LearnerParameters().trpo_config()))
    assert state.iteration == max(checkpointed)
    assert load_file(str(directory / "curriculum.safetensors"))
    assert (run_dir / "bag" / "metadata.yaml").is_file()


def load_ros2_launch_file():
    """launch/goid_launch.py as a module (it imports `launch` only when the description is generated)."""
    return load_script("launch/goid_launch.py", "goid_launch_file")


def test_ros2_launch_file_stops_nodes_in_checkpoint_order():
    """The exit chain of launch/goid_launch.py: learner, then curriculum and sim, then recorder."""
    launch_file = load_ros2_launch_file()
    names = ["recorder", "curriculum", "sim_node", "learner"]
    to_signal = launch_file.to_signal
    # The learner exits (done, or after Ctrl-C): the curriculum and the sim get SIGINT, once.
    assert to_signal(names, {"learner"}, set()) == ["curriculum", "sim_node"]
    assert to_signal(names, {"learner", "curriculum"}, {"curriculum", "sim_node"}) == []
    # Both gone: the recorder; all gone: nothing left.
    assert to_signal(names, {"learner", "curriculum", "sim_node"}, {"curriculum", "sim_node"}) == ["recorder"]
    assert to_signal(names, set(names), set(names)) == []
    # A node that dies first (a crash) starts the chain at the learner, as `goid launch` does.
    assert to_signal(names, {"curriculum"}, set()) == ["learner"]
    assert to_signal(names, {"recorder"}, set()) == ["learner"]
    # Every node has a SIGTERM escalation well past the 2 s it needs to stop.
    assert all(float(launch_file.SIGTERM_TIMEOUT_S.get(name, launch_file.DEFAULT_SIGTERM_TIMEOUT_S)) >= 5
               for name in names)


def test_goid_launch_stops_in_the_same_order():
    from goid_curriculum.runs.launch import shutdown_order

    labels = ["recorder", "curriculum", "sim_0", "sim_1", "learner"]
    assert shutdown_order(labels) == [["learner"], ["curriculum", "sim_0", "sim_1"], ["recorder"]]
    assert shutdown_order(["recorder", "curriculum", "sim", "learner"]) == [["learner"], ["curriculum", "sim"],
                                                                            ["recorder"]]


def test_ros2_launch_description_registers_the_exit_chain():
    """Only where ROS 2's `launch` and `launch_ros` are installed (a local `launch/` folder is not them)."""
    try:
        import launch.actions  # noqa: F401
        import launch_ros.actions  # noqa: F401
    except ImportError:
        pytest.skip("ROS 2 launch / launch_ros not installed here; the ordering itself is tested above")
    description = load_ros2_launch_file().generate_launch_description()
    assert description.entities
