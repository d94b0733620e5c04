"""sim_node: a batch of MuJoCo environments behind `collect` and `evaluate` services (docs/design.md §3).

Names are relative to the node's namespace (default `/sim`; `-r __ns:=/sim_0` runs a second one):

- service `collect` (goid_interfaces/srv/Collect): policy bytes + goals + N samples -> experience batch
  and episode outcomes; the outcomes also go to `/curriculum/reports` (absolute; reliable, keep_all);
- service `evaluate` (goid_interfaces/srv/Evaluate): M rollouts per goal -> success per goal; empty
  policy bytes mean the latest `/learner/policy` (transient_local, depth 1), which the node follows;
- topics `agent_pose` (geometry_msgs/PoseStamped) and `goal` (geometry_msgs/PointStamped): the watched
  env (copy 0) at `pose_rate` Hz of simulated time (at most `pose_max_wall_rate` Hz of wall time), frame `map`;
- topic `scene` (visualization_msgs/MarkerArray, transient_local, depth 1): the task's walls, start, goal-space
  bounds and success radius (`goid_curriculum.common.scene`), frame `map`, published once at start;
- topic `stats` (diagnostic_msgs/DiagnosticArray): after each served collect or evaluate, its env steps
  (single-copy control steps), batch steps and seconds, and the node's totals per request kind.

Bad requests get ok=false and a one-line reason; the node keeps serving and its state is untouched.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from goid_curriculum import ros
from goid_curriculum.common.diagnostics import DIAGNOSTIC_ARRAY, diagnostic_array
from goid_curriculum.common.experience import ExperienceBatch, Outcomes
from goid_curriculum.common.parameter_fields import one_of, parameter
from goid_curriculum.common.pointcloud import KNOWN_ATTRIBUTES, cloud_to_goals, default_dim_names, goals_to_cloud
from goid_curriculum.common.policy import GaussianActor, PolicyFormatError, actor_architecture, actor_from_bytes
from goid_curriculum.common.scene_message import fill_pose, fill_stamp, scene_message
from goid_curriculum.common.tasks import MAX_NUM_ENVS, TASKS, Task, format_goal, make_task
from goid_curriculum.ros.shell import declare_all, parameter_parser, run_node_main
from sim_node.batched_env import DEFAULT_SHARDS, BatchedEnv, ShardedEnv
from sim_node.runner import GOAL_ORDERS, RolloutsAborted, collect, evaluate

NODE_NAME = "sim_node"
DEFAULT_NAMESPACE = "/sim"
REPORTS_TOPIC = "/curriculum/reports"
POLICY_TOPIC = "/learner/policy"
FRAME_ID = "map"
# Goals may sit on the goal-space border; float32 round-off must not push them out.
BOUNDS_TOLERANCE = 1e-5
MAX_HORIZON = 100_000
REQUEST_KINDS = ("collect", "evaluate")


@dataclass(frozen=True)
class SimParameters:
    """The node's parameters, read once at start (`--ros-args -p name:=value` or `--name value`)."""

    env: str = parameter("point_mass_multipath", f"task to simulate: {', '.join(sorted(TASKS))}",
                      lambda v: v in TASKS or f"unknown env; known: {', '.join(sorted(TASKS))}")
    num_envs: int = parameter(0, "environments stepped together; 0: samples_per_update / horizon of the env "
                              "(50 point mass, 200 ant), so one collect spans a whole episode",
                           lambda v: 0 <= v <= MAX_NUM_ENVS or f"must be in 0..{MAX_NUM_ENVS}")
    nthread: int = parameter(0, "threads stepping the envs in all; 0: every core this process may use. The "
                              "shards run on min(shards, nthread) threads, each shard with a pool of "
                              "nthread / shards threads when that is 2 or more",
                          lambda v: 0 <= v <= 1024 or "must be in 0..1024")
    shards: int = parameter(DEFAULT_SHARDS, "groups of envs stepped side by side (see shard_processes), each with "
                                            "its own random stream: the samples depend on it, not on nthread",
                         lambda v: 1 <= v <= 256 or "must be in 1..256")
    shard_processes: bool = parameter(True, "run every shard but the first in a process of its own, so the "
                                            "shards share no GIL (with each other, nor with the other nodes of a "
                                            "`goid train`); false: threads of the node's process. The samples are "
                                            "the same")
    physics_timing: bool = parameter(False, "count the CPU seconds of every mujoco.rollout call and report "
                                            "them in /sim/stats (physics_seconds): the physics as the run did "
                                            "it, for bench/floor_run.py; costs two clock reads a step (~1.4 µs)")
    seed: int = parameter(0, "base seed; mixed with the node's full name (so /sim_0 and /sim_1 differ) and "
                          "with each request's seed",
                       lambda v: v >= 0 or "must be >= 0")
    pose_rate: float = parameter(10.0, "Hz of simulated time at which the watched env's pose and goal are "
                                    "published; 0 turns them off",
                              lambda v: 0 <= v <= 1000 or "must be in 0..1000")
    pose_max_wall_rate: float = parameter(30.0, "at most this many poses per second of wall time: simulated time "
                                                "runs far faster than real time, and a viewer or the bag needs "
                                                "no more; 0: no limit",
                                          lambda v: 0 <= v <= 10000 or "must be in 0..10000")
    evaluate_envs: int = parameter(1024, "environments stepped together for evaluate requests (coverage, rollout "
                                         "labels): each runs one queued episode at a time and only running "
                                         "episodes step, so a wide batch costs nothing when episodes end early; "
                                         "0: evaluate on the collect envs",
                                   lambda v: 0 <= v <= MAX_NUM_ENVS or f"must be in 0..{MAX_NUM_ENVS}")
    horizon: int = parameter(0, "episode length limit of collects in control steps; 0: the env's (400 point "
                                "mass, 500 ant)", lambda v: 0 <= v <= MAX_HORIZON or f"must be in 0..{MAX_HORIZON}")
    evaluate_horizon: int = parameter(0, "episode length limit of evaluations (coverage, rollout labels, the "
                                         "oracle); 0: the collect horizon. The anchor trains at 500 and measures "
                                         "coverage at 400",
                                      lambda v: 0 <= v <= MAX_HORIZON or f"must be in 0..{MAX_HORIZON}")
    goal_order: str = parameter("uniform", "how a collect's episodes pick their goals: uniform (each uniformly "
                                           "from the set) or each_once_first (every goal once, in random order "
                                           "across the iteration's collects, then uniformly: the anchor code's "
                                           "goal list without replacement)", one_of(*GOAL_ORDERS))
    continue_episodes: bool = parameter(True, "let unfinished episodes run on into the next collect when it "
                                           "has the same goals and iteration (else every collect restarts)")
    deterministic_evaluation: bool = parameter(False, "evaluate with the policy's mean action instead of "
                                                   "sampling")
    max_samples: int = parameter(1_000_000, "largest num_samples a collect accepts (the ant: 172 MB of "
                                         "observations)",
                              lambda v: v > 0 or "must be > 0")
    max_episodes: int = parameter(200_000, "largest goals x rollouts_per_goal an evaluate accepts",
                               lambda v: v > 0 or "must be > 0")

    @classmethod
    def declare(cls, node: ros.Node) -> SimParameters:
        """Declare every parameter on `node` (overrides applied) and read them into the dataclass."""
        return declare_all(cls, node)


