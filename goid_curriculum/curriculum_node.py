"""curriculum_node: the GOID curriculum on the ROS graph (docs/design.md §3), a thin shell around `Curriculum`.

- service `/curriculum/request_goals` (RequestGoals): closes iteration i - 1 (labels it from the
  episode reports, or from `/sim/evaluate` rollouts with `labeling: rollouts`; updates the buffers;
  every `coverage_every` iterations evaluates coverage), publishes, then serves iteration i's goals.
  At iteration 1 a non-empty `visited` cloud bootstraps the buffers (appendix A: subsample, label
  with `/sim/evaluate` rollouts of the current policy, fill).
- subscription `/curriculum/reports` (PointCloud2: goal dims, success, iteration; reliable, keep_all).
- service `/curriculum/checkpoint` (Checkpoint): save / restore the whole curriculum state.
- latched topics (transient_local, depth 1): `/curriculum/goals` (goal dims, source, iteration),
  `/curriculum/labels` (goal dims, success, label), `/curriculum/goid_buffer`,
  `/curriculum/easy_buffer`, `/curriculum/markers` (green easy / blue GOID / red hard, frame map),
  `/curriculum/coverage_map` (goal dims, success); `/curriculum/stats` (DiagnosticArray, default QoS).

Bad input gets ok=false (services) or a logged warning (reports) with a one-line reason; the
curriculum's state stays untouched. Reports that arrive after their iteration was closed are dropped
with a warning (and counted in the stats as `reports/rejected`).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import os
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from safetensors import SafetensorError

from goid_curriculum import ros
from goid_curriculum.common.diagnostics import DIAGNOSTIC_ARRAY, diagnostic_array
from goid_curriculum.common.parameter_fields import non_negative, parameter, positive
from goid_curriculum.common.pointcloud import cloud_to_goals, goals_to_cloud
from goid_curriculum.common.tasks import TASKS, make_task
from goid_curriculum.curriculum import (
    LABEL_EASY,
    LABEL_GOID,
    LABEL_HARD,
    MAX_GOALS_PER_REQUEST,
    MAX_REPORTS_PER_ITERATION,
    Curriculum,
    CurriculumConfig,
    CurriculumInputError,
    GoalSpace,
    coverage,
)
from goid_curriculum.ros.shell import declare_all, parameter_parser, run_node_main

NODE_NAME = "curriculum"
FRAME_ID = "map"
CHECKPOINT_FILE = "curriculum.safetensors"
# RGBA of the label markers: easy green, GOID blue, hard red.
MARKER_COLORS = {LABEL_EASY: (0.1, 0.8, 0.1), LABEL_GOID: (0.1, 0.3, 1.0), LABEL_HARD: (0.9, 0.1, 0.1)}
MARKER_NAMESPACES = {LABEL_EASY: "easy", LABEL_GOID: "goid", LABEL_HARD: "hard"}


@dataclass(frozen=True)
class CurriculumParameters(CurriculumConfig):
    """The node's parameters: the pure curriculum's config (appendix A defaults) plus the node's own."""

    env: str = parameter(
        "point_mass_multipath",
        f"task whose goal space to use: {', '.join(sorted(TASKS))}",
        lambda v: v in TASKS or f"unknown env; known: {', '.join(sorted(TASKS))}",
    )
    coverage_every: int = parameter(
        5, "evaluate coverage after every this many iterations; 0: never", non_negative
    )
    sim_namespace: str = parameter(
        "/sim",
        "namespace of the sim node whose evaluate service labels goals",
        lambda v: v.startswith("/") or "must be an absolute namespace",
    )
    sim_namespaces: tuple[str, ...] = parameter(
        (), "sim nodes whose evaluate service labels goals and measures coverage, tried in order (one that "
            "is gone or fails is skipped); empty: sim_namespace alone",
        lambda v: all(ns.startswith("/") for ns in v) or "every namespace must be absolute (start with /)")
    evaluate_timeout: float = parameter(600.0, "seconds to wait for one /sim/evaluate call", positive)
    checkpoint_dir: str = parameter("", "the only directory /curriculum/checkpoint may write or read in (the "
                                        "learner's checkpoint_dir); empty: checkpoints are refused")
    max_goals: int = parameter(
        MAX_GOALS_PER_REQUEST,
        "largest num_goid + num_easy a request may ask for",
        lambda v: 1 <= v <= MAX_GOALS_PER_REQUEST or f"must be in 1..{MAX_GOALS_PER_REQUEST}",
    )

    @classmethod
    def declare(cls, node: ros.Node) -> CurriculumParameters:
        """Declare every parameter on `node` (overrides applied) and read them into the dataclass."""
        return declare_all(cls, node)

    def curriculum_config(self) -> CurriculumConfig:
        """The pure curriculum's config: these parameters less the node's own."""
        return CurriculumConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(CurriculumConfig)})


