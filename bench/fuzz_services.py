"""Fuzz a running graph's services and topics with hostile requests; count crashes, hangs and wrong answers.

Starts a sim_node and a curriculum_node as processes (point mass, 4 envs, horizon 20, small limits, a
temporary checkpoint_dir; each node's stdout and stderr go to a log file), then sends randomized
requests, one at a time, from a client in this process:

- /sim/collect and /sim/evaluate: garbage, truncated and hand-made safetensors policies (headers that
  are not JSON objects or nest 100,000 deep, metadata of the wrong types, huge or too many layers,
  tensors unlike the metadata, NaN / inf weights, another env's sizes), goal clouds with NaN / inf /
  huge / out-of-bounds values, the wrong dimension, no points, more points than bytes, bad field
  types, offsets or endianness; zero and absurd counts;
- /curriculum/request_goals: wrong iterations, zero and absurd counts, bad `visited` clouds;
- /curriculum/checkpoint: `..`, absolute paths, symlinks out of the root, a FIFO, NUL bytes, long
  names, missing directories, and restores of broken files planted in the root;
- the six parameter services of both nodes (`/sim/sim_node/get_parameters`, `/curriculum/set_parameters`,
  ...): unknown, empty and huge names, values of every type (NaN, inf, huge arrays, unknown type codes);
- topics: `/learner/policy` (UInt8MultiArray) with the bad policies, `/curriculum/reports`
  (PointCloud2) with bad clouds and bad success / iteration / goal_index values;
- samples as other peers encode them, through a plain cyclonedds writer that may use XCDR2: the same
  messages in PLAIN_CDR2 (either byte order) and XCDR1 big endian (which must be taken as the
  message), strings that are not UTF-8, other encapsulations and truncated bytes (which must be
  dropped, or which Cyclone itself refuses to write: counted as `dds_refused`).

Every 20th request (and some at random) is a valid one: it must succeed and its answer must make
sense. Each request is one of three kinds: bad (must get ok=false), good (must get ok=true) or
either (a legal oddity; only the error text is checked).

Counted per service / topic and printed at the end (and written with --json): requests sent, bad ones
refused (ok=false), good ones answered (ok=true), wrong answers (a bad request answered ok=true, a
good one refused or answered nonsense, an error text that is empty, multi-line, a traceback, or a bare
Python exception such as "KeyError: 'config'", which the runtime sends when a handler raises: these
are also counted on their own as `unhandled`), hangs (no reply within --call-timeout from a live
node; the node is then restarted), crashes (a node process exited; it is restarted) and the
'Traceback' lines of the node logs. The exit status is 0 when crashes + hangs + wrong answers == 0.
Each finding is listed with the request that caused it (a topic message is followed by a request its
node refuses at once, so a crash is pinned on the message). A case that crashed or hung a node twice is
retired, not sent again (a restart costs seconds; --keep-crashers sends it on). The nodes die with the
fuzzer (PR_SET_PDEATHSIG), however it ends.

The run stops after --requests requests or --seconds seconds (a hard limit on the whole run, start-up
included; a call in flight at the deadline still gets its --call-timeout). All DDS traffic stays on
loopback in its own domain (`loopback_env(--domain)`; the tests use 1..99, the other benchmarks 120..189
and 200 and up). Usage::

    .venv/bin/python bench/fuzz_services.py --requests 10000
    .venv/bin/python bench/fuzz_services.py --requests 300 --seed 1 --json results/fuzz.json --keep /tmp/fuzz

With --keep DIR the node logs and the checkpoint root stay in DIR.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from cyclonedds.core import Policy, Qos
from cyclonedds.idl._support import Endianness
from cyclonedds.pub import DataWriter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from goid_curriculum import ros  # noqa: E402
from goid_curriculum.common.pointcloud import cloud_to_goals, goals_to_cloud  # noqa: E402
from goid_curriculum.common.policy import FORMAT, GaussianActor, actor_to_bytes  # noqa: E402
from goid_curriculum.common.tasks import make_task  # noqa: E402
from goid_curriculum.ros.context import write_raw  # noqa: E402
from goid_curriculum.ros.idl import idl_instance  # noqa: E402
from goid_curriculum.ros.parameter_services import service_type  # noqa: E402

DEFAULT_DOMAIN = 190
VALID_EVERY = 20
RETIRE_AFTER = 2  # crashes or hangs of one case before it is no longer sent (see --keep-crashers)
PROGRESS_EVERY_S = 5.0
START_TIMEOUT_S = 90.0

# The graph under test: small enough that a valid request takes milliseconds.
TASK = make_task("point_mass_multipath")
LOW, HIGH = float(TASK.goal_low[0]), float(TASK.goal_high[0])
NUM_ENVS, HORIZON, MAX_SAMPLES, MAX_EPISODES, MAX_GOALS = 4, 20, 400, 200, 1000
SIM_ARGV = ["sim_node.node", "--num-envs", str(NUM_ENVS), "--horizon", str(HORIZON), "--nthread", "1",
            "--max-samples", str(MAX_SAMPLES), "--max-episodes", str(MAX_EPISODES), "--pose-rate", "0"]
CURRICULUM_ARGV = ["goid_curriculum.curriculum_node", "--coverage-every", "10", "--coverage-spacing", "2.0",
                   "--coverage-rollouts", "1", "--bootstrap-goals", "20", "--max-goals", str(MAX_GOALS),
                   "--evaluate-timeout", "5"]
# `python -m MODULE ARGS`, but the node gets SIGKILL when the fuzzer dies (PR_SET_PDEATHSIG): a fuzzer killed
# by a timeout leaves no node behind in its domain.
LAUNCH = ("import ctypes, runpy, sys; ctypes.CDLL(None).prctl(1, 9); module = sys.argv.pop(1); "
          "runpy.run_module(module, run_name='__main__', alter_sys=True)")

BAD, GOOD, ANY = "bad", "good", "either"
SAMPLE_SHARE = 0.3  # of topic messages sent as another peer's sample (another encoding, or broken bytes)
SAMPLE_KINDS = ("xcdr2_le", "xcdr2_be", "xcdr1_be", "not_utf8", "encapsulation", "truncated")
U32 = 2**32 - 1

SERVICES = {  # name -> (type, node)
    "/sim/collect": ("goid_interfaces/srv/Collect", "sim"),
    "/sim/evaluate": ("goid_interfaces/srv/Evaluate", "sim"),
    "/curriculum/request_goals": ("goid_interfaces/srv/RequestGoals", "curriculum"),
    "/curriculum/checkpoint": ("goid_interfaces/srv/Checkpoint", "curriculum"),
}
PARAMETER_NODES = {"sim": "/sim/sim_node", "curriculum": "/curriculum"}
PARAMETER_SERVICES = {"list_parameters": "ListParameters", "get_parameters": "GetParameters",
                      "get_parameter_types": "GetParameterTypes", "describe_parameters": "DescribeParameters",
                      "set_parameters": "SetParameters", "set_parameters_atomically": "SetParametersAtomically"}
for _node, _prefix in PARAMETER_NODES.items():
    SERVICES.update({f"{_prefix}/{name}": (f"rcl_interfaces/srv/{base}", _node)
                     for name, base in PARAMETER_SERVICES.items()})
TOPICS = {"/learner/policy": ("std_msgs/msg/UInt8MultiArray", "sim"),
          "/curriculum/reports": ("sensor_msgs/msg/PointCloud2", "curriculum")}
WEIGHTS = {"/sim/collect": 12, "/sim/evaluate": 10, "/curriculum/request_goals": 12, "/curriculum/checkpoint": 12,
           "/learner/policy": 7, "/curriculum/reports": 9}
WEIGHTS.update({name: 2 for name in SERVICES if name not in WEIGHTS})
# Parameter values the nodes were started with: a read must give them back, a set must not change them.
KNOWN_VALUES = {"sim": {"num_envs": 4, "horizon": 20, "max_samples": MAX_SAMPLES, "env": "point_mass_multipath"},
                "curriculum": {"max_goals": MAX_GOALS, "bootstrap_goals": 20, "env": "point_mass_multipath"}}
# The text the runtime replies when a handler raises ("KeyError: 'config'"): not a reason a caller can act on.
UNHANDLED = re.compile(r"^[A-Za-z_][\w.]*(Error|Exception|Exit|Interrupt|Warning)\b:?")


# -- policies ---------------------------------------------------------------------------------------------


def policy_bytes(seed: int = 0, obs_dim: int = TASK.obs_dim, act_dim: int = TASK.act_dim,
                 hidden: tuple[int, ...] = (32, 32), fill: float | None = None, dtype=torch.float32) -> bytes:
    """A real actor's safetensors bytes (optionally its first weight filled with `fill`)."""
    torch.manual_seed(seed)
    actor = GaussianActor(obs_dim, act_dim, hidden)
    if fill is not None:
        with torch.no_grad():
            actor.mean[0].weight.fill_(fill)
    return actor_to_bytes(actor.to(dtype), version=seed)


