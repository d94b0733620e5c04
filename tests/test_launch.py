"""`goid launch --sim-nodes 2`: every node its own process; both sims feed the run; one killed costs nothing.

The in-process version of the fault (a hanging sim SIGKILLed, its share redistributed) is
tests/test_learner_node.py::test_sim_killed_mid_collect_does_not_lose_the_iteration; here it is the
real launched graph and a real sim process killed while the learner waits on its collect.

Reports cannot be told apart by content: both sims publish `/curriculum/reports` clouds with frame
`map` and the same fields (goal dims, success, iteration), and a bag does not record the publisher.
So the test counts them instead: one report per sim per collect, and their episodes add up to the
learner's, which one sim's share alone could not reach.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import threading
import time

import pytest
from e2e_helpers import (
    ProcessOutput,
    alive,
    children_of,
    finish,
    learner_stats,
    manifest_iteration,
    start_goid,
    topic_counts,
    wait_for,
)

from goid_curriculum import ros
from goid_curriculum.bag.reader import open_bag
from goid_curriculum.common.pointcloud import cloud_to_goals

LABELS = ["recorder", "curriculum", "sim_0", "sim_1", "learner"]
# Participants announce a 2 s lease (Cyclone's default is 10 s), so a SIGKILLed sim leaves the graph fast.
SHORT_LEASE_XML = ('<CycloneDDS><Domain Id="any"><Discovery><LeaseDuration>2 s</LeaseDuration></Discovery>'
                   "</Domain></CycloneDDS>")


def launch_args(run_dir, *extra: str) -> list[str]:
    return ["launch", "--sim-nodes", "2", "--iterations", "1", "--num-goid", "20", "--num-easy", "10",
            "--coverage-every", "1", "--coverage-rollouts", "1", "--out", str(run_dir), *extra]


def node_processes(launcher: subprocess.Popen) -> dict[str, int]:
    """label -> pid of the launcher's node processes, by the module and namespace in each command line."""
    found = {}
    for pid, cmdline in children_of(launcher.pid):
        for label, marker in (("recorder", "bag.recorder_node"), ("curriculum", "curriculum_node"),
                              ("learner", "learner_node.node"), ("sim_0", "__ns:=/sim_0"),
                              ("sim_1", "__ns:=/sim_1")):
            if marker in cmdline:
                found[label] = pid
    return found