MAX_COVERAGE_GOALS = 100_000  # a coverage grid this large already takes minutes of rollouts per measurement
ON_POLICY_GOALS = 300  # uniform feasible goals the on-policy collect's episodes draw from
SEEN_REPORTS = 10_000  # report digests kept to drop repeats: far more than one iteration's collects


UNIFORM_FEASIBLE_MIN_SHARE = 0.01  # below this share of feasible goals, rejection sampling cannot fill a request


def check_uniform_feasible(task: Any, generator: str, feasible_only: bool) -> None:
    """ParameterError when `uniform` is to draw only feasible goals from a goal box that holds almost none."""
    if generator != "uniform" or not feasible_only:
        return
    low, high = np.asarray(task.goal_low), np.asarray(task.goal_high)
    draws = np.random.default_rng(0).uniform(low, high, size=(20_000, len(low)))
    share = float(np.mean(task.is_feasible(draws)))
    if share < UNIFORM_FEASIBLE_MIN_SHARE:
        raise ros.ParameterError(f"parameter 'uniform_feasible_only' = true: only {100 * share:.3g} % of "
                                 f"{task.name}'s goal box is feasible, too few to draw feasible goals uniformly; "
                                 "set it false (uniform over the whole goal box, GoalGAN's baseline)")


def check_coverage_spacing(task: Any, spacing: float) -> None:
    """ParameterError when the coverage grid of `spacing` over the task's goal bounds would be too large.

    Counted from the bounds before any array is made (1e-9 m would have asked for 52 GiB).
    """
    count = float(np.prod(task.coverage_axis_counts(spacing)))
    if count > MAX_COVERAGE_GOALS:
        low, high = task.sampling_box()
        smallest = float(np.max(high - low)) / MAX_COVERAGE_GOALS ** (1 / len(task.goal_low))
        raise ros.ParameterError(f"parameter 'coverage_spacing' = {spacing:g} makes a coverage grid of about "
                                 f"{count:.3g} goals over {task.name}'s goal space; at most {MAX_COVERAGE_GOALS:,} "
                                 f"(a spacing of at least {smallest:.3g} m)")


class EvaluateError(RuntimeError):
    """/sim/evaluate did not give success values (absent, timed out, or ok=false)."""


def stored_float(text: str) -> float:
    """A float written with repr(); NaN for anything else (an older or hand-edited checkpoint)."""
    try:
        return float(text)
    except ValueError:
        return float("nan")


