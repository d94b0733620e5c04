"""policy_node: a trained policy driving one copy of its task to the goals a user gives (docs/design.md §3).

    ros2 run goid_curriculum policy_node --ros-args -p run:=bags/NAME     # or: goid play bags/NAME

Names are relative to the node's namespace (default `/`):

- action `reach_goal` (goid_interfaces/action/ReachGoal): drive to a goal; feedback every control
  step (distance, steps, pose), result (reached, steps, final distance, simulated seconds); an
  infeasible goal (wrong dimension, outside the goal space, in a wall) is refused with a log line
  naming why; a new goal preempts the running one (ABORTED), a cancel ends it (CANCELED);
- subscription `goal_pose` (geometry_msgs/PoseStamped, RViz's "2D Goal Pose" and Foxglove's publish
  panel): its (x, y) becomes a goal as if sent to `reach_goal`; another frame than `frame_id` is refused;
- topics `policy/agent_pose` (PoseStamped), `policy/goal` (PointStamped), `policy/path` (nav_msgs/Path,
  the path driven toward the current goal), `policy/goal_marker` (Marker: the success disc, blue while
  driving, green reached, red not) and `policy/scene` (MarkerArray, transient_local: the task's walls);
  `/tf` (`frame_id` -> `agent`).

The env steps at `rate` times real time (1.0: the env's control step, 50 Hz for the point mass).
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from goid_curriculum import ros
from goid_curriculum.common.numpy_actor import NumpyActor
from goid_curriculum.common.parameter_fields import one_of, parameter
from goid_curriculum.common.policy import actor_from_bytes
from goid_curriculum.common.scene_message import fill_pose, fill_stamp, goal_marker, scene_message
from goid_curriculum.common.tasks import TASKS, format_goal, make_task
from goid_curriculum.ros.action import STATUS_NAMES, ActionServer
from goid_curriculum.ros.shell import declare_all, parameter_parser, run_node_main
from goid_curriculum.runs.policy_source import load_played_policy
from policy_node.driver import PolicyDriver, StepOutcome, policy_act, straight_act

NODE_NAME = "policy_node"
ACTION_TYPE = "goid_interfaces/action/ReachGoal"
AGENT_FRAME = "agent"
POLICIES = ("run", "straight")
PATH_EVERY = 5  # control steps between path messages (10 Hz for the point mass at rate 1)
MAX_LAG_STEPS = 10  # further behind real time than this many steps, the schedule restarts instead of racing
TF_QOS = ros.QoSProfile(depth=100)  # tf2_ros's TransformBroadcaster: reliable, volatile, depth 100


@dataclass(frozen=True)
class PolicyParameters:
    """The node's parameters, read once at start (`--ros-args -p name:=value` or `--name value`)."""

    run: str = parameter("", "the run whose policy drives the agent: a run directory (bags/NAME), one of its "
                             "bags, or an actor .safetensors file (then give env)")
    iteration: int = parameter(-1, "the policy after this outer iteration; -1: the last the run logged",
                               lambda v: v >= -1 or "must be -1 (the last) or an iteration >= 0")
    env: str = parameter("", f"task; empty: the run's ({', '.join(sorted(TASKS))})",
                         lambda v: v == "" or v in TASKS or f"unknown env; known: {', '.join(sorted(TASKS))}")
    policy: str = parameter("run", "run: the run's trained policy; straight: a controller that pushes a point "
                                   "mass straight at the goal (no run needed: checks a viewer's set-up)",
                            one_of(*POLICIES))
    rate: float = parameter(1.0, "simulated time per real time: 1.0 steps at the env's control rate, 2.0 twice "
                                 "as fast, 0 as fast as possible",
                            lambda v: 0 <= v <= 1000 or "must be in 0..1000")
    sample: bool = parameter(False, "sample actions from the policy's Gaussian instead of using its mean")
    seed: int = parameter(0, "seed of the sampled actions and of the env's reset noise",
                          lambda v: v >= 0 or "must be >= 0")
    horizon: int = parameter(0, "control steps a goal gets before it fails; 0: the env's (400 point mass, 500 ant)",
                             lambda v: 0 <= v <= 1_000_000 or "must be in 0..1000000")
    from_start: bool = parameter(True, "each goal starts from the task's start at rest, as the policy was "
                                       "trained; false: from where the agent is")
    frame_id: str = parameter("map", "frame of poses, goals and markers; goal_pose in another frame is refused",
                              lambda v: bool(v) or "must not be empty")
    idle_rate: float = parameter(2.0, "Hz at which the agent's pose and /tf go out while no goal runs; 0: never",
                                 lambda v: 0 <= v <= 100 or "must be in 0..100")