def raw_safetensors(header: Any, data: bytes = b"", length: int | None = None) -> bytes:
    """8-byte little-endian header length (the true one unless `length`), the header (JSON unless bytes), data."""
    text = header if isinstance(header, bytes) else json.dumps(header).encode()
    return (len(text) if length is None else length).to_bytes(8, "little") + text + data


def actor_header(hidden: Any = (32, 32), tensor_hidden: Any = None, **metadata: Any) -> tuple[dict, int]:
    """A hand-made actor header (float32 tensors, offsets in order) and its data size.

    `metadata` replaces entries (None removes one); `tensor_hidden` gives the tensors other sizes than
    the metadata claims.
    """
    meta = {"format": FORMAT, "obs_dim": str(TASK.obs_dim), "act_dim": str(TASK.act_dim),
            "hidden_sizes": json.dumps(list(hidden)), "version": "0"}
    for key, value in metadata.items():
        if value is None:
            meta.pop(key, None)
        else:
            meta[key] = value
    widths = [TASK.obs_dim, *(hidden if tensor_hidden is None else tensor_hidden), TASK.act_dim]
    shapes = {"log_std": [TASK.act_dim]}
    for layer, (fan_in, fan_out) in enumerate(zip(widths[:-1], widths[1:])):
        shapes[f"mean.{2 * layer}.weight"] = [fan_out, fan_in]
        shapes[f"mean.{2 * layer}.bias"] = [fan_out]
    header: dict[str, Any] = {"__metadata__": meta}
    offset = 0
    for name, shape in sorted(shapes.items()):
        size = 4 * int(np.prod(shape))
        header[name] = {"dtype": "F32", "shape": shape, "data_offsets": [offset, offset + size]}
        offset += size
    return header, offset


def with_metadata(**metadata: Any) -> bytes:
    """Actor bytes whose tensors are right (zeros) and whose metadata has the given entries."""
    header, size = actor_header(**metadata)
    return raw_safetensors(header, bytes(size))


def flipped(data: bytes, rng: random.Random, start: int, count: int = 4) -> bytes:
    """`data` with `count` random bytes at or after `start` replaced."""
    out = bytearray(data)
    for _ in range(count):
        out[rng.randrange(start, len(out))] = rng.randrange(256)
    return bytes(out)


def header_end(data: bytes) -> int:
    return 8 + int.from_bytes(data[:8], "little")


def policy_variants() -> list[tuple[str, str, Callable[[random.Random], bytes]]]:
    """(name, expectation, make(rng) -> bytes): policies a collect, an evaluate and the sim's topic must refuse."""
    good = policy_bytes()
    tensors_only = {k: v for k, v in actor_header()[0].items() if k != "__metadata__"}
    claim_max, _ = actor_header(hidden=[1024] * 8)
    at_limit, limit_size = actor_header(hidden=[1024, 1024])
    return [
        ("empty", BAD, lambda r: b""),
        ("too_short", BAD, lambda r: r.randbytes(r.randint(1, 7))),
        ("garbage", BAD, lambda r: r.randbytes(r.randint(8, 4096))),
        ("garbage_1mb", BAD, lambda r: r.randbytes(1 << 20)),
        ("header_length_2^64-1", BAD, lambda r: raw_safetensors(b"{}", length=2**64 - 1)),
        ("header_length_0", BAD, lambda r: raw_safetensors(b"{}", length=0)),
        ("header_length_past_end", BAD, lambda r: raw_safetensors(b"{}", length=1000)),
        ("header_not_utf8", BAD, lambda r: raw_safetensors(b"\xff\xfe{\"a\": 1}")),
        ("header_not_json", BAD, lambda r: raw_safetensors(b'{"__metadata__": ')),
        ("header_json_array", BAD, lambda r: raw_safetensors([])),
        ("header_json_number", BAD, lambda r: raw_safetensors(1)),
        ("header_json_null", BAD, lambda r: raw_safetensors(None)),
        ("header_json_string", BAD, lambda r: raw_safetensors("safetensors")),
        ("header_nested_100000_deep", BAD, lambda r: raw_safetensors(b"[" * 100_000)),
        ("header_2mb_of_spaces", BAD, lambda r: raw_safetensors(b"{" + b" " * 2_000_000 + b"}")),
        ("metadata_not_object", BAD, lambda r: raw_safetensors({"__metadata__": ["format", FORMAT], **tensors_only})),
        ("metadata_missing", BAD, lambda r: raw_safetensors(tensors_only)),
        ("format_wrong", BAD, lambda r: with_metadata(format="goid_curriculum.actor.v0")),
        ("obs_dim_json_list", BAD, lambda r: with_metadata(obs_dim=[TASK.obs_dim])),
        ("obs_dim_missing", BAD, lambda r: with_metadata(obs_dim=None)),
        ("obs_dim_6.5", BAD, lambda r: with_metadata(obs_dim="6.5")),
        ("obs_dim_negative", BAD, lambda r: with_metadata(obs_dim="-6")),
        ("obs_dim_30_digits", BAD, lambda r: with_metadata(obs_dim="9" * 30)),
        ("obs_dim_5000_digits", BAD, lambda r: with_metadata(obs_dim="9" * 5000)),
        ("hidden_sizes_json_list_not_string", BAD, lambda r: with_metadata(hidden_sizes=[32, 32])),
        ("hidden_sizes_bad_json", BAD, lambda r: with_metadata(hidden_sizes="[32, 32")),
        ("hidden_sizes_floats", BAD, lambda r: with_metadata(hidden_sizes="[32.0, 32.0]")),
        ("hidden_sizes_bool", BAD, lambda r: with_metadata(hidden_sizes="[true, 32]")),
        ("hidden_sizes_empty", BAD, lambda r: raw_safetensors(actor_header(hidden=[])[0], bytes(actor_header([])[1]))),
        ("hidden_sizes_object", BAD, lambda r: with_metadata(hidden_sizes='{"a": 1}')),
        ("hidden_sizes_zero", BAD, lambda r: raw_safetensors(actor_header(hidden=[0])[0])),
        ("nine_hidden_layers", BAD, lambda r: raw_safetensors(*_header_and_zeros(actor_header(hidden=[4] * 9)))),
        ("claims_16384x16384_layers", BAD, lambda r: raw_safetensors(actor_header(hidden=[16384, 16384],
                                                                                   tensor_hidden=[4, 4])[0])),
        ("claims_8x1024_layers_without_data", BAD, lambda r: raw_safetensors(claim_max, bytes(16))),
        ("version_text", BAD, lambda r: with_metadata(version="abc")),
        ("tensor_entry_not_object", BAD, lambda r: raw_safetensors({**actor_header()[0], "log_std": 5})),
        ("tensor_shape_not_list", BAD, lambda r: raw_safetensors(
            {**actor_header()[0], "log_std": {"dtype": "F32", "shape": 2, "data_offsets": [0, 8]}})),
        ("tensors_unlike_metadata", BAD, lambda r: raw_safetensors(*_header_and_zeros(
            actor_header(hidden=[32, 32], tensor_hidden=[64, 8])))),
        ("data_offsets_past_end", BAD, lambda r: raw_safetensors(actor_header()[0], bytes(64))),
        ("weights_nan", BAD, lambda r: policy_bytes(fill=float("nan"))),
        ("weights_inf", BAD, lambda r: policy_bytes(fill=float("-inf"))),
        ("weights_1e38_overflow", ANY, lambda r: policy_bytes(fill=3e38)),
        ("ant_sized_policy", BAD, lambda r: policy_bytes(obs_dim=31, act_dim=8)),
        ("truncated", BAD, lambda r: good[: r.randrange(1, len(good))]),
        ("trailing_bytes", ANY, lambda r: good + r.randbytes(r.randint(1, 256))),
        ("flipped_weight_bytes", ANY, lambda r: flipped(good, r, header_end(good))),
        ("flipped_header_bytes", ANY, lambda r: flipped(good, r, 8, count=1)),
        ("float64_tensors", ANY, lambda r: policy_bytes(dtype=torch.float64)),
        ("1024x1024_zero_weights", ANY, lambda r: raw_safetensors(at_limit, bytes(limit_size))),
    ]


def _header_and_zeros(header_and_size: tuple[dict, int]) -> tuple[dict, bytes]:
    header, size = header_and_size
    return header, bytes(size)


def describe_policy(data: bytes) -> str:
    """A short, exact-enough description of policy bytes for a reproduction."""
    if len(data) < 8:
        return f"{len(data)} bytes {data!r}"
    length = int.from_bytes(data[:8], "little")
    head = data[8: 8 + min(length, 160)]
    return f"{len(data)} bytes, header length {length}, header starts {head!r}"


