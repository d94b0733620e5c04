"""learner_node: TRPO on the ROS graph, and the owner of the paper's outer loop (procedure TRAIN).

One run (docs/design.md §3, §4, §6):

1. Bootstrap: publish the initial policy on `/learner/policy` (transient_local, depth 1), collect a
   batch with it from the sim nodes (`<ns>/collect`, no update), keep the achieved goals it visited.
2. For each outer iteration i: `/curriculum/request_goals` (num_goid GOID + num_easy easy goals; at
   i = 1 with the bootstrap's visited states, later with the last iteration's), then K updates, each
   collecting samples_per_update samples from every sim node in parallel (split evenly, a timeout per
   call, a failed node's share re-collected from the others), one TRPO update, the new policy on
   `/learner/policy` (version = update count) and one `/learner/stats` DiagnosticArray. The value
   fit of each update runs while the sims collect the next one's samples, the next iteration's
   first collect for an iteration's last update (exact: see `update`).
3. After iteration i: checkpoint atomically into `checkpoint_dir` (learner state with the last
   update's samples still to be fitted, + the curriculum's via `/curriculum/checkpoint`, manifest
   last); `resume: true` continues from the last one, that value fit first.

The loop itself is `learner_node.training.Trainer` (plain code over three protocols); this node
implements them with service clients and topics: `request_goals` / `save` / `restore` / `coverage`
over `/curriculum/*`, `collect` over the sims' `<ns>/collect` (`training.SplitCollector`), and
`publish_policy` / `publish_update` on `/learner/*`. `LearnerNode.run()` drives the loop from the
calling thread; callbacks (the `/curriculum/stats` subscription) need the node spun by an executor
in another thread, as `main` and `goid train` do.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from goid_curriculum import ros
from goid_curriculum.common.cores import available_cores
from goid_curriculum.common.diagnostics import DIAGNOSTIC_ARRAY, diagnostic_array
from goid_curriculum.common.parameter_fields import non_negative, one_of, parameter, positive
from goid_curriculum.common.pointcloud import cloud_to_goals, goals_to_cloud
from goid_curriculum.common.policy import ACTOR_INITS, HIDDEN_SIZES
from goid_curriculum.common.tasks import TASKS, make_task
from goid_curriculum.ros.shell import declare_all, parameter_parser, run_node_main
from learner_node import VALUE_BASELINES
from learner_node.training import (
    CollectResult,
    Deadline,
    LearnerError,
    LearnerShutdown,
    SplitCollector,
    TrainConfig,
    Trainer,
    collect_seed,
    split_samples,
)
from learner_node.trpo import TRPOConfig

__all__ = ["LearnerError", "LearnerNode", "LearnerParameters", "LearnerShutdown", "collect_seed", "split_samples"]

NODE_NAME = "learner"
POLICY_TOPIC = "/learner/policy"
STATS_TOPIC = "/learner/stats"
CURRICULUM_STATS_TOPIC = "/curriculum/stats"
REQUEST_GOALS_SERVICE = "/curriculum/request_goals"
CHECKPOINT_SERVICE = "/curriculum/checkpoint"
FRAME_ID = "map"
POLL_SECONDS = 0.02  # how often waits look at futures, stop requests and vanished servers
REQUEST_GOALS_RETRIES = 3  # the curriculum's bootstrap may need a moment to see the first policy
# A SIGINT / SIGTERM during the checkpoint of a completed iteration lets it finish for this long after
# the signal (the curriculum keeps serving that long too, curriculum_node.SHUTDOWN_GRACE_S), so a
# Ctrl-C never costs the last complete iteration and the node still exits within 2 s.
CHECKPOINT_SHUTDOWN_GRACE_S = 1.2


def _namespaces(v: list[str]) -> bool | str:
    if not v:
        return "needs at least one namespace"
    bad = [ns for ns in v if not ns.startswith("/")]
    return not bad or f"{bad[0]!r} is not an absolute namespace (start it with /)"


# The TRPO parameters take TRPOConfig's defaults, so the two cannot drift apart.
TRPO_DEFAULTS = TRPOConfig()


def _hidden_sizes(value: Any) -> bool | str:
    sizes = list(value)
    return (1 <= len(sizes) <= 8 and all(1 <= int(size) <= 4096 for size in sizes)
            or "must be 1 to 8 layer sizes, each in 1..4096")


@dataclass(frozen=True)
class LearnerParameters:
    """The node's parameters (the paper's appendix A defaults), read once at start."""

    env: str = parameter("point_mass_multipath", f"task being learned: {', '.join(sorted(TASKS))}",
                      lambda v: v in TASKS or f"unknown env; known: {', '.join(sorted(TASKS))}")
    iterations: int = parameter(500, "outer iterations N of procedure TRAIN (paper: 500)", positive)
    updates_per_iteration: int = parameter(5, "TRPO updates K per outer iteration (paper: 5)", positive)
    samples_per_update: int = parameter(0, "samples collected per update; 0: the env's paper value "
                                        "(20,000 point mass, 100,000 ant)", non_negative)
    bootstrap_samples: int = parameter(0, "samples of initial-policy rollouts for the bootstrap; "
                                       "0: samples_per_update", non_negative)
    num_goid: int = parameter(200, "goals from the GOID generator per iteration (paper: 200)", non_negative)
    num_easy: int = parameter(100, "goals from the easy buffer per iteration (paper: 100)", non_negative)
    visited_points: int = parameter(2000, "achieved goals (subsampled) sent as RequestGoals.visited: the "
                                       "bootstrap's at iteration 1, the last iteration's later", positive)
    seed: int = parameter(0, "seed of the networks' initialisation, the value fit and the collect seeds",
                       non_negative)
    gamma: float = parameter(TRPO_DEFAULTS.gamma, "discount factor (paper: 0.998)",
                             lambda v: 0 < v <= 1 or "must be in (0, 1]")
    lam: float = parameter(TRPO_DEFAULTS.lam, "GAE lambda (paper: 0.995)", lambda v: 0 <= v <= 1 or "must be in [0, 1]")
    bootstrap_timeouts: bool = parameter(TRPO_DEFAULTS.bootstrap_timeouts, "value after a time limit from the "
                                         "critic (the paper's learner); false: 0, a time-out counts as the end, "
                                         "as the anchor's rllab sampler does")
    max_kl: float = parameter(TRPO_DEFAULTS.max_kl, "TRPO trust region: mean KL per update (paper: 0.01)", positive)
    cg_iters: int = parameter(TRPO_DEFAULTS.cg_iters, "conjugate gradient iterations (paper: 10)", positive)
    cg_damping: float = parameter(TRPO_DEFAULTS.cg_damping, "damping added to the Fisher-vector products", non_negative)
    fisher_subsample: int = parameter(TRPO_DEFAULTS.fisher_subsample,
                                      "Fisher-vector products on every k-th sample (1: all)", positive)
    line_search_backtracks: int = parameter(TRPO_DEFAULTS.line_search_backtracks,
                                            "line search step shrinkages before restoring", positive)
    line_search_ratio: float = parameter(TRPO_DEFAULTS.line_search_ratio, "line search shrink factor per backtrack",
                                      lambda v: 0 < v < 1 or "must be in (0, 1)")
    value_lr: float = parameter(TRPO_DEFAULTS.value_lr, "value function Adam learning rate", positive)
    value_epochs: int = parameter(TRPO_DEFAULTS.value_epochs, "value function epochs per update", non_negative)
    value_minibatch: int = parameter(TRPO_DEFAULTS.value_minibatch, "value function minibatch size", positive)
    value_baseline: str = parameter(TRPO_DEFAULTS.value_baseline, "the critic: mlp (a (64, 64) tanh MLP fitted by "
                                    "Adam) or linear (rllab's LinearFeatureBaseline, as the anchor code)",
                                    one_of(*VALUE_BASELINES))
    policy_threads: int = parameter(0, "torch threads of the advantages and the TRPO policy step, which run "
                                    "while the sim nodes wait; 0: every core this process may use (the value "
                                    "fit runs beside the next collect on one)", non_negative)
    init_log_std: float = parameter(0.0, "initial log standard deviation of the policy")
    actor_hidden_sizes: tuple[int, ...] = parameter(HIDDEN_SIZES, "hidden tanh layers of the policy (paper: 32 32; "
                                                    "the anchor's point mass: 64 64)", _hidden_sizes)
    actor_init: str = parameter("paper", "the policy's initial weights: paper (torch's default, last layer x0.01) "
                                "or glorot (rllab's Glorot-uniform, zero biases, as the anchor)", one_of(*ACTOR_INITS))
    learn_std: bool = parameter(TRPO_DEFAULTS.learn_std, "let TRPO change the policy's log-std (the GOID paper "
                                "and the anchor's ants); false keeps it at init_log_std (the anchor's point "
                                "mass)")
    collect_timeout: float = parameter(600.0, "seconds to wait for one sim node's collect before its share "
                                           "goes to the others", positive)
    service_timeout: float = parameter(600.0, "seconds to wait for request_goals (it may run evaluation "
                                           "rollouts) and checkpoint calls", positive)
    discovery_timeout: float = parameter(30.0, "seconds to wait at start for the services to appear", positive)
    sim_namespaces: tuple[str, ...] = parameter(("/sim",), "namespaces of the sim nodes to collect from "
                                                        "(each serves <ns>/collect)", _namespaces)
    checkpoint_dir: str = parameter("", "directory for per-iteration checkpoints; empty: none")
    resume: bool = parameter(False, "continue from the last complete checkpoint in checkpoint_dir")

    @classmethod
    def declare(cls, node: ros.Node) -> LearnerParameters:
        """Declare every parameter on `node` (overrides applied) and read them into the dataclass."""
        return declare_all(cls, node)

    def trpo_config(self) -> TRPOConfig:
        """The TRPO hyperparameters among these parameters."""
        names = {f.name for f in dataclasses.fields(TRPOConfig)}
        return TRPOConfig(**{k: v for k, v in dataclasses.asdict(self).items() if k in names})

    def train_config(self, samples_per_update: int, policy_threads: int, trpo: TRPOConfig) -> TrainConfig:
        """The training loop's config: the parameters of the same names, with the env's resolved values."""
        names = {f.name for f in dataclasses.fields(TrainConfig)} - {"samples_per_update", "policy_threads", "trpo"}
        values = {k: v for k, v in dataclasses.asdict(self).items() if k in names}
        return TrainConfig(samples_per_update=samples_per_update, policy_threads=policy_threads, trpo=trpo, **values)


class SimClient:
    """One sim's `<ns>/collect` service as a `training.SimEndpoint`."""

    def __init__(self, node: LearnerNode, namespace: str):
        self.node, self.namespace = node, namespace
        self.client = node.create_client(node.collect_type, f"{namespace.rstrip('/')}/collect")

    def ready(self) -> bool:
        """Whether the service is on the graph now."""
        return self.client.service_is_ready()

    def collect_async(self, iteration: int, goals: Any, num_samples: int, seed: int, policy: bytes) -> Any:
        """Send a Collect request; the future's result is the response."""
        request = self.node.collect_type.Request(policy=np.frombuffer(policy, dtype=np.uint8), iteration=iteration,
                                                 goals=goals, num_samples=num_samples, seed=seed)
        return self.client.call_async(request)