class CurriculumNode(ros.Node):
    """The curriculum node: owns one `Curriculum` and serves goal requests with it."""

    def __init__(
        self,
        name: str = NODE_NAME,
        namespace: str | None = None,
        cli_args: list[str] | None = None,
        parameter_overrides: dict[str, Any] | None = None,
    ):
        super().__init__(
            name, namespace=namespace, cli_args=cli_args, parameter_overrides=parameter_overrides
        )
        try:
            self.params = CurriculumParameters.declare(self)  # CurriculumConfig checks how the values combine
            self.task = make_task(self.params.env)
            check_coverage_spacing(self.task, self.params.coverage_spacing)
            check_uniform_feasible(self.task, self.params.generator, self.params.uniform_feasible_only)
        except Exception:
            super().destroy_node()  # a bad parameter must not leave a half-built node in the graph
            raise
        self.space = GoalSpace(self.task.goal_low, self.task.goal_high, self.task.success_radius)
        self.curriculum = Curriculum(self.params.curriculum_config(), self.space, self.task.is_feasible)
        self.coverage_grid = self.task.coverage_grid(self.params.coverage_spacing)
        self.last_coverage = float("nan")
        self.rejected_reports = 0
        self.duplicate_reports = 0
        self.seen_reports: dict[bytes, None] = {}  # digests of the last SEEN_REPORTS reports, oldest first
        # (iteration, num_goid, num_easy) of the last request served: the one request that may come again.
        self.last_request: tuple[int, int, int] | None = None
        self.evaluate_calls = 0
        self.lock = threading.Lock()  # the curriculum is touched by the request and report callbacks

        cloud_type = ros.get_type("sensor_msgs/msg/PointCloud2")
        self.marker_type = ros.get_type("visualization_msgs/msg/Marker")
        self.marker_array_type = ros.get_type("visualization_msgs/msg/MarkerArray")
        self.point_type = ros.get_type("geometry_msgs/msg/Point")
        self.color_type = ros.get_type("std_msgs/msg/ColorRGBA")
        self.evaluate_type = ros.get_type("goid_interfaces/srv/Evaluate")

        self.goals_pub = self.create_publisher(cloud_type, "/curriculum/goals", ros.qos.LATCHED)
        self.labels_pub = self.create_publisher(cloud_type, "/curriculum/labels", ros.qos.LATCHED)
        self.goid_buffer_pub = self.create_publisher(cloud_type, "/curriculum/goid_buffer", ros.qos.LATCHED)
        self.easy_buffer_pub = self.create_publisher(cloud_type, "/curriculum/easy_buffer", ros.qos.LATCHED)
        self.coverage_pub = self.create_publisher(cloud_type, "/curriculum/coverage_map", ros.qos.LATCHED)
        self.markers_pub = self.create_publisher(
            self.marker_array_type, "/curriculum/markers", ros.qos.LATCHED
        )
        self.stats_pub = self.create_publisher(
            ros.get_type(DIAGNOSTIC_ARRAY), "/curriculum/stats", ros.qos.DEFAULT
        )
        reports_qos = ros.QoSProfile(
            depth=1, reliability=ros.ReliabilityPolicy.RELIABLE, history=ros.HistoryPolicy.KEEP_ALL
        )
        self.create_subscription(cloud_type, "/curriculum/reports", self.on_reports, reports_qos)
        namespaces = self.params.sim_namespaces or (self.params.sim_namespace,)
        self.evaluate_clients = {f"{ns.rstrip('/')}/evaluate": self.create_client(self.evaluate_type,
                                                                                  f"{ns.rstrip('/')}/evaluate")
                                 for ns in namespaces}
        # GoalGAN's add_on_policy: the latest policy's visited states toward uniform goals, by a sim's collect.
        self.latest_policy: bytes | None = None
        self.collect_clients: dict[str, Any] = {}
        if getattr(self.curriculum.generator, "on_policy_steps", 0):
            self.collect_type = ros.get_type("goid_interfaces/srv/Collect")
            self.collect_clients = {f"{ns.rstrip('/')}/collect": self.create_client(self.collect_type,
                                                                                    f"{ns.rstrip('/')}/collect")
                                    for ns in namespaces}
            self.create_subscription(ros.get_type("std_msgs/msg/UInt8MultiArray"), "/learner/policy",
                                     self.on_policy, ros.qos.LATCHED)
        self.create_service(
            ros.get_type("goid_interfaces/srv/RequestGoals"),
            "/curriculum/request_goals",
            self.on_request_goals,
        )
        self.checkpoint_service = self.create_service(
            ros.get_type("goid_interfaces/srv/Checkpoint"), "/curriculum/checkpoint", self.on_checkpoint
        )
        self.get_logger().info(
            f"{self.task.name}: generator {self.params.generator}, labeling {self.params.labeling}, "
            f"min_distance {self.curriculum.min_distance:g}, coverage grid {len(self.coverage_grid)} goals"
        )

    # -- callbacks ---------------------------------------------------------------------------------

    def on_reports(self, msg: Any) -> None:
        """Episode outcomes: goal dims, success, iteration; bad or late ones are logged and dropped."""
        try:
            goals, attributes = cloud_to_goals(msg)
            if "success" not in attributes or "iteration" not in attributes:
                raise CurriculumInputError("reports need success and iteration fields")
            iterations = attributes["iteration"]
            if not np.all(np.isfinite(iterations)):
                raise CurriculumInputError("report iteration values are not finite")
            if len(goals) and goals.shape[1] != self.space.goal_dim:
                raise CurriculumInputError(f"report goals have {goals.shape[1]} dimensions, {self.task.name} has "
                                           f"{self.space.goal_dim}")
        except (ValueError, CurriculumInputError) as error:
            self.rejected_reports += 1
            self.get_logger().warning(f"/curriculum/reports: {error}")
            return
        # The same report twice (a replayed bag, a peer that repeats itself) counts once.
        digest = hashlib.sha1(f"{msg.header.stamp.sec}.{msg.header.stamp.nanosec}".encode()
                              + bytes(msg.data)).digest()
        with self.lock:
            if digest in self.seen_reports:
                self.duplicate_reports += len(goals)
                return
            self.seen_reports[digest] = None
            while len(self.seen_reports) > SEEN_REPORTS:
                self.seen_reports.pop(next(iter(self.seen_reports)))
            for iteration in np.unique(iterations):
                rows = iterations == iteration
                if iteration == 0:
                    # Iteration 0 is the learner's bootstrap collect: its visited states come in the
                    # request for iteration 1, and its outcomes label nothing.
                    continue
                try:
                    indices = attributes["goal_index"][rows] if "goal_index" in attributes else None
                    recorded = self.curriculum.add_reports(int(iteration), goals[rows], attributes["success"][rows],
                                                           indices, drop_unserved=True)
                except CurriculumInputError as error:
                    self.rejected_reports += int(rows.sum())
                    self.get_logger().warning(f"/curriculum/reports: {error}")
                    continue
                if recorded < rows.sum():
                    self.rejected_reports += int(rows.sum()) - recorded
                    self.get_logger().warning(
                        f"/curriculum/reports: {int(rows.sum()) - recorded} of {int(rows.sum())} episodes of "
                        f"iteration {int(iteration)} dropped (goals not served, or past the "
                        f"{MAX_REPORTS_PER_ITERATION:,} episodes an iteration keeps)")

    def on_request_goals(self, request: Any, response: Any) -> Any:
        """Close the previous iteration, publish, and serve this iteration's goals.

        The request just served, asked again with the same counts (a retry after a lost reply or a
        timeout), gets the same goals back; any other iteration than the next is refused.
        """
        iteration = int(request.iteration)
        response.iteration = iteration
        num_goid, num_easy = int(request.num_goid), int(request.num_easy)
        try:
            if not 1 <= num_goid + num_easy <= self.params.max_goals:
                raise CurriculumInputError(
                    f"num_goid {num_goid} + num_easy {num_easy} must be in 1..{self.params.max_goals}"
                )
            visited = self.cloud_goals(request.visited, "visited")
            with self.lock:
                closing = self.curriculum.iteration
                # The same request again (its reply was lost, or came after the learner's timeout):
                # the same goals, nothing closed or published twice.
                repeat = (iteration, num_goid, num_easy) == self.last_request
                if repeat:
                    goals, source = self.curriculum.served
                elif iteration != closing + 1:
                    raise CurriculumInputError(f"iteration {iteration} requested, expected {closing + 1}")
                else:
                    if iteration == 1 and len(visited) and not self.curriculum.bootstrapped:
                        self.curriculum.bootstrap(visited, self.evaluate_success)
                    measures = self.params.labeling == "rollouts" or self.curriculum.generator.measures_success
                    success_of = self.evaluate_success if measures else None
                    on_policy = self.on_policy_states if self.collect_clients else None
                    goals, source = self.curriculum.request_goals(
                        iteration, num_goid, num_easy, visited if len(visited) else None, success_of, on_policy
                    )
                    self.last_request = (iteration, num_goid, num_easy)
        except (CurriculumInputError, EvaluateError) as error:
            reason = f"request_goals: {str(error).splitlines()[0]}"
            self.get_logger().warning(reason)
            response.ok, response.error = False, reason
            return response
        if not repeat:
            # Closing 0 (at iteration 1's request) measures the initial policy: the curves start there.
            if self.params.coverage_every and closing % self.params.coverage_every == 0:
                self.evaluate_coverage(closing)
            self.publish_state(iteration, goals, source)
        response.goals = self.goals_cloud(goals, source=source, iteration=np.full(len(goals), iteration))
        response.ok, response.error = True, ""
        return response

    def checkpoint_file(self, requested: str) -> str:
        """The file a checkpoint request may touch, inside `checkpoint_dir`; CurriculumInputError otherwise.

        A directory gets our file name; any other path must be a `.safetensors` file in an existing
        directory. Relative paths are taken under the root; symlinks are followed before the check, so
        nothing outside the root (a peer's `../`, an absolute path, a link) is ever written.
        """
        if not self.params.checkpoint_dir:
            raise CurriculumInputError("checkpoint_dir is not set; start the curriculum with "
                                       "-p checkpoint_dir:=<the learner's checkpoint_dir>")
        if not requested:
            raise CurriculumInputError("empty path")
        if "\x00" in requested:
            raise CurriculumInputError(f"path {requested!r} holds a NUL byte")
        if any(len(part.encode()) > 255 for part in requested.split("/")):
            raise CurriculumInputError(f"path {requested[:40]!r}… has a name longer than 255 bytes")
        root = os.path.realpath(self.params.checkpoint_dir)
        target = os.path.realpath(os.path.join(root, requested))
        if os.path.commonpath([root, target]) != root:
            raise CurriculumInputError(f"path {requested!r} is outside checkpoint_dir {self.params.checkpoint_dir}")
        if os.path.isdir(target):
            target = os.path.join(target, CHECKPOINT_FILE)
        elif not target.endswith(".safetensors") or not os.path.isdir(os.path.dirname(target)):
            raise CurriculumInputError(f"path {requested!r} is neither a directory nor a .safetensors file in one")
        if os.path.lexists(target) and not os.path.isfile(target):
            raise CurriculumInputError(f"path {requested!r}: {target} exists and is not a regular file")
        return target

    def on_checkpoint(self, request: Any, response: Any) -> Any:
        """Save (restore=false) or restore the curriculum state at `path`, inside `checkpoint_dir`."""
        try:
            path = self.checkpoint_file(str(request.path))
            with self.lock:
                if request.restore:
                    extra = self.curriculum.load_checkpoint(path)
                    self.last_request = None
                    response.iteration = int(extra.get("iteration", self.curriculum.iteration))
                    # The last measured coverage, so a resumed run's stats and progress show it at once.
                    self.last_coverage = stored_float(extra.get("coverage", "nan"))
                else:
                    self.curriculum.save_checkpoint(
                        path, extra_metadata={"iteration": str(int(request.iteration)),
                                              "coverage": repr(self.last_coverage)}
                    )
                    response.iteration = int(request.iteration)
        except (CurriculumInputError, OSError, SafetensorError) as error:  # SafetensorError: its I/O failures
            reason = f"checkpoint: {str(error).splitlines()[0]}"
            self.get_logger().warning(reason)
            response.ok, response.error = False, reason
            return response
        self.get_logger().info(f"checkpoint {'restored from' if request.restore else 'saved to'} {path}")
        if request.restore:
            goals, source = self.curriculum.served
            self.publish_state(self.curriculum.iteration, goals, source)
        response.ok, response.error = True, ""
        return response

    # -- the sim -----------------------------------------------------------------------------------

    def evaluate_success(self, goals: np.ndarray, rollouts: int | None = None) -> np.ndarray:
        """Success per goal from the first sim whose /evaluate answers; EvaluateError naming every failure.

        A sim that is gone, leaves during the call, times out or refuses is skipped for the next one,
        so coverage and rollout labels survive the loss of any sim.
        """
        rollouts = self.params.rollouts_per_goal if rollouts is None else rollouts
        # A seed per call, not from the curriculum's RNG: a failed call must leave its state as it was.
        self.evaluate_calls += 1
        request = self.evaluate_type.Request(
            goals=self.goals_cloud(goals),
            rollouts_per_goal=rollouts,
            seed=(self.params.seed * 1_000_003 + self.evaluate_calls) % 2**32,
        )
        failures = []
        for name, client in self.evaluate_clients.items():
            try:
                success = self.evaluate_with(name, client, request)
            except EvaluateError as error:
                failures.append(str(error))
                continue
            if success.shape == (len(goals),):
                return success
            failures.append(f"{name} returned {success.size} values for {len(goals)} goals")
        raise EvaluateError("; ".join(failures))

    def on_policy(self, msg: Any) -> None:
        """Keep the latest /learner/policy: GoalGAN's on-policy states are that policy's."""
        self.latest_policy = bytes(msg.data)

    def on_policy_states(self, steps: int) -> np.ndarray:
        """States the latest policy visits in `steps` steps toward uniform feasible goals (one sim's collect).

        Reports of this collect carry iteration 0, which labels nothing. With no policy or no sim that
        answers, no states (a warning): the replay then grows from the GOID goals alone that iteration.
        """
        if self.latest_policy is None:
            self.get_logger().warning("on-policy states: no /learner/policy received yet; none this iteration")
            return np.zeros((0, self.curriculum.goal_dim))
        goals = self.curriculum.uniform_goals(ON_POLICY_GOALS)
        self.evaluate_calls += 1
        request = self.collect_type.Request(policy=np.frombuffer(self.latest_policy, np.uint8), iteration=0,
                                            goals=self.goals_cloud(goals), num_samples=int(steps),
                                            seed=(self.params.seed * 1_000_003 + self.evaluate_calls) % 2**32)
        failures = []
        for name, client in self.collect_clients.items():
            if not client.wait_for_service(timeout_sec=5.0):
                failures.append(f"{name} is not available")
                continue
            try:
                response = client.call(request, timeout_sec=self.params.evaluate_timeout)
            except ros.ServiceTimeout as error:
                failures.append(f"{name}: {error}")
                continue
            if not response.ok:
                failures.append(f"{name} refused: {response.error}")
                continue
            states = np.asarray(response.batch.achieved_goals, dtype=np.float64)
            return states.reshape(-1, self.curriculum.goal_dim)
        self.get_logger().warning(f"on-policy states: {'; '.join(failures)}; none this iteration")
        return np.zeros((0, self.curriculum.goal_dim))

    def evaluate_with(self, name: str, client: Any, request: Any) -> np.ndarray:
        """One sim's answer, or EvaluateError (not there, gone during the call, timed out, refused)."""
        if not client.wait_for_service(timeout_sec=5.0 if len(self.evaluate_clients) == 1 else 1.0):
            raise EvaluateError(f"{name} is not available")
        try:
            response = client.call(request, timeout_sec=self.params.evaluate_timeout)
        except ros.ServiceTimeout as error:
            raise EvaluateError(f"{name}: {error}") from None
        if not response.ok:
            raise EvaluateError(f"{name} refused: {response.error}")
        return np.asarray(response.success, dtype=np.float64)

    def evaluate_coverage(self, iteration: int) -> None:
        """Coverage over the env's grid (coverage_rollouts each); publish the map; warn on failure."""
        try:
            success = self.evaluate_success(self.coverage_grid, self.params.coverage_rollouts)
            self.last_coverage = coverage(np.clip(success, 0.0, 1.0))
        except (EvaluateError, ValueError) as error:
            self.get_logger().warning(f"coverage after iteration {iteration}: {error}")
            return
        self.coverage_pub.publish(
            self.goals_cloud(self.coverage_grid, display=True, success=success,
                             iteration=np.full(len(success), iteration))
        )
        self.get_logger().info(f"coverage after iteration {iteration}: {self.last_coverage:.3f}")

    # -- publishing --------------------------------------------------------------------------------

    def publish_state(self, iteration: int, goals: np.ndarray, source: np.ndarray) -> None:
        """Labels, both buffers, markers, served goals and stats."""
        labelled, success, labels = self.curriculum.last_labeling
        # The labeling closed iteration - 1 (0: the bootstrap); plots read the iteration from the cloud.
        closed = np.full(len(labelled), iteration - 1)
        self.labels_pub.publish(self.goals_cloud(labelled, display=True, success=success, label=labels,
                                                 iteration=closed))
        for publisher, buffer in ((self.goid_buffer_pub, self.curriculum.goid_goals),
                                  (self.easy_buffer_pub, self.curriculum.easy_goals)):
            publisher.publish(self.goals_cloud(buffer, display=True, iteration=np.full(len(buffer), iteration - 1)))
        self.markers_pub.publish(self.markers(labelled, labels))
        self.goals_pub.publish(
            self.goals_cloud(goals, display=True, source=source, iteration=np.full(len(goals), iteration))
        )
        self.stats_pub.publish(self.stats_message())

    def goals_cloud(self, goals: np.ndarray, display: bool = False, **attributes: np.ndarray) -> Any:
        """A PointCloud2 of goals with float32 attribute fields, frame map, stamped now.

        display: a topic for viewers, whose 2-D goals get RViz's display height (`pointcloud.goals_to_cloud`).
        """
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, self.space.goal_dim)
        return goals_to_cloud(goals, attributes=attributes, frame_id=FRAME_ID, stamp=time.time_ns(),
                              display_z=display)

    def cloud_goals(self, cloud: Any, what: str) -> np.ndarray:
        """(N, goal_dim) goals of a cloud (empty allowed), or CurriculumInputError."""
        if int(cloud.width) * int(cloud.height) == 0:
            return np.zeros((0, self.space.goal_dim))
        try:
            goals, _ = cloud_to_goals(cloud)
        except ValueError as error:
            raise CurriculumInputError(f"{what}: {error}") from None
        if goals.shape[1] != self.space.goal_dim:
            raise CurriculumInputError(
                f"{what} goals have {goals.shape[1]} dimensions, {self.task.name} has {self.space.goal_dim}"
            )
        if not np.all(np.isfinite(goals)):
            raise CurriculumInputError(f"{what} goals contain NaN or infinite values")
        return goals.astype(np.float64)

    def markers(self, goals: np.ndarray, labels: np.ndarray) -> Any:
        """One SPHERE_LIST marker per label (easy green, GOID blue, hard red), frame map."""
        now = time.time_ns()
        markers = []
        for index, (label, namespace) in enumerate(MARKER_NAMESPACES.items()):
            marker = self.marker_type(
                ns=namespace, id=index, type=self.marker_type.SPHERE_LIST, action=self.marker_type.ADD
            )
            marker.header.frame_id = FRAME_ID
            marker.header.stamp.sec, marker.header.stamp.nanosec = divmod(now, 1_000_000_000)
            marker.pose.orientation.w = 1.0
            size = 2 * self.space.success_radius / 3
            marker.scale.x = marker.scale.y = marker.scale.z = size
            red, green, blue = MARKER_COLORS[label]
            marker.color = self.color_type(r=red, g=green, b=blue, a=0.8)
            marker.points = [
                self.point_type(
                    x=float(g[0]), y=float(g[1]) if len(g) > 1 else 0.0, z=float(g[2]) if len(g) > 2 else 0.0
                )
                for g in goals[labels == label]
            ]
            markers.append(marker)
        return self.marker_array_type(markers=markers)

    def stats_message(self) -> Any:
        """/curriculum/stats: one DiagnosticStatus "curriculum" with every stat as a key/value."""
        stats = self.curriculum.stats()
        stats["coverage"] = self.last_coverage
        stats["reports/rejected"] = float(self.rejected_reports)
        stats["reports/duplicates"] = float(self.duplicate_reports)
        values = {key: f"{value:g}" for key, value in stats.items()}
        values.update(generator=self.params.generator, env_revision=self.task.revision)
        return diagnostic_array("curriculum", f"iteration {int(stats['iteration'])}", self.task.name, values)