def start_launch(env, *args) -> tuple[subprocess.Popen, ProcessOutput]:
    process = start_goid(env, *args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    return process, ProcessOutput(process)


def wait_for_nodes(process: subprocess.Popen) -> dict[str, int]:
    pids: dict[str, int] = {}

    def all_started() -> bool:
        pids.update(node_processes(process))
        return set(pids) == set(LABELS)

    wait_for(all_started, 30, "the five node processes", process)
    return pids


@pytest.mark.slow
def test_launch_two_sim_nodes_one_iteration(ros_env, tmp_path):
    run_dir = tmp_path / "run"
    process, output = start_launch(ros_env, *launch_args(run_dir, "--samples-per-update", "1000",
                                                          "--num-envs", "100", "--updates-per-iteration", "1"))
    try:
        pids = wait_for_nodes(process)
        assert process.wait(timeout=120) == 0, output.text()[-3000:]
    finally:
        finish(process)
    text = output.text()
    assert "Traceback" not in text
    # Five separate processes (none is the launcher), all gone once `goid launch` returns.
    assert len(set(pids.values())) == 5 and process.pid not in pids.values()
    assert alive(pids.values()) == []
    assert manifest_iteration(run_dir) == 1
    logs = run_dir / "logs"
    assert sorted(p.name for p in logs.iterdir()) == sorted(f"{label}.log" for label in LABELS)
    assert "serving /sim_0/collect" in (logs / "sim_0.log").read_text()
    assert "serving /sim_1/collect" in (logs / "sim_1.log").read_text()
    assert "finished: 1 iterations complete" in text  # the learner prints to the launcher's terminal

    bag_dir = run_dir / "bag"
    counts = topic_counts(bag_dir)
    for namespace in ("/sim_0", "/sim_1"):
        assert counts.get(f"{namespace}/agent_pose", 0) > 0 and counts.get(f"{namespace}/goal", 0) > 0
    assert "/sim/agent_pose" not in counts
    with open_bag(bag_dir) as bag:
        assert not bag.recovered
        loggers = {item.message.name for item in bag.messages(["/rosout"])}
        reports = [cloud_to_goals(item.message) for item in bag.messages(["/curriculum/reports"])]
    assert {"sim_0.sim_node", "sim_1.sim_node", "curriculum", "learner", "recorder"} <= loggers
    [stats] = learner_stats(bag_dir)
    assert stats["iteration"] == "1" and stats["sim_nodes"] == "2"
    # The one collect of iteration 1: one report from each sim, together every episode the learner saw.
    iteration_1 = [(goals, attrs) for goals, attrs in reports if set(attrs["iteration"].tolist()) == {1.0}]
    assert len(iteration_1) == 2
    assert sum(len(goals) for goals, _ in iteration_1) == int(stats["episodes"])
    assert int(stats["episodes"]) > 500  # more than one sim's share of 500 samples can hold


class KillOnPose:
    """SIGKILL a sim process on its first agent pose stamped after `armed_after_ns`: it is collecting then.

    A sim publishes its watched env's pose at every control step of a collect or an evaluation (only
    /sim_0 evaluates here), so a /sim_1 pose newer than the learner's "iteration 1" line is update 1's
    collect under way. The kill happens in the subscription callback, without a fork in between.
    """

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.armed_after_ns: int | None = None
        self.killed_stamp_ns: int | None = None

    def __call__(self, pose) -> None:
        stamp_ns = pose.header.stamp.sec * 1_000_000_000 + pose.header.stamp.nanosec
        if self.armed_after_ns is None or self.killed_stamp_ns is not None or stamp_ns <= self.armed_after_ns:
            return
        os.kill(self.pid, signal.SIGKILL)
        self.killed_stamp_ns = stamp_ns


def log_time_ns(output: ProcessOutput, text: str) -> int | None:
    """The rcutils timestamp of the first output line containing `text`, in ns."""
    for line in list(output.lines):
        match = re.match(r"\[\w+\] \[(\d+)\.(\d{9})\]", line)
        if text in line and match:
            return int(match[1]) * 1_000_000_000 + int(match[2])
    return None


@pytest.mark.slow
def test_launch_sim_killed_mid_collect_costs_no_iteration(ros_env, tmp_path):
    env = {**ros_env, "CYCLONEDDS_URI": ros_env["CYCLONEDDS_URI"] + "," + SHORT_LEASE_XML}
    run_dir = tmp_path / "run"
    # 40,000 samples from 100 envs per sim: each share is 200 control steps; no coverage evaluation
    # (every 5 iterations) leaves the bootstrap's labeling the only evaluation.
    process, output = start_launch(env, *launch_args(run_dir, "--samples-per-update", "40000", "--num-envs", "100",
                                                     "--updates-per-iteration", "2", "--coverage-every", "5"))
    ros.init([], install_signal_handlers=False)
    watcher = ros.Node("fault_injector")
    executor = ros.SingleThreadedExecutor()
    executor.add_node(watcher)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    try:
        pids = wait_for_nodes(process)
        killer = KillOnPose(pids["sim_1"])
        watcher.create_subscription(ros.get_type("geometry_msgs/msg/PoseStamped"), "/sim_1/agent_pose", killer,
                                    ros.qos.DEFAULT)
        spinner.start()
        # The learner logs iteration 1's goals, then asks both sims for their shares at once.
        wait_for(lambda: log_time_ns(output, "iteration 1: 30 goals") is not None, 90, "iteration 1's goals",
                 process)
        killer.armed_after_ns = log_time_ns(output, "iteration 1: 30 goals")
        wait_for(lambda: killer.killed_stamp_ns is not None, 30, "/sim_1 collecting in iteration 1", process)
        killed_at = time.monotonic()
        assert process.wait(timeout=120) == 0, output.text()[-3000:]
        finished_at = time.monotonic()
    finally:
        executor.shutdown(timeout_sec=5)
        watcher.destroy_node()
        finish(process)
    text = output.text()
    assert alive(pids.values()) == []
    # The learner was waiting on /sim_1's collect of update 1 when it died, and gave its share to /sim_0.
    assert "collect from /sim_1 failed (left the graph during collect); its 20000 samples go to the other " \
           "sim nodes" in text, text[-3000:]
    assert "Traceback" not in text
    assert manifest_iteration(run_dir) == 1
    assert finished_at - killed_at < 60
    # Both updates of iteration 1 got their full 40,000 samples, from /sim_0 alone.
    stats = learner_stats(run_dir / "bag")
    assert [(s["iteration"], s["update"]) for s in stats] == [("1", "1"), ("1", "2")]
    assert all(int(s["samples"]) >= 40000 and s["sim_nodes"] == "1" for s in stats), stats


def test_launch_names_a_learner_that_was_killed(ros_env, tmp_path):
    run_dir = tmp_path / "run"
    process, output = start_launch(ros_env, *launch_args(run_dir, "--samples-per-update", "1000", "--num-envs", "100",
                                                          "--iterations", "50"))
    try:
        pids = wait_for_nodes(process)
        time.sleep(3.0)
        os.kill(pids["learner"], signal.SIGKILL)
        status = process.wait(timeout=60)
    finally:
        finish(process)
    text = output.text()
    assert status == 128 + signal.SIGKILL, text[-2000:]
    assert f"goid launch: the learner was ended by SIGKILL; see {run_dir / 'logs' / 'learner'}.log" in text
