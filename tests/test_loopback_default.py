"""`goid train` with no DDS setup stays on loopback, as ROS 2's LOCALHOST discovery range means it.

The namespace tests run `goid train` inside a network namespace whose veth (test_cluster's pair: the
far end is in a second namespace, so nothing leaves the machine) has an IPv4 address and is up. With
the defaults nothing may be sent on it and no socket may be bound to its address; with
`--discovery-range SUBNET` the graph multicasts on it (the check sees traffic when there is some).
A node with the configuration rmw_cyclonedds_cpp (Jazzy) makes of LOCALHOST, which picks the veth
and advertises its address, still talks to the loopback-only one. Skipped only when namespaces
cannot be made here (not root, no `ip`, or the kernel says EPERM), as test_cluster.
"""

from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from e2e_helpers import TINY_BUDGET, goid_argv, manifest_iteration, terminate
from test_cluster import SIDE_A, SIDE_B, VethPair, ip, veth_pair  # noqa: F401 (veth_pair: its fixture)

from goid_curriculum.cli.main import main as goid_main
from goid_curriculum.cli.train_commands import apply_discovery_range
from goid_curriculum.ros import config
from goid_curriculum.runs.train import default_discovery_env

TRAIN = ("train", *TINY_BUDGET, "--iterations", "1", "--updates-per-iteration", "1", "--threads", "1")
WILDCARD, LOOPBACK = "0.0.0.0", "127.0.0.1"
DDS_VARIABLES = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "CYCLONEDDS_URI")

# A node process serving its parameters, and one that reads them (both in side A's namespace).
SERVER = """
from goid_curriculum import ros

ros.init()
node = ros.Node("loopback_node")
node.declare_parameter("answer", 42)
print("serving", flush=True)
ros.spin(node)
ros.shutdown()
"""
CALLER = """
import sys

from goid_curriculum import ros
from goid_curriculum.ros.parameter_services import service_type

ros.init([])
node = ros.Node("jazzy_caller", start_parameter_services=False)
GetParameters = service_type("GetParameters")
client = node.create_client(GetParameters, "/loopback_node/get_parameters")
# Cyclone resends its discovery to unicast peers every 30 s: a first exchange lost under load costs that.
if not client.wait_for_service(timeout_sec=75.0):
    sys.exit("/loopback_node/get_parameters did not appear")
(value,) = client.call(GetParameters.Request(names=["answer"]), timeout_sec=10.0).values
print(f"answer {value.integer_value}")
ros.shutdown()
"""


def default_env(ros_env: dict[str, str]) -> dict[str, str]:
    """A user's environment with no DDS setup at all: only this test's domain id."""
    env = {key: value for key, value in ros_env.items() if not key.startswith(("ROS_", "CYCLONEDDS"))}
    env["ROS_DOMAIN_ID"] = ros_env["ROS_DOMAIN_ID"]
    return env


def tx_packets(pair: VethPair, side: str) -> int:
    """Packets sent so far on one side's veth."""
    result = ip("-n", pair.namespaces[side], "-j", "-s", "link", "show", "dev", pair.interfaces[side])
    assert result.returncode == 0, result.stderr
    return int(json.loads(result.stdout)[0]["stats64"]["tx"]["packets"])


def namespace_inode(namespace: str) -> int:
    """The inode that identifies a named network namespace (what /proc/PID/ns/net of its processes points at)."""
    return os.stat(f"/var/run/netns/{namespace}").st_ino


def udp_addresses(pid: int, namespace: int | None = None) -> set[str]:
    """Local IPv4 addresses of the UDP sockets in the network namespace of process `pid`.

    With `namespace` (an inode) only once the process is inside it: `ip netns exec` starts in the
    machine's namespace, whose sockets (other programs' on the real interface) are not the test's.
    """
    try:
        if namespace is not None and os.stat(f"/proc/{pid}/ns/net").st_ino != namespace:
            return set()
        lines = Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]
    except OSError:
        return set()  # the process has ended
    hexes = (line.split()[1].split(":")[0] for line in lines)
    return {socket.inet_ntoa(struct.pack("<I", int(text, 16))) for text in hexes}