def build_parser() -> argparse.ArgumentParser:
    """`curriculum_node --help`: every parameter as a flag, with its default and description."""
    return parameter_parser(
        CurriculumParameters, "curriculum_node",
        "GOID curriculum node of goid_curriculum: /curriculum/request_goals, /curriculum/checkpoint, "
        "/curriculum/reports in; goals, labels, buffers, markers, coverage map and stats out.")


# After SIGINT / SIGTERM the node answers checkpoint requests while a client (the learner saving its
# last complete iteration) is still there, for at most this long after the signal: a terminal's
# Ctrl-C reaches the learner and the curriculum at the same moment, and the learner needs us to finish.
SHUTDOWN_GRACE_S = 1.5


def main(argv: list[str] | None = None) -> int:
    """Console script `curriculum_node`: parse flags, start ROS, serve until SIGINT / SIGTERM.

    Then it goes on serving while the learner's checkpoint client is there (SHUTDOWN_GRACE_S at most).
    """
    return run_node_main("curriculum_node", build_parser(),
                         lambda overrides: CurriculumNode(parameter_overrides=overrides), argv,
                         linger_while=lambda node: node.checkpoint_service.get_client_count() > 0,
                         linger_s=SHUTDOWN_GRACE_S)


if __name__ == "__main__":
    sys.exit(main())