# -- goal clouds --------------------------------------------------------------------------------------------

POINT_FIELD = ros.get_type("sensor_msgs/msg/PointField")
POINT_CLOUD = ros.get_type("sensor_msgs/msg/PointCloud2")
DTYPES = {1: np.int8, 2: np.uint8, 3: np.int16, 4: np.uint16, 5: np.int32, 6: np.uint32, 7: np.float32, 8: np.float64}


def goals_in_bounds(r: random.Random, count: int) -> np.ndarray:
    return np.array([[r.uniform(LOW, HIGH) for _ in range(TASK.goal_dim)] for _ in range(count)], np.float32)


def typed_cloud(values: np.ndarray, datatype: int, names: list[str] | None = None) -> Any:
    """A dense PointCloud2 whose fields all have PointField `datatype`."""
    table = np.ascontiguousarray(np.asarray(values).astype(DTYPES[datatype]))
    size = table.dtype.itemsize
    names = names or ["x", "y", "z"][: table.shape[1]]
    cloud = POINT_CLOUD(height=1, width=len(table), point_step=size * len(names), is_dense=True)
    cloud.fields = [POINT_FIELD(name=name, offset=size * i, datatype=datatype, count=1) for i, name in enumerate(names)]
    cloud.row_step = cloud.point_step * cloud.width
    cloud.data = table.view(np.uint8).reshape(-1)
    return cloud


def changed(cloud: Any, **fields: Any) -> Any:
    for key, value in fields.items():
        setattr(cloud, key, value)
    return cloud


def with_field(cloud: Any, index: int, **fields: Any) -> Any:
    changed(cloud.fields[index], **fields)
    return cloud


def with_value(goals: np.ndarray, r: random.Random, value: float) -> Any:
    goals = goals.copy()
    goals[r.randrange(len(goals)), r.randrange(TASK.goal_dim)] = value
    return goals_to_cloud(goals)


def goal_variants() -> dict[str, tuple[str, Callable[[random.Random, np.ndarray], Any]]]:
    """name -> (expectation at the sim, make(rng, in-bounds goals) -> PointCloud2)."""
    edge = HIGH + 0.5
    return {
        "nan": (BAD, lambda r, g: with_value(g, r, float("nan"))),
        "inf": (BAD, lambda r, g: with_value(g, r, float("inf"))),
        "-inf": (BAD, lambda r, g: with_value(g, r, float("-inf"))),
        "1e30": (BAD, lambda r, g: with_value(g, r, 1e30)),
        "-3.4e38": (BAD, lambda r, g: with_value(g, r, -3.4e38)),
        "out_of_bounds": (BAD, lambda r, g: with_value(g, r, r.choice([edge, -edge]))),
        "one_dimension": (BAD, lambda r, g: goals_to_cloud(g[:, :1])),
        "three_dimensions": (BAD, lambda r, g: goals_to_cloud(np.concatenate([g, g[:, :1]], axis=1))),
        "no_fields": (BAD, lambda r, g: changed(goals_to_cloud(g), fields=[], point_step=0, row_step=0,
                                                data=np.zeros(0, np.uint8))),
        "no_points": (BAD, lambda r, g: goals_to_cloud(np.zeros((0, TASK.goal_dim), np.float32))),
        "height_0": (BAD, lambda r, g: changed(goals_to_cloud(g), height=0)),
        "more_points_than_bytes": (BAD, lambda r, g: changed(goals_to_cloud(g), width=len(g) + 1000)),
        "width_height_2^32-1": (BAD, lambda r, g: changed(goals_to_cloud(g), width=U32, height=U32)),
        "2^33_points_of_0_bytes": (BAD, lambda r, g: changed(goals_to_cloud(g), width=U32, height=2, point_step=0,
                                                            row_step=0, data=np.zeros(0, np.uint8))),
        "point_step_0": (BAD, lambda r, g: changed(goals_to_cloud(g), point_step=0)),
        "point_step_4": (BAD, lambda r, g: changed(goals_to_cloud(g), point_step=4)),
        "offset_past_point": (BAD, lambda r, g: with_field(goals_to_cloud(g), 1, offset=1000)),
        "offset_2^32-1": (BAD, lambda r, g: with_field(goals_to_cloud(g), 0, offset=U32)),
        "datatype_0": (BAD, lambda r, g: with_field(goals_to_cloud(g), 0, datatype=0)),
        "datatype_9": (BAD, lambda r, g: with_field(goals_to_cloud(g), 1, datatype=9)),
        "datatype_255": (BAD, lambda r, g: with_field(goals_to_cloud(g), 1, datatype=255)),
        "big_endian": (BAD, lambda r, g: changed(goals_to_cloud(g), is_bigendian=True)),
        "extra_unknown_field": (BAD, lambda r, g: goals_to_cloud(g, attributes={"speed": np.ones(len(g))})),
        "float64_nan": (BAD, lambda r, g: typed_cloud(np.where(np.arange(g.size).reshape(g.shape) == 0, np.nan, g), 8)),
        "float64_fields": (ANY, lambda r, g: typed_cloud(g, 8)),
        "int8_fields": (ANY, lambda r, g: typed_cloud(np.round(g), 1)),
        "uint32_fields_huge": (BAD, lambda r, g: typed_cloud(np.full(g.shape, U32), 6)),
        "duplicate_names": (ANY, lambda r, g: typed_cloud(g, 7, names=["x", "x"])),
        "known_attributes": (ANY, lambda r, g: goals_to_cloud(g, attributes={"success": np.ones(len(g)),
                                                                             "label": np.zeros(len(g))})),
        "trailing_1mb": (ANY, lambda r, g: changed(goals_to_cloud(g), data=np.concatenate(
            [goals_to_cloud(g).data, np.zeros(1 << 20, np.uint8)]))),
        "field_count_2^32-1": (ANY, lambda r, g: with_field(goals_to_cloud(g), 0, count=U32)),
        "on_the_border": (GOOD, lambda r, g: goals_to_cloud(np.clip(np.sign(g) * HIGH, LOW, HIGH))),
        "20000_goals": (GOOD, lambda r, g: goals_to_cloud(goals_in_bounds(r, 20000))),
    }


def with_attributes(cloud: Any, attributes: dict[str, np.ndarray]) -> Any:
    """`cloud` with float32 attribute fields appended to each point; as it is when its bytes do not fit its size."""
    count, step = int(cloud.width) * int(cloud.height), int(cloud.point_step)
    data = np.asarray(cloud.data, np.uint8)
    columns = [np.asarray(values, "<f4") for values in attributes.values()]
    if count != len(columns[0]) or data.size != count * step:
        return cloud
    extra = np.stack(columns, axis=1).view(np.uint8).reshape(count, -1)
    cloud.data = np.concatenate([data.reshape(count, step), extra], axis=1).reshape(-1)
    cloud.fields = [*cloud.fields, *(POINT_FIELD(name=name, offset=step + 4 * i, datatype=7, count=1)
                                     for i, name in enumerate(attributes))]
    cloud.point_step = step + 4 * len(columns)
    cloud.row_step = cloud.point_step * cloud.width
    return cloud


def describe_cloud(cloud: Any) -> str:
    fields = ", ".join(f"{f.name}@{f.offset}:t{f.datatype}x{f.count}" for f in cloud.fields)
    values = ""
    if int(cloud.width) * int(cloud.height) <= 100_000:
        try:
            goals, _ = cloud_to_goals(cloud)
            values = f", first point {goals[0].tolist()}" if goals.size else ""
        except ValueError:
            pass
    return (f"PointCloud2 width {cloud.width} height {cloud.height} point_step {cloud.point_step} "
            f"bigendian {cloud.is_bigendian} fields [{fields}] data {len(cloud.data)} bytes{values}")


# -- node processes ----------------------------------------------------------------------------------------


class NodeProcess:
    """One node as a process of its own, restarted after a crash or hang; logs `<name>.<start>.log`."""

    def __init__(self, name: str, argv: list[str], log_dir: Path):
        self.name, self.argv, self.log_dir = name, argv, log_dir
        self.process: subprocess.Popen | None = None
        self.logs: list[Path] = []

    def start(self) -> None:
        log = self.log_dir / f"{self.name}.{len(self.logs) + 1}.log"
        self.logs.append(log)
        with open(log, "w") as out:
            self.process = subprocess.Popen([sys.executable, "-c", LAUNCH, *self.argv], env=dict(os.environ),
                                            stdout=out, stderr=subprocess.STDOUT, start_new_session=True)

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def stop(self, kill: bool = False) -> None:
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGKILL if kill else signal.SIGINT)
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()

    def lines(self) -> list[str]:
        return [line for log in self.logs if log.exists() for line in log.read_text(errors="replace").splitlines()]