@contextlib.contextmanager
def evaluation_horizon(env: ShardedEnv, horizon: int):
    """Episodes of `env` time out at `horizon` inside the block (evaluate_envs 0 evaluates on the collect copies)."""
    saved = env.horizon, [shard.horizon for shard in env.shards]
    env.horizon = horizon
    for shard in env.shards:
        shard.horizon = horizon
    try:
        yield
    finally:
        env.horizon = saved[0]
        for shard, kept in zip(env.shards, saved[1]):
            shard.horizon = kept


class RequestError(ValueError):
    """A bad request: its message is the one-line reason in the response."""


class SimNode(ros.Node):
    """The sim node: owns one ShardedEnv and serves collect / evaluate with it."""

    def __init__(self, name: str = NODE_NAME, namespace: str | None = None, cli_args: list[str] | None = None,
                 parameter_overrides: dict[str, Any] | None = None):
        super().__init__(name, namespace=namespace or DEFAULT_NAMESPACE, cli_args=cli_args,
                         parameter_overrides=parameter_overrides)
        self.env: ShardedEnv | None = None
        self.evaluate_env: ShardedEnv | None = None
        try:
            self.params = SimParameters.declare(self)
        except Exception:
            super().destroy_node()  # a bad parameter must not leave a half-built node in the graph
            raise
        self.task: Task = make_task(self.params.env)
        # Sim nodes side by side (/sim_0, /sim_1) share the seed parameter but must not share episodes.
        self.name_stream = zlib.crc32(self.get_fully_qualified_name().encode())
        horizon = self.params.horizon or self.task.horizon
        self.evaluate_horizon = self.params.evaluate_horizon or horizon
        num_envs = self.params.num_envs or self.task.default_num_envs(horizon)
        env_seed = int(np.random.SeedSequence([self.params.seed, self.name_stream]).generate_state(1)[0])
        self.env = ShardedEnv(self.task, num_envs, nthread=self.params.nthread or None, seed=env_seed,
                              horizon=horizon, shards=self.params.shards, processes=self.params.shard_processes)
        # Evaluations get their own, wider copies: they leave the collect's running episodes alone.
        self.evaluate_env = self.env
        if self.params.evaluate_envs:
            evaluate_seed = int(np.random.SeedSequence([self.params.seed, self.name_stream, 1]).generate_state(1)[0])
            self.evaluate_env = ShardedEnv(self.task, self.params.evaluate_envs, nthread=self.params.nthread or None,
                                           seed=evaluate_seed, horizon=self.evaluate_horizon,
                                           shards=self.params.shards, processes=self.params.shard_processes)
        for env in (self.env, self.evaluate_env):  # one env twice when evaluations share it: no harm
            env.time_physics = self.params.physics_timing
        self.control_dt = self.task.frame_skip * self.env.model.opt.timestep
        # Which (iteration, goals) the copies' running episodes belong to; None: restart next collect.
        self.episodes_key: tuple[int, bytes] | None = None
        self.latest_policy: GaussianActor | None = None
        self.latest_policy_version = -1
        self.sim_time_since_pose = float("inf")
        self.last_pose_ns = 0
        # Per request kind: env steps, batch steps and seconds served since start (/sim/stats).
        self.totals = {kind: {"env_steps": 0, "step_calls": 0, "seconds": 0.0} for kind in REQUEST_KINDS}

        self.pose_type = ros.get_type("geometry_msgs/msg/PoseStamped")
        self.point_type = ros.get_type("geometry_msgs/msg/PointStamped")
        reports_qos = ros.QoSProfile(depth=1, reliability=ros.ReliabilityPolicy.RELIABLE,
                                     history=ros.HistoryPolicy.KEEP_ALL)
        self.reports_pub = self.create_publisher(ros.get_type("sensor_msgs/msg/PointCloud2"), REPORTS_TOPIC,
                                                 reports_qos)
        self.pose_pub = self.create_publisher(self.pose_type, "agent_pose", ros.qos.DEFAULT)
        self.goal_pub = self.create_publisher(self.point_type, "goal", ros.qos.DEFAULT)
        # Latched: a viewer or recorder that joins later still gets it, so every bag holds the scene.
        self.scene_pub = self.create_publisher(ros.get_type("visualization_msgs/msg/MarkerArray"), "scene",
                                               ros.qos.LATCHED)
        self.scene_pub.publish(scene_message(self.task, time.time_ns()))
        self.stats_pub = self.create_publisher(ros.get_type(DIAGNOSTIC_ARRAY), "stats", ros.qos.DEFAULT)
        self.create_subscription(ros.get_type("std_msgs/msg/UInt8MultiArray"), POLICY_TOPIC,
                                 self.on_policy, ros.qos.LATCHED)
        self.create_service(ros.get_type("goid_interfaces/srv/Collect"), "collect", self.on_collect)
        self.create_service(ros.get_type("goid_interfaces/srv/Evaluate"), "evaluate", self.on_evaluate)
        self.get_logger().info(
            f"{self.task.name}: {num_envs} envs in {len(self.env.shards)} shards"
            f"{' (processes)' if self.env.processes else ''} "
            f"({self.evaluate_env.num_envs} for evaluations), horizon {horizon} "
            f"(evaluations {self.evaluate_horizon}), "
            f"{self.env.nthread} threads, "
            f"serving {self.resolve_name('collect')} and {self.resolve_name('evaluate')}")

    # -- callbacks ---------------------------------------------------------------------------------

    def on_policy(self, msg: Any) -> None:
        """Keep the latest /learner/policy for evaluations that send no policy."""
        try:
            self.latest_policy, self.latest_policy_version = self.parse_policy(bytes(msg.data))
        except RequestError as error:
            self.get_logger().warning(f"ignoring {POLICY_TOPIC}: {error}")

    def on_collect(self, request: Any, response: Any) -> Any:
        """Collect: run the batch with the request's policy and goals until num_samples steps."""
        try:
            actor, _version = self.parse_policy(bytes(request.policy))
            goals = self.parse_goals(request.goals)
            num_samples = int(request.num_samples)
            if not 1 <= num_samples <= self.params.max_samples:
                raise RequestError(f"num_samples {num_samples} must be in 1..{self.params.max_samples}")
        except RequestError as error:
            return self.refuse(response, f"collect: {error}")
        iteration = int(request.iteration)
        key = (iteration, goals.tobytes())
        reset = not (self.params.continue_episodes and key == self.episodes_key)
        seed = self.request_seed(int(request.seed))
        counters = self.env.env_steps, self.env.step_calls, self.env.physics_seconds
        start = time.perf_counter()
        try:
            experience, outcomes = collect(self.env, actor, goals, num_samples, seed, reset=reset,
                                           on_step=self.publish_pose, should_stop=self.shutting_down,
                                           goal_order=self.params.goal_order)
        except RolloutsAborted as error:
            self.episodes_key = None
            return self.refuse(response, f"collect: {error}")
        self.episodes_key = key
        elapsed = time.perf_counter() - start
        fill_batch(response.batch, experience)
        fill_outcomes(response.outcomes, outcomes)
        if len(outcomes.success):
            self.publish_reports(outcomes, iteration)
        response.ok, response.error = True, ""
        rows = experience.num_steps * experience.num_envs
        self.get_logger().debug(f"collect: {rows} samples, {len(outcomes.success)} episodes, "
                                f"{outcomes.success.sum()} reached, {rows / elapsed:.0f} samples/s")
        self.publish_stats("collect", self.env, counters, elapsed, iteration)
        return response

    def on_evaluate(self, request: Any, response: Any) -> Any:
        """Evaluate: rollouts_per_goal episodes per goal, success rate per goal."""
        try:
            if len(request.policy):
                actor, _version = self.parse_policy(bytes(request.policy))
            elif self.latest_policy is not None:
                actor = self.latest_policy
            else:
                raise RequestError(f"policy: empty, and nothing received on {POLICY_TOPIC} yet")
            goals = self.parse_goals(request.goals)
            rollouts = int(request.rollouts_per_goal)
            if rollouts < 1 or rollouts * len(goals) > self.params.max_episodes:
                raise RequestError(f"rollouts_per_goal {rollouts} for {len(goals)} goals: need 1 or more and "
                                   f"at most {self.params.max_episodes} episodes in all")
        except RequestError as error:
            return self.refuse(response, f"evaluate: {error}")
        counters = self.evaluate_env.env_steps, self.evaluate_env.step_calls, self.evaluate_env.physics_seconds
        start = time.perf_counter()
        try:
            with evaluation_horizon(self.evaluate_env, self.evaluate_horizon):
                success = evaluate(self.evaluate_env, actor, goals, rollouts, self.request_seed(int(request.seed)),
                                   deterministic=self.params.deterministic_evaluation, on_step=self.publish_pose,
                                   should_stop=self.shutting_down)
        except RolloutsAborted as error:
            self.forget_episodes_evaluated_on()
            return self.refuse(response, f"evaluate: {error}")
        self.forget_episodes_evaluated_on()
        response.success = success
        response.ok, response.error = True, ""
        self.publish_stats("evaluate", self.evaluate_env, counters, time.perf_counter() - start)
        return response

    def forget_episodes_evaluated_on(self) -> None:
        """With evaluate_envs 0 an evaluation replaced the collect copies' episodes: the next collect restarts."""
        if self.evaluate_env is self.env:
            self.episodes_key = None

    # -- request checks ----------------------------------------------------------------------------

    def refuse(self, response: Any, reason: str) -> Any:
        """ok=false with the reason, logged; nothing else changes."""
        self.get_logger().warning(reason)
        response.ok, response.error = False, reason
        return response

    def shutting_down(self) -> bool:
        """True once SIGINT / SIGTERM asked the process to stop: a running collect or evaluation ends."""
        return self.context.shutdown_requested

    def parse_policy(self, data: bytes) -> tuple[GaussianActor, int]:
        """An actor from safetensors bytes that fits this env, or RequestError."""
        task = self.task
        try:
            obs_dim, act_dim, _hidden, _version = actor_architecture(bytes(data))  # before building anything
            if (obs_dim, act_dim) != (task.obs_dim, task.act_dim):
                raise RequestError(f"policy has obs_dim {obs_dim}, act_dim {act_dim}; "
                                   f"{task.name} needs obs_dim {task.obs_dim}, act_dim {task.act_dim}")
            return actor_from_bytes(data)
        except PolicyFormatError as error:
            raise RequestError(f"policy: {error}") from None

    def parse_goals(self, cloud: Any) -> np.ndarray:
        """(G, goal_dim) goals from a PointCloud2: finite, inside the goal space, or RequestError."""
        try:
            goals, _attributes = cloud_to_goals(cloud)
        except ValueError as error:
            raise RequestError(f"goals: {error}") from None
        task = self.task
        names = [f.name for f in cloud.fields if f.name not in KNOWN_ATTRIBUTES]
        if goals.shape[1] != task.goal_dim:
            expected = ", ".join(default_dim_names(task.goal_dim))
            raise RequestError(f"goals have {goals.shape[1]} dimensions ({', '.join(names)}); "
                               f"{task.name} goals have {task.goal_dim} ({expected})")
        if len(goals) == 0:
            raise RequestError("goals: the cloud holds no points")
        goals = goals.astype(np.float64)
        not_finite = ~np.all(np.isfinite(goals), axis=1)
        if not_finite.any():
            index = int(np.flatnonzero(not_finite)[0])
            raise RequestError(f"goal {index} is {format_goal(goals[index])}: not finite "
                               f"({int(not_finite.sum())} such goals)")
        low, high = np.asarray(task.goal_low), np.asarray(task.goal_high)
        outside = ~np.all((goals >= low - BOUNDS_TOLERANCE) & (goals <= high + BOUNDS_TOLERANCE), axis=1)
        if outside.any():
            index = int(np.flatnonzero(outside)[0])
            bounds = " x ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(low, high))
            raise RequestError(f"goal {index} {format_goal(goals[index])} is outside the goal space {bounds} "
                               f"of {task.name} ({int(outside.sum())} such goals)")
        return np.clip(goals, low, high)

    def request_seed(self, request_seed: int) -> int:
        """The node's seed, its name and the request's seed, mixed into one."""
        sequence = np.random.SeedSequence([self.params.seed, self.name_stream, request_seed])
        return int(sequence.generate_state(1)[0])

    # -- publishing --------------------------------------------------------------------------------

    def publish_stats(self, kind: str, env: ShardedEnv, counters_before: tuple[int, int, float], seconds: float,
                      iteration: int | None = None) -> None:
        """/sim/stats after a served request: its env steps, batch steps and seconds, and the totals.

        With physics_timing on, also the CPU seconds its shards spent inside `mujoco.rollout`.
        """
        env_steps, step_calls = env.env_steps - counters_before[0], env.step_calls - counters_before[1]
        totals = self.totals[kind]
        totals["env_steps"] += env_steps
        totals["step_calls"] += step_calls
        totals["seconds"] += seconds
        values = {"request": kind, "env_steps": env_steps, "step_calls": step_calls, "copies": env.num_envs,
                  "shards": len(env.shards), "nthread": env.nthread, "seconds": f"{seconds:.6f}",
                  "env_steps_per_s": f"{env_steps / seconds:.0f}" if seconds > 0 else "0"}
        if iteration is not None:
            values["iteration"] = iteration
        if self.params.physics_timing:
            values["physics_seconds"] = f"{env.physics_seconds - counters_before[2]:.6f}"
        for name, total in self.totals.items():
            values.update({f"total/{name}/{key}": f"{value:.6f}" if isinstance(value, float) else value
                           for key, value in total.items()})
        self.stats_pub.publish(diagnostic_array("sim", f"{kind}: {env_steps} env steps", self.task.name, values))

    def publish_reports(self, outcomes: Outcomes, iteration: int) -> None:
        """Episode outcomes on /curriculum/reports: goal dims, success, iteration, goal_index."""
        count = len(outcomes.success)
        cloud = goals_to_cloud(outcomes.goals, attributes={"success": outcomes.success,
                                                            "iteration": np.full(count, iteration),
                                                            "goal_index": outcomes.goal_indices},
                               frame_id=FRAME_ID, stamp=time.time_ns())
        self.reports_pub.publish(cloud)

    def publish_pose(self, env: BatchedEnv) -> None:
        """After each step: the watched env's pose and goal, every 1 / pose_rate s of simulated time."""
        if self.params.pose_rate <= 0:
            return
        self.sim_time_since_pose += self.control_dt
        if self.sim_time_since_pose < 1.0 / self.params.pose_rate:
            return
        now = time.time_ns()
        wall_rate = self.params.pose_max_wall_rate
        if wall_rate > 0 and now - self.last_pose_ns < 1e9 / wall_rate:
            return
        self.sim_time_since_pose = 0.0
        self.last_pose_ns = now
        pose = self.pose_type()
        fill_stamp(pose.header, now, FRAME_ID)
        fill_pose(pose.pose, *env.agent_pose(0))
        self.pose_pub.publish(pose)
        goal = self.point_type()
        goal.header = pose.header
        goal.point.x, goal.point.y = float(env.goals[0, 0]), float(env.goals[0, 1])
        self.goal_pub.publish(goal)

    def destroy_node(self) -> None:
        """Stop the shards' threads and rollout pools, then the node."""
        if self.env is not None:
            if self.evaluate_env is not None and self.evaluate_env is not self.env:
                self.evaluate_env.close()
            self.env.close()
        super().destroy_node()