class LearnerNode(ros.Node):
    """The learner node: the training loop (`Trainer`) on the ROS graph."""

    def __init__(self, name: str = NODE_NAME, namespace: str | None = None, cli_args: list[str] | None = None,
                 parameter_overrides: dict[str, Any] | None = None):
        super().__init__(name, namespace=namespace, cli_args=cli_args, parameter_overrides=parameter_overrides)
        try:
            self.params = LearnerParameters.declare(self)
            self.config = self.params.trpo_config()
        except Exception:
            super().destroy_node()  # a bad parameter must not leave a half-built node in the graph
            raise
        self.task = make_task(self.params.env)
        self.samples_per_update = self.params.samples_per_update or self.task.samples_per_update
        self.policy_threads = self.params.policy_threads or available_cores()
        self._coverage = float("nan")
        self.curriculum_stats: dict[str, str] = {}

        self.policy_type = ros.get_type("std_msgs/msg/UInt8MultiArray")
        self.dimension_type = ros.get_type("std_msgs/msg/MultiArrayDimension")
        self.diagnostic_array_type = ros.get_type(DIAGNOSTIC_ARRAY)
        self.collect_type = ros.get_type("goid_interfaces/srv/Collect")
        self.request_goals_type = ros.get_type("goid_interfaces/srv/RequestGoals")
        self.checkpoint_type = ros.get_type("goid_interfaces/srv/Checkpoint")

        self.policy_pub = self.create_publisher(self.policy_type, POLICY_TOPIC, ros.qos.LATCHED)
        self.stats_pub = self.create_publisher(self.diagnostic_array_type, STATS_TOPIC, ros.qos.DEFAULT)
        self.create_subscription(self.diagnostic_array_type, CURRICULUM_STATS_TOPIC, self.on_curriculum_stats,
                                 ros.qos.DEFAULT)
        self.request_goals_client = self.create_client(self.request_goals_type, REQUEST_GOALS_SERVICE)
        self.checkpoint_client = self.create_client(self.checkpoint_type, CHECKPOINT_SERVICE)
        self.sims = {ns: SimClient(self, ns) for ns in self.params.sim_namespaces}
        self.collect_clients = {ns: sim.client for ns, sim in self.sims.items()}
        self.split_collector = SplitCollector(self.sims, self.params.seed, self.task.goal_dim,
                                              self.params.collect_timeout, self.get_logger(),
                                              should_stop=lambda: not ros.ok(), poll_seconds=POLL_SECONDS)
        p = self.params
        self.trainer = Trainer(p.train_config(self.samples_per_update, self.policy_threads, self.config), self.task,
                               goals=self, collector=self, stats=self, log=self.get_logger())
        self.get_logger().info(
            f"{self.task.name}: {p.iterations} iterations x {p.updates_per_iteration} "
            f"updates x {self.samples_per_update} samples from {', '.join(p.sim_namespaces)}, "
            f"policy step on {self.policy_threads} threads; "
            f"checkpoints {'in ' + p.checkpoint_dir if p.checkpoint_dir else 'off'}")

    # The trainer's state, as the node's (goid train, tests and benches read these).
    actor = property(lambda self: self.trainer.actor)
    critic = property(lambda self: self.trainer.critic)
    optimizer = property(lambda self: self.trainer.optimizer)
    value_generator = property(lambda self: self.trainer.value_generator)
    iteration = property(lambda self: self.trainer.iteration)
    updates = property(lambda self: self.trainer.updates)
    visited = property(lambda self: self.trainer.visited)
    total_samples = property(lambda self: self.trainer.total_samples)
    resumed_from = property(lambda self: self.trainer.resumed_from)

    def on_curriculum_stats(self, msg: Any) -> None:
        """Keep the curriculum's latest stats; coverage goes into the progress reports."""
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            self.curriculum_stats = values
            try:
                self._coverage = float(values.get("coverage", "nan"))
            except ValueError:
                pass

    def run(self, iterations: int | None = None, progress: Callable[[dict[str, Any]], None] | None = None,
            stop: threading.Event | None = None) -> int:
        """Wait for the graph, then train (`Trainer.run`); returns how many iterations are complete."""
        self.wait_for_graph()
        return self.trainer.run(iterations, progress, stop, should_stop=lambda: not ros.ok())

    # -- GoalSource: the curriculum's services ----------------------------------------------------------

    def coverage(self) -> float:
        """The last coverage on /curriculum/stats (NaN before the first)."""
        return self._coverage

    def request_goals(self, iteration: int, visited: np.ndarray) -> Any:
        """The goal cloud for `iteration` from the curriculum (which first closes iteration - 1)."""
        request = self.request_goals_type.Request(
            iteration=iteration, num_goid=self.params.num_goid, num_easy=self.params.num_easy,
            visited=goals_to_cloud(visited, frame_id=FRAME_ID))
        for attempt in range(REQUEST_GOALS_RETRIES):
            try:
                response = self.call(self.request_goals_client, request, self.params.service_timeout,
                                     f"request_goals for iteration {iteration}")
                break
            except LearnerShutdown:
                raise
            except LearnerError as error:
                if attempt == REQUEST_GOALS_RETRIES - 1:
                    raise
                self.get_logger().warning(f"{error}; retrying in 1 s")
                time.sleep(1.0)
        goals, _attributes = cloud_to_goals(response.goals)
        self.get_logger().info(f"iteration {iteration}: {len(goals)} goals")
        return response.goals

    def save(self, directory: Path, iteration: int) -> None:
        """The curriculum writes its state into the checkpoint directory being made (survives a SIGINT briefly)."""
        request = self.checkpoint_type.Request(path=str(Path(directory).resolve()), restore=False, iteration=iteration)
        self.call(self.checkpoint_client, request, self.params.service_timeout,
                  f"saving the curriculum for iteration {iteration}", shutdown_grace=CHECKPOINT_SHUTDOWN_GRACE_S)

    def restore(self, directory: Path, iteration: int) -> int:
        """The curriculum restores itself from a checkpoint directory; returns its iteration."""
        request = self.checkpoint_type.Request(path=str(Path(directory).resolve()), restore=True, iteration=iteration)
        response = self.call(self.checkpoint_client, request, self.params.service_timeout,
                             f"restoring the curriculum from {directory}")
        return int(response.iteration)

    # -- Collector: the sims -------------------------------------------------------------------------

    def collect(self, iteration: int, update: int, goals: Any, num_samples: int, policy: bytes,
                while_waiting: Callable[[], None] | None = None) -> CollectResult:
        """`num_samples` samples split over the sim nodes (a goal array is sent as a cloud)."""
        if isinstance(goals, np.ndarray):
            goals = goals_to_cloud(goals, frame_id=FRAME_ID)
        return self.split_collector.collect(iteration, update, goals, num_samples, policy, while_waiting)

    # -- StatsSink: /learner/policy and /learner/stats -----------------------------------------------------

    def publish_policy(self, policy: bytes, version: int) -> None:
        """The actor on /learner/policy: safetensors bytes, version = update count."""
        msg = self.policy_type(data=np.frombuffer(policy, dtype=np.uint8))
        msg.layout.dim = [self.dimension_type(label=f"safetensors v{version}", size=len(policy), stride=len(policy))]
        self.policy_pub.publish(msg)

    def publish_update(self, info: dict[str, Any], stats: dict[str, float]) -> None:
        """One DiagnosticStatus "learner" per update with the loop's numbers and every TRPO stat."""
        values = {**info, **stats, "coverage": self._coverage}
        formatted = {key: f"{value:g}" if isinstance(value, float) else value for key, value in values.items()}
        self.stats_pub.publish(diagnostic_array("learner", f"iteration {info['iteration']} update {info['update']}",
                                                self.task.name, formatted))

    # -- services ----------------------------------------------------------------------------------

    def wait_for_graph(self) -> None:
        """Wait for request_goals and at least one sim node; warn about the ones that do not appear."""
        deadline = time.monotonic() + self.params.discovery_timeout
        if not self.request_goals_client.wait_for_service(timeout_sec=self.params.discovery_timeout):
            if not ros.ok():
                raise LearnerShutdown("shut down while waiting for the curriculum and the sim nodes")
            raise LearnerError(f"{REQUEST_GOALS_SERVICE} did not appear within "
                               f"{self.params.discovery_timeout:g} s; is the curriculum node running?")
        while time.monotonic() < deadline and not all(c.service_is_ready() for c in self.collect_clients.values()):
            time.sleep(POLL_SECONDS)
        missing = [ns for ns, c in self.collect_clients.items() if not c.service_is_ready()]
        if len(missing) == len(self.collect_clients):
            raise LearnerError(f"no sim node serves collect ({', '.join(self.params.sim_namespaces)}) after "
                               f"{self.params.discovery_timeout:g} s")
        if missing:
            self.get_logger().warning(f"sim nodes not (yet) available: {', '.join(missing)}")

    def call(self, client: Any, request: Any, timeout: float, what: str, shutdown_grace: float = 0.0) -> Any:
        """A service call that raises LearnerError with a clear reason for a timeout or ok=false.

        SIGINT / SIGTERM end it with LearnerShutdown, `shutdown_grace` seconds after the signal.
        """
        def shut_down() -> bool:
            return not ros.ok() and self.context.seconds_since_shutdown() >= shutdown_grace

        ready_by = Deadline(min(timeout, self.params.discovery_timeout))
        while not client.service_is_ready():
            if shut_down():
                raise LearnerShutdown(f"{what}: shut down")
            if ready_by.expired():
                raise LearnerError(f"{what}: {client.srv_name} is not available")
            time.sleep(POLL_SECONDS)
        future = client.call_async(request)
        deadline = Deadline(timeout)  # a stopped process (SIGSTOP, suspend) does not time out its own call
        # Poll rather than block, so SIGINT / SIGTERM end a long wait promptly.
        while not future.done():
            if shut_down():
                future.cancel()
                raise LearnerShutdown(f"{what}: shut down while waiting for {client.srv_name}")
            if deadline.expired():
                future.cancel()
                raise LearnerError(f"{what}: {client.srv_name} did not reply within {timeout:g} s")
            future.wait(POLL_SECONDS)
        try:
            response = future.result(timeout=0)
        except Exception as error:  # noqa: BLE001 - cancelled or undecodable: one clear message
            raise LearnerError(f"{what}: {client.srv_name} gave no usable reply ({error})") from None
        if not response.ok:
            raise LearnerError(f"{what}: {response.error}")
        return response


def build_parser() -> argparse.ArgumentParser:
    """`learner_node --help`: every parameter as a flag, with its default and description."""
    return parameter_parser(
        LearnerParameters, "learner_node",
        "TRPO learner of goid_curriculum, owner of the outer training loop: calls "
        "/curriculum/request_goals, <sim>/collect and /curriculum/checkpoint; publishes /learner/policy "
        "and /learner/stats.")


def train_until_done(node: LearnerNode) -> int:
    """Spin the node on a thread and run the loop; 1 if it failed, 0 when done or stopped."""
    executor = ros.SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, name="learner-spin", daemon=True).start()
    try:
        done = node.run()
        node.get_logger().info(f"finished: {done} iterations complete")
    except LearnerShutdown as error:
        node.get_logger().info(f"stopped: {error}")
    except LearnerError as error:
        node.get_logger().error(str(error))
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """Console script `learner_node`: parse flags, start ROS, train, shut down on SIGINT / SIGTERM."""
    return run_node_main("learner_node", build_parser(),
                         lambda overrides: LearnerNode(parameter_overrides=overrides), argv, run=train_until_done)


if __name__ == "__main__":
    sys.exit(main())