def run_watching(pair: VethPair, argv: list[str], env: dict[str, str], log: Path,
                 timeout_s: float = 180.0) -> tuple[int, set[str]]:
    """Run `argv` in side A's namespace; its exit status and every UDP address bound there meanwhile."""
    process = pair.run_in(SIDE_A, argv, env, log)
    inside = namespace_inode(pair.namespaces[SIDE_A])
    seen: set[str] = set()
    deadline = time.monotonic() + timeout_s
    while process.poll() is None and time.monotonic() < deadline:
        seen |= udp_addresses(process.pid, inside)
        time.sleep(0.1)
    if process.poll() is None:
        process.kill()
    return process.wait(), seen


@pytest.fixture
def quiet_veth_pair(veth_pair):  # noqa: F811 (the fixture imported from test_cluster)
    """test_cluster's veth pair with IPv6 off on it, so the kernel itself sends nothing there."""
    for side in (SIDE_A, SIDE_B):
        # Router and neighbour solicitations of IPv6 would count as traffic that is not ours.
        result = subprocess.run(["ip", "netns", "exec", veth_pair.namespaces[side], "sysctl", "-qw",
                                 f"net.ipv6.conf.{veth_pair.interfaces[side]}.disable_ipv6=1"],
                                capture_output=True, text=True, timeout=20)
        assert result.returncode == 0, result.stderr
    time.sleep(0.5)  # what the kernel sent as the link came up is counted before the baseline
    return veth_pair


def test_default_goid_train_sends_nothing_beyond_loopback(quiet_veth_pair, ros_env, tmp_path):
    pair = quiet_veth_pair
    before = tx_packets(pair, SIDE_A)
    status, bound = run_watching(pair, goid_argv(*TRAIN, "--out", str(tmp_path / "run")), default_env(ros_env),
                                 tmp_path / "train.log")
    log = (tmp_path / "train.log").read_text()
    assert status == 0 and "done after iteration 1" in log, log[-3000:]
    assert manifest_iteration(tmp_path / "run") == 1
    assert tx_packets(pair, SIDE_A) == before, "the default graph sent packets on the non-loopback veth"
    # Jazzy's LOCALHOST: Cyclone receives on 0.0.0.0 and may advertise the veth's address, but sends only to
    # this machine's addresses (pinning lo as well would lose a Jazzy node started first: the test below).
    assert bound and bound <= {LOOPBACK, WILDCARD, pair.addresses[SIDE_A]}, bound


def test_discovery_range_subnet_widens_it_on_purpose(quiet_veth_pair, ros_env, tmp_path):
    pair = quiet_veth_pair
    before = tx_packets(pair, SIDE_A)
    argv = goid_argv(*TRAIN, "--discovery-range", "SUBNET", "--out", str(tmp_path / "run"))
    status, bound = run_watching(pair, argv, default_env(ros_env), tmp_path / "train.log")
    log = (tmp_path / "train.log").read_text()
    assert status == 0 and "done after iteration 1" in log, log[-3000:]
    # Multicast discovery on the veth (towards side B's namespace only) from the veth's address.
    assert tx_packets(pair, SIDE_A) > before and pair.addresses[SIDE_A] in bound, bound