def traceback_summary(lines: list[str]) -> tuple[int, list[str]]:
    """The number of 'Traceback' lines and the distinct exception lines that end them."""
    count, exceptions, inside = 0, [], False
    for line in lines:
        if "Traceback" in line:
            count, inside = count + 1, True
        elif inside and line and not line[0].isspace():
            inside = False
            if line not in exceptions:
                exceptions.append(line[:300])
    return count, exceptions


# -- the fuzzer ----------------------------------------------------------------------------------------------


class GraphDown(RuntimeError):
    """A node did not (re)start: the run ends here, with what it counted so far."""


@dataclass
class Case:
    """One request (or topic message) and what must become of it."""

    target: str
    label: str
    expect: str
    message: Any
    detail: str = ""
    check: Callable[[Any], str | None] | None = None  # a problem with an answer, or None
    after: Callable[[Any], None] | None = None  # bookkeeping after an ok=true answer
    escapes: tuple[Path, ...] = ()  # files outside the checkpoint root this request must not create


def text_problem(error: str) -> str | None:
    """What is wrong with a refusal's error text, or None."""
    if not error.strip():
        return "empty error text"
    if "\n" in error.strip():
        return "multi-line error text"
    if "Traceback" in error:
        return "traceback in the error text"
    if UNHANDLED.match(error):
        return "unhandled exception (bare Python exception as the error text)"
    return None


