"""Across hosts: curriculum, learner and recorder in one network namespace, a sim node in another.

The test makes two network namespaces joined by a veth pair, with 10.211.N.1/24 and 10.211.N.2/24
inside them only (nothing is added to the host's own interfaces). Each side's Cyclone DDS is pinned to
its veth with multicast off, and finds the other side only through `ROS_STATIC_PEERS` (the other
namespace's address): there is no other route between them, so one completed iteration proves that
discovery by static peers, services (collect, evaluate) and topics all crossed the link.
Skipped only when namespaces cannot be made here (not root, no `ip`, or the kernel says EPERM).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from e2e_helpers import alive, learner_stats, manifest_iteration, topic_counts

from goid_curriculum.bag.reader import open_bag
from goid_curriculum.ros.config import cyclone_config

SIDE_A, SIDE_B = "a", "b"


def pinned_cyclone_xml(interface: str) -> str:
    """The user's CYCLONEDDS_URI on a host: only this interface, no multicast (peers come from ROS)."""
    return ('<CycloneDDS><Domain Id="any"><General><Interfaces>'
            f'<NetworkInterface name="{interface}"/></Interfaces>'
            "<AllowMulticast>false</AllowMulticast></General>"
            "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
            "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex></Discovery></Domain></CycloneDDS>")


def ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)