@pytest.mark.parametrize("jazzy_first", [False, True], ids=["ours-first", "jazzy-first"])
def test_a_jazzy_localhost_node_and_ours_meet_whichever_starts_first(quiet_veth_pair, ros_env, tmp_path,
                                                                     jazzy_first):
    """A ROS 2 shell's node (rmw_cyclonedds Jazzy, LOCALHOST) and ours find each other, nothing sent on the veth.

    With ours pinned to the loopback interface, a Jazzy node already running (the `ros2` daemon) never
    found it: the case `jazzy-first`.
    """
    pair = quiet_veth_pair
    before = tx_packets(pair, SIDE_A)
    ours = {**default_env(ros_env), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}  # what goid train sets
    # Exactly rmw_cyclonedds's LOCALHOST fragment, after our tuning.
    jazzy = {**default_env(ros_env), "ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT",
             "CYCLONEDDS_URI": config.LOCALHOST_XML}
    server = None
    try:
        if jazzy_first:
            caller = pair.run_in(SIDE_A, [sys.executable, "-c", CALLER], jazzy, tmp_path / "caller.log")
            time.sleep(3.0)  # the caller's first discovery goes out before the server exists
            server = pair.run_in(SIDE_A, [sys.executable, "-c", SERVER], ours, tmp_path / "server.log")
            status = caller.wait(timeout=120)
        else:
            server = pair.run_in(SIDE_A, [sys.executable, "-c", SERVER], ours, tmp_path / "server.log")
            deadline = time.monotonic() + 30
            while "serving" not in (tmp_path / "server.log").read_text() and time.monotonic() < deadline:
                assert server.poll() is None, (tmp_path / "server.log").read_text()
                time.sleep(0.1)
            status, bound = run_watching(pair, [sys.executable, "-c", CALLER], jazzy, tmp_path / "caller.log",
                                         timeout_s=120.0)
            assert pair.addresses[SIDE_A] in bound  # the caller did pick the veth, as a Jazzy node would
    finally:
        if server is not None:
            terminate(server)
    log = (tmp_path / "caller.log").read_text()
    assert status == 0 and "answer 42" in log, log[-3000:] + (tmp_path / "server.log").read_text()[-2000:]
    assert tx_packets(pair, SIDE_A) == before  # and still nothing left for another machine


def test_localhost_is_jazzys_fragment_and_localhost_only_is_humbles():
    pinned = '<NetworkInterface address="127.0.0.1"/>'
    for env in ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, {"ROS_LOCALHOST_ONLY": "1"},
                {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": "", "CYCLONEDDS_URI": " "}):
        localhost = config.cyclone_config(env)
        assert config.LOCALHOST_XML in localhost and '<Peer address="localhost"/>' in localhost, env
        assert "<AllowMulticast>false</AllowMulticast>" in localhost
        # Only Humble's deprecated ROS_LOCALHOST_ONLY=1 also pins the loopback interface.
        assert (pinned in localhost) == ("ROS_LOCALHOST_ONLY" in env), env
    # Static peers or the user's own Cyclone configuration: the interface is theirs to choose.
    peers = config.cyclone_config({"ROS_LOCALHOST_ONLY": "1", "ROS_STATIC_PEERS": "10.0.0.2"})
    assert pinned not in peers and '<Peer address="10.0.0.2"/>' in peers
    user = config.cyclone_config({"ROS_LOCALHOST_ONLY": "1", "CYCLONEDDS_URI": "file:///x.xml"})
    assert pinned not in user and user.endswith(",file:///x.xml")
    assert "NetworkInterface" not in config.cyclone_config({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})
    # The tests' loopback environment names `lo` once (Cyclone refuses an interface selected twice).
    assert config.cyclone_config(config.loopback_env(5)).count("<NetworkInterface") == 1


def test_goid_train_defaults_to_localhost_and_the_flag_sets_the_range(monkeypatch):
    for key in DDS_VARIABLES:
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv("ROS_STATIC_PEERS", "")  # empty is unset, as for rcl
    default_discovery_env()
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    apply_discovery_range("subnet")
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    default_discovery_env()  # a range the user chose stays
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE")
    monkeypatch.setenv("CYCLONEDDS_URI", "file:///etc/cyclone.xml")
    default_discovery_env()  # the user's own Cyclone configuration decides
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE" not in os.environ


@pytest.mark.parametrize("command", ["train", "launch"])
def test_a_bad_discovery_range_is_one_line_naming_it(command, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    assert goid_main([command, "--discovery-range", "WIDE", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--discovery-range 'WIDE'" in err[0] and "SUBNET" in err[0], err
    assert not (tmp_path / "run").exists()


def test_udp_addresses_read_only_inside_the_namespace(quiet_veth_pair):
    """A process still in the machine's namespace (as `ip netns exec` starts) shows none of its sockets."""
    here = os.stat("/proc/self/ns/net").st_ino
    inside = namespace_inode(quiet_veth_pair.namespaces[SIDE_A])
    assert here != inside
    assert udp_addresses(os.getpid(), inside) == set()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((LOOPBACK, 0))
        assert LOOPBACK in udp_addresses(os.getpid(), here)