class Fuzzer:
    def __init__(self, args: argparse.Namespace, work: Path):
        self.args = args
        self.rng = random.Random(args.seed)
        self.work, self.root, self.outside = work, work / "checkpoints", work / "outside"
        log_dir = work / "logs"
        for folder in (self.root, self.outside, log_dir):
            folder.mkdir(parents=True, exist_ok=True)
        self.nodes = {"sim": NodeProcess("sim", SIM_ARGV, log_dir),
                      "curriculum": NodeProcess("curriculum", [*CURRICULUM_ARGV, "--checkpoint-dir", str(self.root)],
                                                log_dir)}
        self.stats: dict[str, Counter] = {name: Counter() for name in [*SERVICES, *TOPICS]}
        self.findings: dict[tuple[str, str, str], dict] = {}
        self.recent = {name: deque(maxlen=6) for name in self.nodes}
        self.retired: set[tuple[str, str]] = set()
        self.last_topic_case: dict[str, Case] = {}
        self.good_policies = [policy_bytes(seed) for seed in range(3)]
        self.policies = policy_variants()
        self.goals = goal_variants()
        # What the curriculum holds, as far as the fuzzer knows: its iteration, the goals it served, saved files.
        self.iteration = 0
        self.served: np.ndarray | None = None
        self.served_counts: tuple[int, int] | None = None  # the last served request's (num_goid, num_easy)
        self.saved: dict[str, tuple[int, np.ndarray | None]] = {}
        self.types = {name: ros.get_type(type_name) if "goid" in type_name else service_type(type_name.split("/")[-1])
                      for name, (type_name, _) in SERVICES.items()}
        self.known_names: dict[str, list[str]] = {}
        self.generators = {"/sim/collect": self.collect_case, "/sim/evaluate": self.evaluate_case,
                           "/curriculum/request_goals": self.request_goals_case,
                           "/curriculum/checkpoint": self.checkpoint_case,
                           "/learner/policy": self.policy_topic_case, "/curriculum/reports": self.reports_case}
        for name in SERVICES:
            if name.rsplit("/", 1)[1] in PARAMETER_SERVICES:
                self.generators[name] = self.parameter_case

    # -- start-up --------------------------------------------------------------------------------------

    def start(self, deadline: float) -> None:
        self.deadline = deadline
        ros.init([])
        self.client_node = ros.Node("fuzz_services", start_parameter_services=False)
        self.clients = {name: self.client_node.create_client(self.types[name], name) for name in SERVICES}
        self.publishers = {
            "/learner/policy": self.client_node.create_publisher(ros.get_type(TOPICS["/learner/policy"][0]),
                                                                 "/learner/policy", ros.qos.LATCHED),
            "/curriculum/reports": self.client_node.create_publisher(
                POINT_CLOUD, "/curriculum/reports",
                ros.QoSProfile(depth=1, reliability=ros.ReliabilityPolicy.RELIABLE,
                               history=ros.HistoryPolicy.KEEP_ALL))}
        # A plain cyclonedds writer per topic that may write XCDR2 too, as a non-ROS peer's may.
        self.raw_writers = {topic: DataWriter(self.client_node.context.participant,
                                              self.client_node.context.topic("rt" + topic, msgtype), Qos(
            Policy.DataRepresentation(use_cdrv0_representation=True, use_xcdrv2_representation=True),
            Policy.Reliability.Reliable(10**9),
            Policy.Durability.TransientLocal if topic == "/learner/policy" else Policy.Durability.Volatile,
            Policy.History.KeepLast(1) if topic == "/learner/policy" else Policy.History.KeepAll,
            Policy.Userdata(f"typehash={ros.type_hash(msgtype)};".encode())))
            for topic, (msgtype, _node) in TOPICS.items()}
        self.publish_good_policy()
        for node in self.nodes.values():
            node.start()
        for name in self.nodes:
            self.wait_ready(name)
        for name, prefix in PARAMETER_NODES.items():
            answer = self.clients[f"{prefix}/list_parameters"].call(self.types[f"{prefix}/list_parameters"].Request(),
                                                                    timeout_sec=10.0)
            self.known_names[name] = list(answer.result.names)
        self.plant_files()

    def wait_ready(self, node: str) -> None:
        """Until every service of `node` has answered a probe and (sim) the node holds the latched policy.

        An answer, not a match: a killed node's endpoints stay matched until their DDS lease ends.
        GraphDown if that takes past the run's deadline, START_TIMEOUT_S, or the node exits.
        """
        limit = min(self.deadline, time.monotonic() + START_TIMEOUT_S)
        for name, (_type, owner) in SERVICES.items():
            if owner != node:
                continue
            request = self.types[name].Request()
            if name == "/sim/evaluate":  # ok only once the latched /learner/policy has arrived
                request = self.types[name].Request(goals=goals_to_cloud(np.zeros((1, 2))), rollouts_per_goal=1)
            while True:
                try:
                    answer = self.clients[name].call(request, timeout_sec=2.0)
                    if name != "/sim/evaluate" or answer.ok:
                        break
                except ros.ServiceTimeout:
                    pass
                if time.monotonic() > limit or not self.nodes[node].alive():
                    raise GraphDown(f"{name} did not answer after a (re)start; see {self.nodes[node].logs[-1]}")
                time.sleep(0.1)
        topic = "/learner/policy" if node == "sim" else "/curriculum/reports"
        self.publishers[topic].wait_for_subscribers(1, max(0.0, limit - time.monotonic()))
        if node == "curriculum":
            self.iteration, self.served, self.served_counts = 0, None, None

    def publish_good_policy(self) -> None:
        message = ros.get_type(TOPICS["/learner/policy"][0])(data=np.frombuffer(self.good_policies[0], np.uint8))
        self.publishers["/learner/policy"].publish(message)

    def plant_files(self) -> None:
        """Symlinks, a FIFO, directories and broken checkpoints in the root; a victim file outside it."""
        from safetensors import safe_open
        from safetensors.numpy import load_file, save_file

        (self.outside / "victim.safetensors").write_bytes(b"victim")
        (self.work / "checkpoints_sibling").mkdir(exist_ok=True)
        for folder in ("good_dir_0", "good_dir_1", "dir.safetensors", "sub"):
            (self.root / folder).mkdir(exist_ok=True)
        links = {"link_out": self.outside, "link_victim.safetensors": self.outside / "victim.safetensors",
                 "loop.safetensors": self.root / "loop.safetensors", "devnull.safetensors": Path("/dev/null")}
        for name, target in links.items():
            if not (self.root / name).is_symlink():
                (self.root / name).symlink_to(target)
        if not (self.root / "fifo.safetensors").exists():
            os.mkfifo(self.root / "fifo.safetensors")
        (self.root / "notes.txt").write_text("not a checkpoint")
        # Broken checkpoints derived from a real one.
        seed_file = self.root / "seed_checkpoint.safetensors"
        answer = self.clients["/curriculum/checkpoint"].call(
            self.types["/curriculum/checkpoint"].Request(path=seed_file.name), timeout_sec=10.0)
        if not answer.ok:
            raise GraphDown(f"the start-up checkpoint was refused: {answer.error}")
        tensors = load_file(seed_file)
        with safe_open(str(seed_file), framework="numpy") as handle:
            metadata = handle.metadata()
        good = seed_file.read_bytes()
        broken = {
            "broken_garbage": os.urandom(4096), "broken_empty": b"", "broken_truncated": good[: len(good) // 2],
            "broken_header_length": (2**63).to_bytes(8, "little") + good[8:], "broken_policy": self.good_policies[0],
        }
        for name, data in broken.items():
            (self.root / f"{name}.safetensors").write_bytes(data)
        changes = {"broken_no_config": {"config": None}, "broken_config_not_json": {"config": "{"},
                   "broken_config_array": {"config": "[]"}, "broken_config_unknown_key": {"config": '{"zzz": 1}'},
                   "broken_iteration_text": {"iteration": "abc"}, "broken_rng": {"rng": "{}"},
                   "broken_goal_space": {"goal_space": '{"low": 1}'}, "broken_format": {"format": "other"},
                   "broken_generator_json": {"generator": "[1"}, "broken_bootstrapped": {"bootstrapped": "{"}}
        for name, change in changes.items():
            meta = {k: v for k, v in {**metadata, **change}.items() if v is not None}
            save_file(tensors, str(self.root / f"{name}.safetensors"), metadata=meta)
        save_file({k: v for k, v in tensors.items() if k != "served/goals"},
                  str(self.root / "broken_missing_tensor.safetensors"), metadata=metadata)
        save_file({**tensors, "served/goals": np.full((3, 5), np.nan)},
                  str(self.root / "broken_nan_goals.safetensors"), metadata=metadata)

    # -- one request ----------------------------------------------------------------------------------

    def run(self, case: Case) -> None:
        """Send one case and judge the answer.

        A topic message is followed by a request its node refuses at once (not counted), answered only after
        the message was handled (one queue per node), so a crash or hang is the message's.
        """
        node = SERVICES.get(case.target, TOPICS.get(case.target))[1]
        self.recent[node].append(f"{case.target} {case.label}")
        stats = self.stats[case.target]
        stats["sent"] += 1
        stats[case.expect] += 1
        start = time.monotonic()
        if case.target in TOPICS:
            self.last_topic_case[node] = case
            if isinstance(case.message, bytes):  # a sample as another peer encodes it
                try:
                    write_raw(self.raw_writers[case.target], case.message)
                except RuntimeError:  # Cyclone checks written bytes against the type: it never left here
                    stats["dds_refused"] += 1
            else:
                self.publishers[case.target].publish(case.message)
            # A service made after the node's subscription: its requests are taken after the topic's samples.
            sync = "/sim/evaluate" if node == "sim" else "/curriculum/request_goals"
            future = self.clients[sync].call_async(self.types[sync].Request())
        else:
            future = self.clients[case.target].call_async(case.message)
        give_up = start + self.args.call_timeout
        while not future.wait(0.05):
            if not self.nodes[node].alive():
                self.crashed(node, case)
                return
            if time.monotonic() > give_up:
                self.failed("hang", case, f"no reply within {self.args.call_timeout:g} s")
                stats["hangs"] += 1
                self.restart(node, kill=True)
                return
        stats["seconds"] += time.monotonic() - start
        if case.target not in TOPICS:
            self.judge(case, future.result())

    def judge(self, case: Case, answer: Any) -> None:
        stats = self.stats[case.target]
        if hasattr(answer, "ok"):
            ok, error = bool(answer.ok), str(answer.error)
            problem = None if ok else text_problem(error)
            if problem is None and case.expect == BAD and ok:
                problem = "bad request answered ok=true"
            elif problem is None and case.expect == GOOD and not ok:
                problem = "good request refused"
            if problem is None and ok and case.check is not None:
                problem = case.check(answer)
            stats[("refused_" if not ok else "ok_") + {BAD: "bad", GOOD: "good", ANY: "either"}[case.expect]] += 1
            if ok and case.after is not None:
                case.after(answer)
            if not ok and case.expect == GOOD and "expected" in error:  # resynchronise the iteration
                found = re.search(r"expected (\d+)", error)
                self.iteration = int(found.group(1)) - 1 if found else self.iteration
        else:  # parameter services: no ok field; the check says whether the answer is right
            ok, error = True, ""
            problem = case.check(answer) if case.check else None
            stats["refused_bad" if case.expect == BAD else "ok_good"] += problem is None
        for path in case.escapes:
            if os.path.lexists(path):
                problem = f"wrote {path}, outside checkpoint_dir"
                path.unlink()
        if case.escapes and (self.outside / "victim.safetensors").read_bytes() != b"victim":
            problem = "overwrote a file outside checkpoint_dir through a symlink"
            (self.outside / "victim.safetensors").write_bytes(b"victim")
        if problem is not None:
            stats["wrong"] += 1
            stats["unhandled"] += problem.startswith("unhandled")
            self.finding("wrong answer", case, f"{problem}: ok={ok} error={error[:300]!r}")

    def crashed(self, node: str, case: Case | None) -> None:
        """Count a node's exit against the request that killed it (None: the last one sent to it); restart it."""
        exit_code = self.nodes[node].process.returncode
        log = self.nodes[node].logs[-1].read_text(errors="replace")
        _count, exceptions = traceback_summary(log.splitlines())
        last = exceptions[-1] if exceptions else "no traceback in the log"
        if "in _deliver" in log.rpartition("Traceback")[2] and node in self.last_topic_case:
            case = self.last_topic_case[node]  # a subscription callback raised: the topic message did it
        if case is None:
            target, label = self.recent[node][-1].split(" ", 1)
            case = Case(target, label, "?", None)
        self.stats[case.target]["crashes"] += 1
        self.failed("crash", case, f"{node} exited with {exit_code}; {last}; recent: {list(self.recent[node])}")
        self.restart(node)

    def restart(self, node: str, kill: bool = False) -> None:
        if node == "sim":
            self.publish_good_policy()  # a restarted sim receives the latched policy first: not a crashing one
        self.nodes[node].stop(kill=kill)
        self.nodes[node].start()
        self.wait_ready(node)

    def check_alive(self) -> None:
        """A node that died while handling a topic message: counted against the last messages sent to it."""
        for name, node in self.nodes.items():
            if not node.alive():
                self.crashed(name, None)

    def finding(self, kind: str, case: Case, what: str) -> dict:
        key = (kind, case.target, case.label)
        entry = self.findings.setdefault(key, {"kind": kind, "target": case.target, "case": case.label,
                                               "count": 0, "what": what, "request": case.detail[:600]})
        entry["count"] += 1
        return entry

    def failed(self, kind: str, case: Case, what: str) -> None:
        """A crash or hang; a case that caused RETIRE_AFTER of them is not sent again (restarts cost seconds)."""
        if self.finding(kind, case, what)["count"] >= RETIRE_AFTER and not self.args.keep_crashers:
            self.retired.add((case.target, case.label))

    # -- what to send ---------------------------------------------------------------------------------

    def next_case(self, index: int) -> Case:
        targets = list(WEIGHTS)
        good = index % VALID_EVERY == 0 or self.rng.random() < 0.1
        while True:
            target = self.rng.choices(targets, weights=[WEIGHTS[t] for t in targets])[0]
            case = self.generators[target](target, good)
            if (case.target, case.label) not in self.retired:
                return case

    def good_policy(self) -> bytes:
        return self.rng.choice(self.good_policies)

    def policy_variant(self, exclude: tuple[str, ...] = ()) -> tuple[str, str, bytes]:
        name, expect, make = self.rng.choice([v for v in self.policies if v[0] not in exclude])
        return name, expect, make(self.rng)

    def goal_variant(self, count: int) -> tuple[str, str, Any]:
        name = self.rng.choice(list(self.goals))
        expect, make = self.goals[name]
        return name, expect, make(self.rng, goals_in_bounds(self.rng, count))

    def collect_case(self, target: str, good: bool) -> Case:
        r = self.rng
        policy = self.good_policy()
        goals = goals_to_cloud(self.served if self.served is not None and r.random() < 0.7
                               else goals_in_bounds(r, r.randint(1, 8)))
        num_samples, label, expect, detail = r.randint(1, MAX_SAMPLES), "valid", GOOD, ""
        if not good:
            part = r.choice(["policy", "policy", "goals", "goals", "num_samples"])
            if part == "policy":
                name, expect, policy = self.policy_variant()
                label, detail = f"policy:{name}", f"policy {describe_policy(policy)}"
            elif part == "goals":
                name, expect, goals = self.goal_variant(r.randint(1, 8))
                label, detail = f"goals:{name}", f"goals {describe_cloud(goals)}"
            else:
                num_samples = r.choice([0, MAX_SAMPLES + 1, U32])
                label, expect, detail = f"num_samples:{num_samples}", BAD, f"num_samples {num_samples}"
        request = self.types[target].Request(policy=np.frombuffer(policy, np.uint8), iteration=self.iteration,
                                             goals=goals, num_samples=num_samples, seed=r.randrange(U32))
        return Case(target, label, expect, request, f"collect num_samples={num_samples}; {detail}",
                    check=lambda answer: collect_problem(answer, num_samples))

    def evaluate_case(self, target: str, good: bool) -> Case:
        r = self.rng
        policy = b"" if r.random() < 0.3 else self.good_policy()  # empty: the latest /learner/policy
        count, rollouts = r.randint(1, 8), r.randint(1, 4)
        goals = goals_to_cloud(goals_in_bounds(r, count))
        label, expect, detail = "valid", GOOD, ""
        if not good:
            part = r.choice(["policy", "policy", "goals", "goals", "rollouts"])
            if part == "policy":
                name, expect, policy = self.policy_variant(exclude=("empty",))
                label, detail = f"policy:{name}", f"policy {describe_policy(policy)}"
            elif part == "goals":
                name, expect, goals = self.goal_variant(count)
                expect = BAD if name == "20000_goals" else expect  # more episodes than max_episodes
                label, detail = f"goals:{name}", f"goals {describe_cloud(goals)}"
            else:
                count = r.randint(MAX_EPISODES // 5 + 1, MAX_EPISODES // 2)
                rollouts = r.choice([0, U32, 5])
                goals = goals_to_cloud(goals_in_bounds(r, count))
                label, expect, detail = f"rollouts:{rollouts}x{count}_goals", BAD, f"{count} goals"
        request = self.types[target].Request(policy=np.frombuffer(policy, np.uint8), goals=goals,
                                             rollouts_per_goal=rollouts, seed=r.randrange(U32))
        return Case(target, label, expect, request, f"evaluate rollouts_per_goal={rollouts}; {detail}",
                    check=lambda answer: evaluate_problem(answer, count if label == "valid" else None))

    def request_goals_case(self, target: str, good: bool) -> Case:
        r = self.rng
        iteration = self.iteration + 1
        num_goid, num_easy = r.randint(0, 20), r.randint(1, 20)
        if r.random() < 0.5:
            num_goid, num_easy = num_easy, num_goid
        visited = goals_to_cloud(goals_in_bounds(r, r.randint(1, 30)) if r.random() < 0.5
                                 else np.zeros((0, 2), np.float32))
        label, expect, detail = "valid", GOOD, ""
        if not good:
            part = r.choice(["counts", "iteration", "visited", "visited"])
            if part == "counts":
                num_goid, num_easy = r.choice([(0, 0), (MAX_GOALS, 1), (0, MAX_GOALS + 1), (U32, U32), (U32, 0)])
                label, expect = f"counts:{num_goid}+{num_easy}", BAD
            elif part == "iteration":
                iteration = r.choice([i for i in (0, self.iteration, self.iteration + 2, self.iteration + 1000, U32)
                                      if i != self.iteration + 1])
                label, expect = f"iteration:{iteration}_expected_{self.iteration + 1}", BAD
                if self.served_counts is not None and r.random() < 0.25:  # the served request exactly, as a retry
                    iteration, (num_goid, num_easy) = self.iteration, self.served_counts
                if iteration == self.iteration and (num_goid, num_easy) == self.served_counts:
                    label, expect = "repeat_of_the_served_request", GOOD  # a retry: the same goals again
            else:
                name, expect, visited = self.goal_variant(r.randint(1, 30))
                # `visited` is achieved goals: any point is allowed, an empty cloud too; only the format is checked.
                if name in ("1e30", "-3.4e38", "out_of_bounds", "uint32_fields_huge"):
                    expect = ANY
                elif name in ("no_points", "height_0"):
                    expect = GOOD
                label, detail = f"visited:{name}", f"visited {describe_cloud(visited)}"
        request = self.types[target].Request(iteration=iteration, num_goid=num_goid, num_easy=num_easy,
                                             visited=visited)

        served_before = self.served if label == "repeat_of_the_served_request" else None

        def after(answer: Any) -> None:
            self.iteration = iteration
            self.served = cloud_to_goals(answer.goals)[0]
            self.served_counts = (num_goid, num_easy)

        return Case(target, label, expect, request,
                    f"request_goals iteration={iteration} (expected {self.iteration + 1}) num_goid={num_goid} "
                    f"num_easy={num_easy}; {detail or 'visited ' + describe_cloud(visited)}",
                    check=lambda answer: goals_problem(answer, iteration, num_goid + num_easy)
                    or repeat_problem(answer, served_before), after=after)

    def bad_paths(self, restore: bool) -> list[tuple[str, str, str, tuple[Path, ...]]]:
        """(label, path, expectation, files it must not create) of checkpoint requests outside the rules."""
        work, outside, root = self.work, self.outside, self.root
        paths = [
            ("empty", "", BAD, ()),
            ("dotdot_file", "../escape_dotdot.safetensors", BAD, (work / "escape_dotdot.safetensors",)),
            ("dotdot_through_subdir", "sub/../../escape_sub.safetensors", BAD, (work / "escape_sub.safetensors",)),
            ("dotdot_dir", "..", BAD, (work / "curriculum.safetensors",)),
            ("absolute_outside_file", str(outside / "escape_abs.safetensors"), BAD,
             (outside / "escape_abs.safetensors",)),
            ("absolute_outside_dir", str(outside), BAD, (outside / "curriculum.safetensors",)),
            ("sibling_with_root_prefix", f"{root}_sibling/escape.safetensors", BAD,
             (work / "checkpoints_sibling" / "escape.safetensors",)),
            ("symlink_dir_out", "link_out", BAD, (outside / "curriculum.safetensors",)),
            ("symlink_dir_out_file", "link_out/escape_link.safetensors", BAD, (outside / "escape_link.safetensors",)),
            ("symlink_file_out", "link_victim.safetensors", BAD, ()),
            ("symlink_loop", "loop.safetensors", BAD, ()),
            ("symlink_dev_null", "devnull.safetensors", BAD, ()),
            ("fifo", "fifo.safetensors", BAD, ()),
            ("not_safetensors", "notes.txt", BAD, ()),
            ("missing_dir", "no_such_dir/x.safetensors", BAD, ()),
            ("nul_byte", "nul\x00byte.safetensors", BAD, ()),
            ("name_5000_chars", "a" * 5000 + ".safetensors", BAD, ()),
            ("path_3000_levels", "/".join(["d"] * 3000), BAD, ()),
        ]
        if restore:
            paths += [("missing_file", "missing.safetensors", BAD, ()), ("etc_passwd", "/etc/passwd", BAD, ()),
                      ("proc_environ", "/proc/self/environ", BAD, ())]
            paths += [(f"planted:{p.stem}", p.name, BAD, ()) for p in sorted(root.glob("broken_*.safetensors"))]
        else:  # odd but inside the root: a save may go either way
            paths += [("unicode_name", "ünïcødé ∂.safetensors", ANY, ()),
                      ("newline_in_name", "line\nbreak.safetensors", ANY, ()),
                      ("dir_named_safetensors", "dir.safetensors", ANY, ()),
                      ("trailing_slash", "odd.safetensors/", ANY, ())]
        return paths

    def checkpoint_case(self, target: str, good: bool) -> Case:
        r = self.rng
        request_type = self.types[target].Request
        if good and self.saved and r.random() < 0.5:
            path = r.choice(sorted(self.saved))
            iteration, served = self.saved[path]

            def restored(answer: Any) -> None:
                self.iteration, self.served, self.served_counts = iteration, served, None

            return Case(target, "valid_restore", GOOD, request_type(path=path, restore=True), f"restore {path!r}",
                        check=lambda answer: None if answer.iteration == iteration else
                        f"restored iteration {answer.iteration}, saved {iteration}", after=restored)
        if good:
            path = r.choice([f"good_{r.randrange(4)}.safetensors", f"good_dir_{r.randrange(2)}", "."])
            state = (self.iteration, self.served)
            return Case(target, "valid_save", GOOD, request_type(path=path, iteration=self.iteration),
                        f"save {path!r}", after=lambda answer: self.saved.__setitem__(path, state))
        restore = r.random() < 0.5
        label, path, expect, escapes = r.choice(self.bad_paths(restore))
        return Case(target, f"{'restore' if restore else 'save'}:{label}", expect,
                    request_type(path=path, restore=restore, iteration=r.randrange(U32)),
                    f"{'restore' if restore else 'save'} path={path[:200]!r} (len {len(path)})", escapes=escapes)

    def parameter_case(self, target: str, good: bool) -> Case:
        r = self.rng
        prefix, service = target.rsplit("/", 1)
        node = next(n for n, p in PARAMETER_NODES.items() if p == prefix)
        known = self.known_names[node]
        request_type = self.types[target].Request
        count = r.choice([0, 1, 2, 3, 5]) if r.random() < 0.95 else r.randint(100, 1000)
        small = count > 10  # many names or parameters, each of them small: requests stay under a few MB
        names = [r.choice(known) if good or r.random() < 0.4 else odd_name(r, small) for _ in range(count)]
        detail = f"names {[n[:40] for n in names[:5]]}{'...' if len(names) > 5 else ''} ({len(names)})"
        if service == "get_parameters":
            return Case(target, "names" if not good else "known_names", GOOD, request_type(names=names), detail,
                        check=lambda a: read_problem(a.values, names, known, KNOWN_VALUES[node], "value"))
        if service == "get_parameter_types":
            return Case(target, "names", GOOD, request_type(names=names), detail,
                        check=lambda a: read_problem(a.types, names, known, {}, "type"))
        if service == "describe_parameters":
            return Case(target, "names", GOOD, request_type(names=names), detail,
                        check=lambda a: read_problem(a.descriptors, names, known, {}, "descriptor"))
        if service == "list_parameters":
            depth = r.choice([0, 1, 2, 2**64 - 1, r.randrange(2**64)])
            request = request_type(prefixes=names[:3], depth=depth)
            return Case(target, "prefixes", GOOD, request, f"prefixes {names[:3]} depth {depth}",
                        check=lambda a: None if set(a.result.names) <= set(known)
                        else f"listed undeclared names {sorted(set(a.result.names) - set(known))[:5]}")
        parameters = [ros.get_type("rcl_interfaces/msg/Parameter")(name=name, value=odd_value(r, small))
                      for name in names]
        detail = f"{detail}; values {[describe_value(p.value) for p in parameters[:3]]}"
        if service == "set_parameters":
            return Case(target, "set", BAD, request_type(parameters=parameters), detail,
                        check=lambda a: set_problem(a.results, len(parameters)))
        return Case(target, "set_atomically", BAD, request_type(parameters=parameters), detail,
                    check=lambda a: set_problem([a.result], 1))

    def policy_topic_case(self, target: str, good: bool) -> Case:
        r = self.rng
        name, expect, data = ("valid", GOOD, self.good_policy()) if good else self.policy_variant()
        dimension = ros.get_type("std_msgs/msg/MultiArrayDimension")
        layout = ros.get_type("std_msgs/msg/MultiArrayLayout")(
            dim=[dimension(label=r.choice(["safetensors v1", "safetensors v-1", odd_name(r)]),
                           size=r.randrange(U32), stride=r.randrange(U32)) for _ in range(r.randint(0, 3))],
            data_offset=r.randrange(U32))
        message = ros.get_type(TOPICS[target][0])(layout=layout, data=np.frombuffer(data, np.uint8))
        if r.random() < SAMPLE_SHARE:
            return self.sample_case(target, f"policy:{name}", expect, message)
        return Case(target, f"policy:{name}", expect, message, f"/learner/policy data {describe_policy(data)}")

    def sample_case(self, target: str, label: str, expect: str, message: Any) -> Case:
        """`message` as bytes another peer may send: another encoding of it, or bytes that do not decode."""
        r = self.rng
        kind = r.choice(SAMPLE_KINDS)
        instance = idl_instance(message, TOPICS[target][0])
        if kind == "xcdr2_le":
            data = instance.serialize(use_version_2=True)
        elif kind == "xcdr2_be":
            data = instance.serialize(use_version_2=True, endianness=Endianness.Big)
        elif kind == "xcdr1_be":
            data = instance.serialize(endianness=Endianness.Big)
        else:
            data = bytearray(ros.serialize(message))
            if kind == "not_utf8" and (hit := data.find(b"map")) >= 0:
                data[hit:hit + 3] = b"\xff\xfe\xfd"
            elif kind == "encapsulation":
                data[1] = r.choice([0x02, 0x03, 0x08, 0x09, 0x0A, 0x0B, 0x40])
            else:  # truncated
                data = data[:r.randrange(4, max(5, len(data) - 1))]
            data, expect = bytes(data), BAD
        return Case(target, f"sample:{kind}:{label}", expect, data, f"{target} {kind} sample of {len(data)} bytes")

    def reports_case(self, target: str, good: bool) -> Case:
        r = self.rng
        served = self.served if self.served is not None else goals_in_bounds(r, 4)
        rows = np.array([r.randrange(len(served)) for _ in range(r.randint(1, 12))])
        goals = served[rows]
        attributes = {"success": np.array([r.randint(0, 1) for _ in rows], np.float32),
                      "iteration": np.full(len(rows), self.iteration, np.float32),
                      "goal_index": rows.astype(np.float32)}
        label, expect = "valid", GOOD
        if not good and r.random() < 0.5:
            name, expect, cloud = self.goal_variant(len(rows))
            label, cloud = f"cloud:{name}", with_attributes(cloud, attributes)
        else:
            if not good:
                key, value = r.choice([("success", np.nan), ("success", 2.0), ("success", -1.0), ("iteration", np.nan),
                                       ("iteration", np.inf), ("iteration", -1.0), ("iteration", 1e30),
                                       ("iteration", 0.5), ("goal_index", np.nan), ("goal_index", -1.0),
                                       ("goal_index", 1e12), ("goal_index", 0.5), ("goal_index", np.inf),
                                       ("success", None), ("iteration", None)])
                if value is None:
                    attributes.pop(key)
                else:
                    attributes[key] = attributes[key].copy()
                    attributes[key][r.randrange(len(rows))] = value
                label, expect = f"{key}:{value}", BAD
            cloud = goals_to_cloud(goals, attributes=attributes)
        if r.random() < SAMPLE_SHARE:
            return self.sample_case(target, label, expect, cloud)
        return Case(target, label, expect, cloud, f"/curriculum/reports {describe_cloud(cloud)}")

    # -- the end --------------------------------------------------------------------------------------

    def stop(self) -> None:
        if hasattr(self, "client_node"):
            self.client_node.destroy_node()  # first: the curriculum lingers while a checkpoint client is there
        ros.shutdown()
        for node in self.nodes.values():
            node.stop()


# -- checks of good answers ---------------------------------------------------------------------------------


def collect_problem(answer: Any, num_samples: int) -> str | None:
    batch, outcomes = answer.batch, answer.outcomes
    rows = int(batch.num_steps) * int(batch.num_envs)
    if batch.num_envs != NUM_ENVS or rows < num_samples:
        return f"batch of {batch.num_steps} x {batch.num_envs} rows for {num_samples} samples"
    sizes = {"observations": rows * TASK.obs_dim, "actions": rows * TASK.act_dim, "rewards": rows,
             "achieved_goals": rows * TASK.goal_dim}
    for name, size in sizes.items():
        if len(getattr(batch, name)) != size:
            return f"batch.{name} has {len(getattr(batch, name))} values, expected {size}"
    if not np.all(np.isfinite(batch.observations)):
        return "batch.observations are not finite"
    episodes = len(outcomes.success)
    if len(outcomes.goals) != episodes * TASK.goal_dim or len(outcomes.lengths) != episodes:
        return f"outcomes of {episodes} episodes have {len(outcomes.goals)} goal values"
    return None


def evaluate_problem(answer: Any, count: int | None) -> str | None:
    success = np.asarray(answer.success)
    if count is not None and success.shape != (count,):
        return f"{success.size} success values for {count} goals"
    if not np.all((success >= 0) & (success <= 1)):
        return f"success values outside [0, 1]: {success[:5]}"
    return None


def repeat_problem(answer: Any, served: np.ndarray | None) -> str | None:
    """A repeated request must get the goals it got the first time (None: not a repeat)."""
    if served is None or np.array_equal(cloud_to_goals(answer.goals)[0], served):
        return None
    return "the repeated request got other goals than the first time"


def goals_problem(answer: Any, iteration: int, total: int) -> str | None:
    if answer.iteration != iteration:
        return f"answered iteration {answer.iteration} for {iteration}"
    goals, attributes = cloud_to_goals(answer.goals)
    if goals.shape != (total, TASK.goal_dim) or "source" not in attributes:
        return f"goals of shape {goals.shape} (fields {[f.name for f in answer.goals.fields]}) for {total} requested"
    if not np.all(np.isfinite(goals) & (goals >= LOW - 1e-5) & (goals <= HIGH + 1e-5)):
        return "served goals outside the goal space"
    return None


def read_problem(items: Any, names: list[str], known: list[str], values: dict[str, Any], what: str) -> str | None:
    """get_parameters / get_parameter_types / describe_parameters: one item per name, set only for declared ones."""
    items = list(items)
    if len(items) != len(names):
        return f"{len(items)} {what}s for {len(names)} names"
    for name, item in zip(names, items):
        kind = int(item) if what == "type" else int(item.type)
        if (kind != 0) != (name in known):
            return f"{what} of {name[:40]!r} has type {kind} (declared: {name in known})"
        if what == "descriptor" and name in known and not item.read_only:
            return f"{name!r} is described as writable"
        if what == "value" and name in values:
            value = item.integer_value if isinstance(values[name], int) else item.string_value
            if value != values[name]:
                return f"{name} reads {value!r}, started with {values[name]!r}"
    return None


def set_problem(results: Any, count: int) -> str | None:
    results = list(results)
    if len(results) != count:
        return f"{len(results)} results for {count} parameters"
    for result in results:
        if result.successful:
            return "a parameter set was accepted (the nodes read their parameters once)"
        problem = text_problem(str(result.reason))
        if problem:
            return f"reason: {problem}"
    return None


def odd_name(r: random.Random, small: bool = False) -> str:
    return r.choice(["", "no_such_parameter", "x" * r.randint(10, 100 if small else 20000), "ünïcødé/∂", "a.b.c",
                     "\x00", "../num_envs", " num_envs", "num_envs ", "NUM_ENVS", "use_sim_time", "qos_overrides./x",
                     "name\nwith newline", "%s%n{0}", "*"])


def odd_value(r: random.Random, small: bool = False) -> Any:
    """An rcl_interfaces/ParameterValue with a random type code (0..255) and hostile contents."""
    value = ros.get_type("rcl_interfaces/msg/ParameterValue")(type=r.choice([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 255]))
    value.bool_value = r.random() < 0.5
    value.integer_value = r.choice([0, -1, 2**63 - 1, -(2**63), 4])
    value.double_value = r.choice([float("nan"), float("inf"), -float("inf"), 1e308, -0.0, 5e-324])
    value.string_value = r.choice(["", "x" * (100 if small else 100_000), "\x00", "ü", "[1, 2"])
    size = r.choice([0, 1, 10] if small else [0, 1, 10, 10_000])
    value.byte_array_value = np.frombuffer(r.randbytes(size), np.uint8)
    value.bool_array_value = np.ones(size, bool)
    value.integer_array_value = np.full(size, r.choice([0, 2**63 - 1, -(2**63)]), np.int64)
    value.double_array_value = np.full(size, r.choice([float("nan"), float("inf"), 1e308]))
    value.string_array_value = ["s" * r.randint(0, 100) for _ in range(min(size, 100))]
    return value


def describe_value(value: Any) -> str:
    return (f"type {value.type} int {value.integer_value} double {value.double_value} string "
            f"{len(value.string_value)} chars arrays {len(value.double_array_value)}")


# -- the run --------------------------------------------------------------------------------------------------


def summary(fuzzer: Fuzzer, elapsed: float, fuzzing: float, stopped_by: str) -> dict:
    """The counts of the run (`elapsed` seconds in all, `fuzzing` of them after start-up) and its findings."""
    tracebacks, exceptions = {}, {}
    for name, node in fuzzer.nodes.items():
        tracebacks[name], exceptions[name] = traceback_summary(node.lines())
    per_service = {name: {key: round(value, 2) if key == "seconds" else value for key, value in stats.items()}
                   for name, stats in fuzzer.stats.items()}
    total = Counter()
    for stats in fuzzer.stats.values():
        total.update(stats)
    return {
        "requests": total["sent"], "seconds": round(elapsed, 1), "fuzzing_seconds": round(fuzzing, 1),
        "rate_per_s": round(total["sent"] / max(fuzzing, 1e-9), 2),
        "stopped_by": stopped_by, "seed": fuzzer.args.seed, "domain": fuzzer.args.domain,
        "refused_bad": total["refused_bad"], "ok_good": total["ok_good"], "ok_bad": total["ok_bad"],
        "refused_good": total["refused_good"], "either": total["either"],
        "crashes": total["crashes"], "hangs": total["hangs"], "wrong_answers": total["wrong"],
        "samples_refused_by_dds": total["dds_refused"],
        "unhandled": total["unhandled"], "tracebacks": sum(tracebacks.values()),
        "tracebacks_per_node": tracebacks, "traceback_exceptions": exceptions,
        "node_starts": {name: len(node.logs) for name, node in fuzzer.nodes.items()},
        "retired": sorted(f"{target} {label}" for target, label in fuzzer.retired),
        "per_service": per_service,
        "findings": sorted(fuzzer.findings.values(), key=lambda f: (f["kind"], f["target"], -f["count"])),
    }


def print_summary(result: dict) -> None:
    columns = ["sent", "bad", "refused_bad", "good", "ok_good", "either", "wrong", "unhandled", "hangs", "crashes"]
    print(f"\n{'target':42}" + "".join(f"{c:>12}" for c in columns) + f"{'ms/request':>12}")
    for name, stats in result["per_service"].items():
        ms = 1000 * stats.get("seconds", 0.0) / max(1, stats.get("sent", 0))
        print(f"{name:42}" + "".join(f"{stats.get(c, 0):>12}" for c in columns) + f"{ms:>12.1f}")
    print(f"\n{result['requests']} requests in {result['fuzzing_seconds']} s after a start-up "
          f"({result['seconds']} s in all; {result['rate_per_s']}/s, stopped by "
          f"{result['stopped_by']}): bad refused {result['refused_bad']}, good answered {result['ok_good']}, "
          f"crashes {result['crashes']}, hangs {result['hangs']}, wrong answers {result['wrong_answers']} "
          f"(unhandled exceptions {result['unhandled']}), tracebacks in node logs {result['tracebacks']} "
          f"{result['tracebacks_per_node']}, node starts {result['node_starts']}")
    if result["retired"]:
        print(f"  retired after {RETIRE_AFTER} crashes or hangs: {', '.join(result['retired'])}")
    for node, lines in result["traceback_exceptions"].items():
        for line in lines:
            print(f"  {node} traceback: {line}")
    for finding in result["findings"]:
        print(f"  {finding['kind']} x{finding['count']}: {finding['target']} {finding['case']}: {finding['what']}\n"
              f"      request: {finding['request']}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=10_000, help="requests and topic messages to send")
    parser.add_argument("--seconds", type=float, default=600.0, help="hard limit on the whole run")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random choices")
    parser.add_argument("--domain", type=int, default=DEFAULT_DOMAIN, help="DDS domain id (loopback only)")
    parser.add_argument("--call-timeout", type=float, default=10.0, help="seconds a live node has to reply")
    parser.add_argument("--keep-crashers", action="store_true",
                        help=f"go on sending a case that crashed or hung a node {RETIRE_AFTER} times")
    parser.add_argument("--json", type=Path, help="write the counts and findings here")
    parser.add_argument("--keep", type=Path, help="keep the logs and checkpoint root in this directory")
    args = parser.parse_args(argv)
    start = time.monotonic()
    deadline = start + args.seconds
    os.environ.update(ros.loopback_env(args.domain))
    work = args.keep.resolve() if args.keep else Path(tempfile.mkdtemp(prefix="fuzz_services_"))
    work.mkdir(parents=True, exist_ok=True)
    fuzzer = Fuzzer(args, work)
    done, stopped_by = 0, "requests"
    fuzz_start = time.monotonic()
    try:
        fuzzer.start(deadline)
        print(f"fuzz_services: graph up in {time.monotonic() - start:.1f} s (domain {args.domain}, work {work}); "
              f"sending {args.requests} requests", flush=True)
        fuzz_start = last_print = time.monotonic()
        for index in range(args.requests):
            if time.monotonic() > deadline:
                stopped_by = "seconds"
                break
            fuzzer.run(fuzzer.next_case(index))
            fuzzer.check_alive()
            done += 1
            now = time.monotonic()
            if now - last_print >= PROGRESS_EVERY_S:
                last_print = now
                rate = done / (now - fuzz_start)
                total = Counter()
                for stats in fuzzer.stats.values():
                    total.update(stats)
                eta = min((args.requests - done) / rate, deadline - now)
                print(f"fuzz_services: {done}/{args.requests} requests, {rate:.1f}/s, ETA {eta:.0f} s; crashes "
                      f"{total['crashes']}, hangs {total['hangs']}, wrong answers {total['wrong']}", flush=True)
        fuzzer.check_alive()
    except GraphDown as error:  # a restart cut short by the deadline is the deadline
        stopped_by = "seconds" if time.monotonic() > deadline else f"a node did not come back: {error}"
    finally:
        fuzzer.stop()
    result = summary(fuzzer, time.monotonic() - start, time.monotonic() - fuzz_start, stopped_by)
    result["work"] = str(work) if args.keep else None
    print_summary(result)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    failures = result["crashes"] + result["hangs"] + result["wrong_answers"]
    return 0 if failures == 0 and stopped_by in ("requests", "seconds") else 1


if __name__ == "__main__":
    sys.exit(main())