def fill_batch(msg: Any, experience: ExperienceBatch) -> None:
    """Copy an ExperienceBatch into an ExperienceBatch message, flattening the arrays row-major."""
    for name, value in experience._asdict().items():
        setattr(msg, name, value.reshape(-1) if isinstance(value, np.ndarray) else int(value))


def fill_outcomes(msg: Any, outcomes: Outcomes) -> None:
    """Copy Outcomes into an EpisodeOutcomes message."""
    for name, value in outcomes._asdict().items():
        setattr(msg, name, value.reshape(-1) if isinstance(value, np.ndarray) else int(value))


def build_parser() -> argparse.ArgumentParser:
    """`sim_node --help`: every parameter as a flag, with its default and description."""
    return parameter_parser(
        SimParameters, "sim_node",
        "MuJoCo simulation node of goid_curriculum: /sim/collect, /sim/evaluate, /sim/agent_pose, /sim/goal, "
        "/sim/scene, /sim/stats "
        "(names relative to the namespace, /sim by default; -r __ns:=/sim_0 for several).")


def main(argv: list[str] | None = None) -> int:
    """Console script `sim_node`: parse flags, start ROS, serve until SIGINT / SIGTERM."""
    return run_node_main("sim_node", build_parser(),
                         lambda overrides: SimNode(parameter_overrides=overrides), argv)


if __name__ == "__main__":
    sys.exit(main())