class PolicyNode(ros.Node):
    """Serves ReachGoal with one PolicyDriver; one goal drives at a time, the newest wins."""

    def __init__(self, name: str = NODE_NAME, namespace: str | None = None, cli_args: list[str] | None = None,
                 parameter_overrides: dict[str, Any] | None = None, act: Any = None):
        super().__init__(name, namespace=namespace, cli_args=cli_args, parameter_overrides=parameter_overrides)
        self.driver: PolicyDriver | None = None
        try:
            self.params = declare_all(PolicyParameters, self)
            task, act, described = self.make_policy(act)
            self.driver = PolicyDriver(task, act, horizon=self.params.horizon, seed=self.params.seed)
        except Exception:
            super().destroy_node()  # a bad run or parameter must not leave a half-built node in the graph
            raise
        self.task = task
        self.period = self.driver.control_dt / self.params.rate if self.params.rate > 0 else 0.0
        self.state_lock = threading.Lock()
        self.turn = threading.Lock()  # held by the goal that is driving
        self.active: Any = None  # the newest accepted goal's handle
        self.closing = False

        types = {name: ros.get_type(name) for name in (
            "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PointStamped", "nav_msgs/msg/Path",
            "visualization_msgs/msg/Marker", "visualization_msgs/msg/MarkerArray", "tf2_msgs/msg/TFMessage",
            "geometry_msgs/msg/TransformStamped")}
        self.types = types
        self.feedback_type = ros.get_type(f"{ACTION_TYPE}_Feedback")
        self.result_type = ros.get_type(f"{ACTION_TYPE}_Result")
        self.goal_type = ros.get_type(f"{ACTION_TYPE}_Goal")
        self.pose_pub = self.create_publisher(types["geometry_msgs/msg/PoseStamped"], "policy/agent_pose",
                                              ros.qos.DEFAULT)
        self.goal_pub = self.create_publisher(types["geometry_msgs/msg/PointStamped"], "policy/goal", ros.qos.LATCHED)
        self.path_pub = self.create_publisher(types["nav_msgs/msg/Path"], "policy/path", ros.qos.LATCHED)
        self.marker_pub = self.create_publisher(types["visualization_msgs/msg/Marker"], "policy/goal_marker",
                                                ros.qos.LATCHED)
        self.scene_pub = self.create_publisher(types["visualization_msgs/msg/MarkerArray"], "policy/scene",
                                               ros.qos.LATCHED)
        self.tf_pub = self.create_publisher(types["tf2_msgs/msg/TFMessage"], "/tf", TF_QOS)
        self.scene_pub.publish(scene_message(task, time.time_ns()))
        self.path = types["nav_msgs/msg/Path"]()
        self.server = ActionServer(self, ACTION_TYPE, "reach_goal", self.execute, goal_callback=self.accept_goal)
        self.create_subscription(types["geometry_msgs/msg/PoseStamped"], "goal_pose", self.on_goal_pose,
                                 ros.qos.DEFAULT)
        if self.params.idle_rate > 0:
            self.create_timer(1.0 / self.params.idle_rate, self.publish_idle)
        self.publish_agent(self.driver.outcome(steps=0, reached=False, ended=False), on_path=False)
        speed = f"{self.params.rate:g}x real time" if self.params.rate > 0 else "as fast as it steps"
        self.get_logger().info(f"{described}; {task.name} at {speed}, {'sampled' if self.params.sample else 'mean'} "
                               f"actions; serving {self.resolve_name('reach_goal')} and "
                               f"{self.resolve_name('goal_pose')} (frame {self.params.frame_id})")

    def make_policy(self, act: Any) -> tuple[Any, Any, str]:
        """(task, act, a description): the run's policy, the straight controller, or `act` given in code."""
        params = self.params
        if act is not None or params.policy == "straight":
            if not params.env and not params.run:
                raise ValueError("policy straight needs env (one of " + ", ".join(sorted(TASKS)) + ")")
            env = params.env or load_played_policy(params.run, None if params.iteration < 0 else params.iteration,
                                                   params.env).env
            task = make_task(env)
            return task, act or straight_act(task), "a controller given in code" if act else "the straight controller"
        if not params.run:
            raise ValueError("run is empty: give the run whose policy to play (-p run:=bags/NAME), or policy "
                             "straight with an env")
        played = load_played_policy(params.run, None if params.iteration < 0 else params.iteration, params.env)
        actor = NumpyActor(actor_from_bytes(played.data)[0])
        return make_task(played.env), policy_act(actor, sample=params.sample, seed=params.seed), played.describe()

    # -- goals ---------------------------------------------------------------------------------------

    def accept_goal(self, goal: Any) -> bool:
        """The action's goal callback: refuse (with a log line) what cannot be driven to."""
        if self.closing:
            return False
        problem = self.driver.goal_problem(np.asarray(goal.goal, dtype=np.float64))
        if problem:
            self.get_logger().warning(f"refused {problem}")
            return False
        return True

    def on_goal_pose(self, msg: Any) -> None:
        """RViz's 2D Goal Pose: (x, y) in frame_id becomes a ReachGoal goal."""
        frame = msg.header.frame_id
        if frame != self.params.frame_id:
            self.get_logger().warning(f"refused {self.resolve_name('goal_pose')} in frame {frame!r}: goals are in "
                                      f"frame {self.params.frame_id!r} (set the viewer's fixed frame to it)")
            return
        if self.task.goal_dim != 2:
            self.get_logger().warning(f"refused {self.resolve_name('goal_pose')}: {self.task.name} goals have "
                                      f"{self.task.goal_dim} values; send them to {self.resolve_name('reach_goal')}")
            return
        goal = self.goal_type(goal=np.array([msg.pose.position.x, msg.pose.position.y], dtype=np.float64))
        self.server.start_goal(goal)

    def execute(self, handle: Any) -> Any:
        """Drive to the goal until reached, timed out, canceled or preempted by a newer goal."""
        with self.state_lock:
            if self.active is not None and self.active.accepted_at > handle.accepted_at:
                self.active_preempted(handle)
                return self.result_type(reached=False)
            self.active = handle
        with self.turn:
            return self.drive(handle)

    def active_preempted(self, handle: Any) -> None:
        handle.abort()
        self.get_logger().info(f"goal {self.shown(handle)}: preempted by a newer goal")

    def drive(self, handle: Any) -> Any:
        goal = np.asarray(handle.request.goal, dtype=np.float64)
        params, driver = self.params, self.driver
        outcome = driver.start(goal, from_start=params.from_start)
        self.path.poses = []
        self.publish_goal(goal, "active")
        self.publish_agent(outcome)
        next_step = time.monotonic()
        ending = "failed"
        while True:
            if handle.is_cancel_requested:
                handle.canceled()
                ending = "canceled"
                break
            if self.active is not handle:
                self.active_preempted(handle)
                ending = "preempted"
                break
            if self.closing or self.context.shutdown_requested:
                handle.abort()
                ending = "stopped"
                break
            outcome = driver.step()
            self.publish_agent(outcome)
            handle.publish_feedback(self.feedback(outcome))
            if outcome.ended:
                if outcome.reached:
                    handle.succeed()
                    ending = "reached"
                else:
                    handle.abort()
                break
            if self.period:
                next_step += self.period
                lag = next_step - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
                elif -lag > MAX_LAG_STEPS * self.period:
                    next_step = time.monotonic()
        self.publish_path(force=True)
        self.publish_goal(goal, "reached" if outcome.reached else "failed")
        seconds = outcome.steps * driver.control_dt
        self.get_logger().info(f"goal {self.shown(handle)}: {ending} after {outcome.steps} steps ({seconds:.2f} s "
                               f"simulated), {outcome.distance:.2f} m from it; {STATUS_NAMES[handle.status]}")
        return self.result_type(reached=outcome.reached, steps=outcome.steps, final_distance=outcome.distance,
                                seconds=seconds)

    def shown(self, handle: Any) -> str:
        return format_goal(handle.request.goal)

    def feedback(self, outcome: StepOutcome) -> Any:
        feedback = self.feedback_type(distance=outcome.distance, steps=outcome.steps)
        fill_pose(feedback.pose, outcome.position, outcome.orientation)
        return feedback

    # -- publishing ------------------------------------------------------------------------------------

    def publish_agent(self, outcome: StepOutcome, on_path: bool = True) -> None:
        """The agent's pose, /tf and, on a goal's path, every PATH_EVERY steps the path."""
        now = time.time_ns()
        pose = self.types["geometry_msgs/msg/PoseStamped"]()
        fill_stamp(pose.header, now, self.params.frame_id)
        fill_pose(pose.pose, outcome.position, outcome.orientation)
        self.pose_pub.publish(pose)
        transform = self.types["geometry_msgs/msg/TransformStamped"](child_frame_id=AGENT_FRAME)
        transform.header = pose.header
        transform.transform.translation.x, transform.transform.translation.y, transform.transform.translation.z = (
            outcome.position)
        transform.transform.rotation = pose.pose.orientation
        self.tf_pub.publish(self.types["tf2_msgs/msg/TFMessage"](transforms=[transform]))
        if on_path:
            self.path.poses.append(pose)
            if outcome.steps % PATH_EVERY == 0:
                self.publish_path()

    def publish_path(self, force: bool = False) -> None:
        if not self.path.poses and not force:
            return
        fill_stamp(self.path.header, time.time_ns(), self.params.frame_id)
        self.path_pub.publish(self.path)

    def publish_goal(self, goal: np.ndarray, state: str) -> None:
        now = time.time_ns()
        marker = goal_marker(goal, self.task.success_radius, state, now)
        marker.header.frame_id = self.params.frame_id
        self.marker_pub.publish(marker)
        point = self.types["geometry_msgs/msg/PointStamped"]()
        fill_stamp(point.header, now, self.params.frame_id)
        point.point.x, point.point.y = float(goal[0]), float(goal[1])
        self.goal_pub.publish(point)

    def publish_idle(self) -> None:
        """While no goal drives: the agent's pose and /tf, so a viewer that joins later sees the agent."""
        if not self.turn.acquire(blocking=False):
            return
        try:
            self.publish_agent(self.driver.outcome(steps=0, reached=False, ended=False), on_path=False)
        finally:
            self.turn.release()

    def destroy_node(self) -> None:
        """Stop the running goal (aborted), then the node."""
        self.closing = True
        if self.turn.acquire(timeout=2.0):
            self.turn.release()
        if self.driver is not None:
            self.driver.close()
        super().destroy_node()


def build_parser():
    """`policy_node --help`: every parameter as a flag, with its default and description."""
    return parameter_parser(
        PolicyParameters, "policy_node",
        "A trained policy driving its task's agent to the goals a user gives: action /reach_goal "
        "(goid_interfaces/action/ReachGoal), RViz's /goal_pose, and /policy/agent_pose, /policy/path, "
        "/policy/goal_marker, /policy/scene, /tf for the viewer.")


def main(argv: list[str] | None = None) -> int:
    """Console script `policy_node`: load the run's policy, serve goals until SIGINT / SIGTERM."""
    return run_node_main("policy_node", build_parser(),
                         lambda overrides: PolicyNode(parameter_overrides=overrides), argv)


if __name__ == "__main__":
    sys.exit(main())