class VethPair:
    """Two network namespaces joined by a veth pair; `delete()` removes both (and with them the pair)."""

    def __init__(self) -> None:
        tag = f"{os.getpid() % 100000}"
        self.namespaces = {SIDE_A: f"goid{tag}a", SIDE_B: f"goid{tag}b"}
        self.interfaces = {SIDE_A: f"vgoid{tag}a", SIDE_B: f"vgoid{tag}b"}
        subnet = 10 + os.getpid() % 240
        self.addresses = {SIDE_A: f"10.211.{subnet}.1", SIDE_B: f"10.211.{subnet}.2"}
        self.created: list[str] = []

    def create(self) -> None:
        for side in (SIDE_A, SIDE_B):
            result = ip("netns", "add", self.namespaces[side])
            if result.returncode != 0:
                pytest.skip(f"cannot create network namespaces here: ip netns add: {result.stderr.strip()}")
            self.created.append(self.namespaces[side])
        a, b = self.namespaces[SIDE_A], self.namespaces[SIDE_B]
        commands = [
            ("link", "add", self.interfaces[SIDE_A], "netns", a, "type", "veth",
             "peer", "name", self.interfaces[SIDE_B], "netns", b),
        ]
        for side in (SIDE_A, SIDE_B):
            ns, interface = self.namespaces[side], self.interfaces[side]
            commands += [("-n", ns, "addr", "add", f"{self.addresses[side]}/24", "dev", interface),
                         ("-n", ns, "link", "set", interface, "up"),
                         ("-n", ns, "link", "set", "lo", "up")]
        for command in commands:
            result = ip(*command)
            if result.returncode != 0 and "Operation not permitted" in result.stderr:
                pytest.skip(f"cannot create a veth pair here: ip {' '.join(command)}: {result.stderr.strip()}")
            assert result.returncode == 0, f"ip {' '.join(command)}: {result.stderr}"

    def delete(self) -> None:
        for namespace in self.created:
            ip("netns", "delete", namespace)
        self.created.clear()

    def env(self, side: str, base: dict[str, str]) -> dict[str, str]:
        """DDS environment of one side: its domain, the other side as static peer, pinned to its veth."""
        other = SIDE_B if side == SIDE_A else SIDE_A
        env = {key: value for key, value in base.items() if not key.startswith(("ROS_", "CYCLONEDDS"))}
        env.update({"ROS_DOMAIN_ID": base["ROS_DOMAIN_ID"], "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
                    "ROS_STATIC_PEERS": self.addresses[other],
                    "CYCLONEDDS_URI": pinned_cyclone_xml(self.interfaces[side])})
        return env

    def run_in(self, side: str, argv: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
        with open(log, "wb") as output:
            return subprocess.Popen(["ip", "netns", "exec", self.namespaces[side], *argv], env=env,
                                    stdout=output, stderr=subprocess.STDOUT)


@pytest.fixture
def veth_pair():
    if os.geteuid() != 0:
        pytest.skip("cannot create network namespaces: the test needs root (CAP_SYS_ADMIN for ip netns add)")
    if shutil.which("ip") is None:
        pytest.skip("cannot create network namespaces: no `ip` command (iproute2) on this machine")
    pair = VethPair()
    try:
        pair.create()
        yield pair
    finally:
        pair.delete()


def node_argv(script: str, params_file: Path, *extra: str) -> list[str]:
    """A node's console script (as `ros2 run` would start it) with the run's params file."""
    return [str(Path(sys.executable).parent / script), "--ros-args", "--params-file", str(params_file), *extra]


def stop(processes: list[subprocess.Popen]) -> None:
    for process in processes:
        if process.poll() is None:
            process.terminate()
    for process in processes:
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def test_one_iteration_across_two_network_namespaces(veth_pair, ros_env, tmp_path):
    env_a, env_b = veth_pair.env(SIDE_A, ros_env), veth_pair.env(SIDE_B, ros_env)
    # What the runtime makes of side A's environment: its veth only, the other side as unicast peer.
    config = cyclone_config(env_a)
    assert f'<Peer address="{veth_pair.addresses[SIDE_B]}"/>' in config
    assert f'<NetworkInterface name="{veth_pair.interfaces[SIDE_A]}"/>' in config
    assert "127.0.0.1" not in config and "localhost" not in config

    checkpoints, bag_dir = tmp_path / "checkpoint", tmp_path / "bag"
    params = {
        "/curriculum": {"ros__parameters": {"coverage_every": 1, "coverage_rollouts": 1, "rollouts_per_goal": 1,
                                            "coverage_spacing": 1.0, "bootstrap_goals": 50,
                                            "checkpoint_dir": str(checkpoints)}},
        "/learner": {"ros__parameters": {"iterations": 1, "updates_per_iteration": 1, "samples_per_update": 500,
                                         "num_goid": 10, "num_easy": 5, "checkpoint_dir": str(checkpoints),
                                         "discovery_timeout": 30.0, "collect_timeout": 60.0,
                                         "service_timeout": 60.0}},
        "/recorder": {"ros__parameters": {"output": str(bag_dir)}},
        "/sim/sim_node": {"ros__parameters": {"num_envs": 50, "nthread": 1}},
    }
    params_file = tmp_path / "params.yaml"
    params_file.write_text(yaml.safe_dump(params))

    logs = {name: tmp_path / f"{name}.log" for name in ("sim", "recorder", "curriculum", "learner")}
    processes = []
    try:
        processes.append(veth_pair.run_in(SIDE_B, node_argv("sim_node", params_file), env_b, logs["sim"]))
        processes.append(veth_pair.run_in(SIDE_A, node_argv("recorder_node", params_file), env_a, logs["recorder"]))
        processes.append(veth_pair.run_in(SIDE_A, node_argv("curriculum_node", params_file), env_a,
                                          logs["curriculum"]))
        learner = veth_pair.run_in(SIDE_A, node_argv("learner_node", params_file), env_a, logs["learner"])
        processes.append(learner)
        assert learner.wait(timeout=120) == 0, logs["learner"].read_text()[-3000:]
    finally:
        stop(processes)
    pids = [process.pid for process in processes]
    assert alive(pids) == []
    learner_log = logs["learner"].read_text()
    assert "finished: 1 iterations complete" in learner_log, learner_log[-3000:]
    assert manifest_iteration(tmp_path) == 1
    # The recorder on side A holds what the sim on side B published and logged.
    counts = topic_counts(bag_dir)
    assert counts.get("/sim/agent_pose", 0) > 0 and counts.get("/curriculum/reports", 0) > 0
    with open_bag(bag_dir) as bag:
        assert not bag.recovered
        sim_lines = [item.message.msg for item in bag.messages(["/rosout"]) if item.message.name == "sim.sim_node"]
    assert any("serving /sim/collect" in line for line in sim_lines)
    [stats] = learner_stats(bag_dir)
    assert stats["iteration"] == "1" and int(stats["samples"]) >= 500
    assert counts.get("/curriculum/coverage_map", 0) >= 1  # the curriculum's evaluate ran on side B's sim
