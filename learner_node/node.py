"""learner_node: TRPO on the ROS graph, and the owner of the paper's outer loop (procedure TRAIN).

One run (DESIGN §3, §4, §6):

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

`LearnerNode.run()` drives the loop from the calling thread; callbacks (the `/curriculum/stats`
subscription) need the node spun by an executor in another thread, as `main` and `goid train` do.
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
import torch

from goid_curriculum import ros
from goid_curriculum.pointcloud import cloud_to_goals, goals_to_cloud
from goid_curriculum.ros.shell import declare_all, non_negative, parameter, parameter_parser, positive, run_node_main
from learner_node.batch import as_experience_batch
from learner_node.checkpoint import (
    CheckpointError,
    LearnerState,
    latest_checkpoint,
    load_checkpoint,
    mark_pending_fit_published,
    save_checkpoint,
)
from learner_node.policy import GaussianActor, ValueFunction, actor_to_bytes, available_cores, torch_threads
from learner_node.trpo import RolloutSamples, TRPOConfig, compute_samples, fit_value, make_critic_optimizer, policy_step
from sim_node.tasks import TASKS, make_task

NODE_NAME = "learner"
POLICY_TOPIC = "/learner/policy"
STATS_TOPIC = "/learner/stats"
CURRICULUM_STATS_TOPIC = "/curriculum/stats"
REQUEST_GOALS_SERVICE = "/curriculum/request_goals"
CHECKPOINT_SERVICE = "/curriculum/checkpoint"
FRAME_ID = "map"
POLL_SECONDS = 0.02  # how often waits look at futures, stop requests and vanished servers
REQUEST_GOALS_RETRIES = 3  # the curriculum's bootstrap may need a moment to see the first policy


class LearnerError(RuntimeError):
    """The loop cannot go on: a service is missing, refuses, or every sim node failed."""


class LearnerShutdown(LearnerError):
    """ROS shut down (SIGINT / SIGTERM) while the learner was waiting for a reply."""


def _namespaces(v: list[str]) -> bool | str:
    if not v:
        return "needs at least one namespace"
    bad = [ns for ns in v if not ns.startswith("/")]
    return not bad or f"{bad[0]!r} is not an absolute namespace (start it with /)"


# The TRPO parameters take TRPOConfig's defaults, so the two cannot drift apart.
TRPO_DEFAULTS = TRPOConfig()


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
    policy_threads: int = parameter(0, "torch threads of the advantages and the TRPO policy step, which run "
                                    "while the sim nodes wait; 0: every core this process may use (the value "
                                    "fit runs beside the next collect on one)", non_negative)
    init_log_std: float = parameter(0.0, "initial log standard deviation of the policy")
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


def split_samples(total: int, parts: int) -> list[int]:
    """`total` samples over `parts` collectors as evenly as possible (the first ones get the remainder)."""
    if parts < 1:
        raise ValueError(f"cannot split samples over {parts} collectors")
    base, remainder = divmod(int(total), parts)
    return [base + (1 if i < remainder else 0) for i in range(parts)]


def collect_seed(seed: int, iteration: int, update: int, attempt: int, index: int) -> int:
    """A uint32 seed per collect call, from the run's seed and the call's place in the run."""
    return int(np.random.SeedSequence([seed, iteration, update, attempt, index]).generate_state(1)[0])


@dataclass
class CollectResult:
    """The batches and outcomes one update gathered from the sim nodes."""

    batches: list[Any]
    success: np.ndarray  # (episodes,) success of the episodes that finished
    lengths: np.ndarray  # (episodes,)
    achieved: np.ndarray  # (rows, goal_dim) achieved goals of every sample
    samples: int
    contributors: list[str]  # namespaces that returned a batch
    failures: list[str]  # "ns: reason" for every failed call


@dataclass
class PendingValueFit:
    """An update whose value fit has not run yet: its samples, loop numbers and policy stats."""

    samples: RolloutSamples
    info: dict[str, Any]
    stats: dict[str, float]
    checkpoint: Path | None = None  # the checkpoint that holds this fit (it is marked once published)
    publish: bool = True  # False: restored from a checkpoint whose run already published these stats


class LearnerNode(ros.Node):
    """The learner node: owns the actor, the critic and the outer loop of training."""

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
        # Seeded initialisation without touching the process's global torch RNG (other nodes share it).
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.params.seed)
            self.actor = GaussianActor(self.task.obs_dim, self.task.act_dim,
                                       init_log_std=self.params.init_log_std)
            self.critic = ValueFunction(self.task.obs_dim)
        self.optimizer = make_critic_optimizer(self.critic, self.config)
        self.value_generator = torch.Generator().manual_seed(self.params.seed)
        self.numpy_rng = np.random.default_rng(self.params.seed)
        self.iteration = 0  # last complete outer iteration
        self.updates = 0  # TRPO updates so far: the policy version
        self.visited = np.zeros((0, self.task.goal_dim), dtype=np.float32)
        self.total_samples = 0
        self.resumed_from: Path | None = None
        self.started = False
        # Goals the curriculum served for the iteration after the last one trained (see close_last_iteration).
        self.next_goals: tuple[int, Any] | None = None
        self.coverage = float("nan")
        self.curriculum_stats: dict[str, str] = {}
        self.dead_sims: dict[str, bool] = {}  # namespace -> seen gone since it failed
        self.pending_fit: PendingValueFit | None = None  # the last update's value fit, run during the next collect

        self.policy_type = ros.get_type("std_msgs/msg/UInt8MultiArray")
        self.dimension_type = ros.get_type("std_msgs/msg/MultiArrayDimension")
        self.diagnostic_array_type = ros.get_type("diagnostic_msgs/msg/DiagnosticArray")
        self.diagnostic_status_type = ros.get_type("diagnostic_msgs/msg/DiagnosticStatus")
        self.key_value_type = ros.get_type("diagnostic_msgs/msg/KeyValue")
        self.collect_type = ros.get_type("goid_interfaces/srv/Collect")
        self.request_goals_type = ros.get_type("goid_interfaces/srv/RequestGoals")
        self.checkpoint_type = ros.get_type("goid_interfaces/srv/Checkpoint")

        self.policy_pub = self.create_publisher(self.policy_type, POLICY_TOPIC, ros.qos.LATCHED)
        self.stats_pub = self.create_publisher(self.diagnostic_array_type, STATS_TOPIC, ros.qos.DEFAULT)
        self.create_subscription(self.diagnostic_array_type, CURRICULUM_STATS_TOPIC, self.on_curriculum_stats,
                                 ros.qos.DEFAULT)
        self.request_goals_client = self.create_client(self.request_goals_type, REQUEST_GOALS_SERVICE)
        self.checkpoint_client = self.create_client(self.checkpoint_type, CHECKPOINT_SERVICE)
        self.collect_clients = {ns: self.create_client(self.collect_type, f"{ns.rstrip('/')}/collect")
                                for ns in self.params.sim_namespaces}
        self.get_logger().info(
            f"{self.task.name}: {self.params.iterations} iterations x {self.params.updates_per_iteration} "
            f"updates x {self.samples_per_update} samples from {', '.join(self.params.sim_namespaces)}, "
            f"policy step on {self.policy_threads} threads; "
            f"checkpoints {'in ' + self.params.checkpoint_dir if self.params.checkpoint_dir else 'off'}")

    # -- callbacks ---------------------------------------------------------------------------------

    def on_curriculum_stats(self, msg: Any) -> None:
        """Keep the curriculum's latest stats; coverage goes into the progress reports."""
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            self.curriculum_stats = values
            try:
                self.coverage = float(values.get("coverage", "nan"))
            except ValueError:
                pass

    # -- the loop ----------------------------------------------------------------------------------

    def run(self, iterations: int | None = None, progress: Callable[[dict[str, Any]], None] | None = None,
            stop: threading.Event | None = None) -> int:
        """Train until `iterations` outer iterations are complete; returns how many are (resumed ones too).

        `iterations` defaults to the parameter.
        `progress(info)` gets a dict per update (`event: "update"`), per iteration (`event: "iteration"`)
        and once after the bootstrap or the resume: iteration, update, success_rate, samples_per_second,
        coverage (NaN until the curriculum reports it), elapsed seconds, the update's KL, entropy, etc.
        Setting `stop` (or a ROS shutdown) ends the run after the current update; an unfinished
        iteration is not checkpointed and is redone on resume.
        """
        target = self.params.iterations if iterations is None else int(iterations)
        start = time.monotonic()

        def stopped() -> bool:
            return (stop is not None and stop.is_set()) or not ros.ok()

        def report(info: dict[str, Any]) -> None:
            if progress is not None:
                progress({**info, "iterations": target, "coverage": self.coverage,
                          "elapsed": time.monotonic() - start})

        self.wait_for_graph()
        if not self.started:
            self.started = True
            if self.params.resume and self.restore():
                self.publish_policy()
                report({"event": "resumed", "iteration": self.iteration, "update": 0,
                        "updates": self.updates, "checkpoint": str(self.resumed_from)})
            else:
                self.publish_policy()
                if self.iteration == 0:
                    self.bootstrap()
                    report({"event": "bootstrap", "iteration": 0, "update": 0,
                            "updates": self.updates, "visited": len(self.visited)})
        first_iteration, samples_at_start = self.iteration, self.total_samples
        while self.iteration < target and not stopped():
            iteration = self.iteration + 1
            goals_cloud = self.request_goals(iteration)
            visited_parts: list[np.ndarray] = []
            iteration_successes: list[np.ndarray] = []
            for update in range(1, self.params.updates_per_iteration + 1):
                if stopped():
                    self.finish_value_fit()
                    return self.iteration
                info = self.update(iteration, update, goals_cloud, visited_parts, iteration_successes)
                report({"event": "update", **info})
            # The iteration's last value fit runs during the next iteration's first collect; the
            # checkpoint holds its samples (resume runs it first), so no core waits for it here.
            self.visited = (np.concatenate(visited_parts) if visited_parts
                            else np.zeros((0, self.task.goal_dim), np.float32))
            self.iteration = iteration
            self.checkpoint()
            successes = np.concatenate(iteration_successes) if iteration_successes else np.zeros(0)
            success_rate = float(successes.mean()) if successes.size else float("nan")
            self.log_progress(iteration, target, success_rate, start, first_iteration, samples_at_start)
            report({"event": "iteration", "iteration": iteration, "update": self.params.updates_per_iteration,
                    "updates": self.updates, "success_rate": success_rate,
                    "samples_per_second": float("nan")})
        self.finish_value_fit()  # the critic in memory is fitted on every batch when run returns
        if self.iteration >= target and not stopped():
            self.close_last_iteration()
        return self.iteration

    def log_progress(self, iteration: int, target: int, success_rate: float, start: float,
                     first_iteration: int, samples_at_start: int) -> None:
        """One INFO line per iteration: what `goid launch` and `ros2 run` users watch."""
        elapsed = time.monotonic() - start
        done = iteration - first_iteration
        eta = elapsed / max(done, 1) * (target - iteration)
        rate = (self.total_samples - samples_at_start) / max(elapsed, 1e-9)
        self.get_logger().info(
            f"iteration {iteration}/{target}: success {success_rate:.2f}, coverage {self.coverage:.2f}, "
            f"{self.total_samples:,} samples, {rate:,.0f} samples/s, ETA {int(eta // 60)}:{int(eta % 60):02d}")

    def close_last_iteration(self) -> None:
        """Ask for iteration N + 1's goals so the curriculum labels iteration N and logs its coverage.

        The curriculum closes an iteration when the next one's goals are requested (DESIGN §3); without
        this the bag would lack the last labeling. The goals are kept for a later `run` that goes on.
        """
        iteration = self.iteration + 1
        try:
            self.next_goals = (iteration, self.request_goals(iteration))
        except LearnerError as error:
            self.get_logger().warning(f"could not close iteration {self.iteration}: {error}")

    def update(self, iteration: int, update: int, goals_cloud: Any, visited_parts: list[np.ndarray],
               iteration_successes: list[np.ndarray]) -> dict[str, Any]:
        """One update of an iteration: collect from every sim node, the TRPO policy step, publish the policy.

        The value fit on this update's samples waits in `pending_fit` and runs while the sim nodes
        collect the next update's samples (the next collect needs only the new policy; the next
        advantages need the fitted critic, so the fit always finishes first): the same computation as
        fitting at once, in the shadow of the simulation. Its stats go out on /learner/stats when it is done.
        """
        t0 = time.monotonic()
        result = self.collect(iteration, update, goals_cloud, self.samples_per_update,
                              while_waiting=self.finish_value_fit)
        self.finish_value_fit()  # in case the collect did not wait (a pending fit must precede the advantages)
        t1 = time.monotonic()
        # Every core by default: the sims are idle now (ant policy step 0.20 -> 0.11 s on 2 cores). On a
        # machine shared with other runs, set policy_threads 1: there two threads were 1.4-2x slower.
        with torch_threads(self.policy_threads):
            samples = compute_samples(result.batches, self.critic, self.config.gamma, self.config.lam)
            stats = policy_step(self.actor, samples, self.config)
        t2 = time.monotonic()
        self.updates += 1
        self.total_samples += result.samples
        self.publish_policy()
        share = max(1, self.params.visited_points // self.params.updates_per_iteration)
        if len(result.achieved):
            pick = self.numpy_rng.choice(len(result.achieved), size=min(share, len(result.achieved)),
                                         replace=False)
            visited_parts.append(result.achieved[pick])
        iteration_successes.append(result.success)
        success_rate = float(result.success.mean()) if result.success.size else float("nan")
        info = {
            "iteration": iteration, "update": update, "updates": self.updates,
            # Sparse indicator reward that ends the episode: an episode's return is its success.
            "return": success_rate, "success_rate": success_rate, "episodes": int(result.success.size),
            "episode_length": float(result.lengths.mean()) if result.lengths.size else float("nan"),
            "samples": result.samples, "total_samples": self.total_samples,
            "samples_per_second": result.samples / max(t2 - t0, 1e-9),
            "collect_seconds": t1 - t0, "policy_seconds": t2 - t1, "sim_nodes": len(set(result.contributors)),
            "kl": stats["train/kl"], "entropy": stats["train/entropy"],
            "line_search_success": stats["train/line_search_success"],
            "explained_variance": stats["train/explained_variance"],
        }
        self.pending_fit = PendingValueFit(samples, info, stats)
        return info

    def finish_value_fit(self) -> None:
        """Run the pending value fit, if any, and publish that update's /learner/stats."""
        pending, self.pending_fit = self.pending_fit, None
        if pending is None:
            return
        start = time.monotonic()
        # One thread beside the sims' MuJoCo threads: two made the point mass's small Adam steps 8x slower.
        with torch_threads(1):
            fit_stats = fit_value(self.critic, self.optimizer, pending.samples, self.config, self.value_generator)
        seconds = time.monotonic() - start
        if not pending.publish:
            return
        # update_seconds: the TRPO work of the update (policy step + value fit), wherever it ran.
        info = {**pending.info, "value_fit_seconds": seconds,
                "update_seconds": pending.info["policy_seconds"] + seconds}
        self.publish_stats(info, {**pending.stats, **fit_stats})
        if pending.checkpoint is not None:
            mark_pending_fit_published(pending.checkpoint)

    def bootstrap(self) -> None:
        """Initial-policy rollouts (no update); their achieved goals are iteration 1's visited states."""
        samples = self.params.bootstrap_samples or self.samples_per_update
        # Episodes need goals to be conditioned on; before any curriculum, uniform feasible ones.
        goals = self.task.sample_feasible(max(1, self.params.num_goid + self.params.num_easy), self.numpy_rng)
        cloud = goals_to_cloud(goals, frame_id=FRAME_ID)
        result = self.collect(0, 0, cloud, samples)
        self.visited = self.subsample(result.achieved, self.params.visited_points)
        self.get_logger().info(f"bootstrap: {result.samples} samples of the initial policy, "
                               f"{len(self.visited)} visited states for the curriculum")

    def subsample(self, points: np.ndarray, count: int) -> np.ndarray:
        """At most `count` rows of points, drawn without replacement."""
        if len(points) <= count:
            return points.astype(np.float32)
        return points[self.numpy_rng.choice(len(points), size=count, replace=False)].astype(np.float32)

    # -- services ----------------------------------------------------------------------------------

    def wait_for_graph(self) -> None:
        """Wait for request_goals and at least one sim node; warn about the ones that do not appear."""
        deadline = time.monotonic() + self.params.discovery_timeout
        if not self.request_goals_client.wait_for_service(timeout_sec=self.params.discovery_timeout):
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

    def call(self, client: Any, request: Any, timeout: float, what: str) -> Any:
        """A service call that raises LearnerError with a clear reason for a timeout or ok=false."""
        if not client.wait_for_service(timeout_sec=min(timeout, self.params.discovery_timeout)):
            if not ros.ok():
                raise LearnerShutdown(f"{what}: shut down")
            raise LearnerError(f"{what}: {client.srv_name} is not available")
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        # Poll rather than block, so SIGINT / SIGTERM end a long wait promptly.
        while not future.done():
            if not ros.ok():
                future.cancel()
                raise LearnerShutdown(f"{what}: shut down while waiting for {client.srv_name}")
            if time.monotonic() > deadline:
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

    def request_goals(self, iteration: int) -> Any:
        """Goals for `iteration` from the curriculum (which first closes iteration - 1)."""
        if self.next_goals is not None and self.next_goals[0] == iteration:
            return self.next_goals[1]
        request = self.request_goals_type.Request(
            iteration=iteration, num_goid=self.params.num_goid, num_easy=self.params.num_easy,
            visited=goals_to_cloud(self.visited, frame_id=FRAME_ID))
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

    def collect(self, iteration: int, update: int, goals_cloud: Any, num_samples: int,
                while_waiting: Callable[[], None] | None = None) -> CollectResult:
        """`num_samples` samples from the sim nodes in parallel; a failed node's share goes to the rest.

        `while_waiting()` runs once, right after the first requests are out (the learner's own work
        done while the sims simulate).

        A node fails when its call times out (collect_timeout), answers ok=false, or its service
        disappears from the graph while it is collecting. Failed nodes are skipped until they are seen
        gone and back, or until the next iteration. Raises LearnerError if no node is left.
        """
        policy = np.frombuffer(actor_to_bytes(self.actor, self.updates), dtype=np.uint8)
        if update == 1:
            self.dead_sims.clear()  # a new iteration retries every node
        batches: list[Any] = []
        successes, lengths, achieved, contributors, failures = [], [], [], [], []
        remaining, attempt = num_samples, 0
        while remaining > 0:
            alive = [ns for ns in self.params.sim_namespaces if self.sim_available(ns)]
            if not alive:
                raise LearnerError(f"iteration {iteration} update {update}: no sim node left to collect "
                                   f"{remaining} samples ({'; '.join(failures) or 'none available'})")
            shares = split_samples(remaining, len(alive))
            pending: dict[str, tuple[Any, int]] = {}
            for index, (ns, share) in enumerate(zip(alive, shares)):
                if share == 0:
                    continue
                request = self.collect_type.Request(
                    policy=policy, iteration=iteration, goals=goals_cloud, num_samples=share,
                    seed=collect_seed(self.params.seed, iteration, update, attempt, index))
                pending[ns] = (self.collect_clients[ns].call_async(request), share)
            deadline = time.monotonic() + self.params.collect_timeout
            if while_waiting is not None:
                while_waiting()
                while_waiting = None
            while any(not future.done() for future, _ in pending.values()):
                if not ros.ok():
                    for future, _share in pending.values():
                        future.cancel()
                    raise LearnerShutdown(f"iteration {iteration} update {update}: shut down while collecting")
                if time.monotonic() > deadline:
                    break
                for ns, (future, _share) in pending.items():
                    # A node that left the graph mid-collect will never answer.
                    if not future.done() and not self.collect_clients[ns].service_is_ready():
                        future.cancel()
                # Wake as soon as a reply lands (a sleep would add half a poll period per update).
                waiting = [future for future, _share in pending.values() if not future.done()]
                if waiting:
                    waiting[0].wait(POLL_SECONDS)
            for ns, (future, share) in pending.items():
                reason = None
                if future.cancelled():
                    reason = "left the graph during collect"
                elif not future.done():
                    future.cancel()
                    reason = f"no reply within {self.params.collect_timeout:g} s"
                else:
                    try:
                        response = future.result(timeout=0)
                    except Exception as error:  # noqa: BLE001 - a bad reply is one more failed node
                        response, reason = None, f"bad reply ({error})"
                    if response is not None and not response.ok:
                        reason = f"refused: {response.error}"
                if reason is not None:
                    failures.append(f"{ns}: {reason}")
                    self.dead_sims[ns] = False
                    self.get_logger().warning(f"collect from {ns} failed ({reason}); its {share} samples go "
                                              "to the other sim nodes")
                    continue
                batch = as_experience_batch(response.batch)
                batches.append(batch)
                successes.append(np.asarray(response.outcomes.success, dtype=np.float64))
                lengths.append(np.asarray(response.outcomes.lengths, dtype=np.float64))
                achieved.append(batch.achieved_goals)
                contributors.append(ns)
                remaining -= share
            attempt += 1
        return CollectResult(
            batches=batches,
            success=np.concatenate(successes) if successes else np.zeros(0),
            lengths=np.concatenate(lengths) if lengths else np.zeros(0),
            achieved=np.concatenate(achieved) if achieved else np.zeros((0, self.task.goal_dim), np.float32),
            samples=sum(b.num_steps * b.num_envs for b in batches), contributors=contributors,
            failures=failures)

    def sim_available(self, ns: str) -> bool:
        """Whether to ask this sim node now: its service is matched and it has not failed lately."""
        ready = self.collect_clients[ns].service_is_ready()
        if ns in self.dead_sims:
            if not ready:
                self.dead_sims[ns] = True  # seen gone: a later reappearance is a restarted node
                return False
            if not self.dead_sims[ns]:
                return False
            del self.dead_sims[ns]
            self.get_logger().info(f"sim node {ns} is back")
        return ready

    # -- publishing --------------------------------------------------------------------------------

    def publish_policy(self) -> None:
        """The actor on /learner/policy: safetensors bytes, version = update count."""
        data = actor_to_bytes(self.actor, self.updates)
        msg = self.policy_type(data=np.frombuffer(data, dtype=np.uint8))
        msg.layout.dim = [self.dimension_type(label=f"safetensors v{self.updates}", size=len(data),
                                              stride=len(data))]
        self.policy_pub.publish(msg)

    def publish_stats(self, info: dict[str, Any], stats: dict[str, float]) -> None:
        """One DiagnosticStatus "learner" per update with the loop's numbers and every TRPO stat."""
        values = {key: value for key, value in info.items()}
        values.update(stats)
        values["coverage"] = self.coverage
        key_values = [self.key_value_type(key=key, value=f"{value:g}" if isinstance(value, float) else str(value))
                      for key, value in values.items()]
        status = self.diagnostic_status_type(
            level=self.diagnostic_status_type.OK, name="learner",
            message=f"iteration {info['iteration']} update {info['update']}", hardware_id=self.task.name,
            values=key_values)
        msg = self.diagnostic_array_type(status=[status])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        self.stats_pub.publish(msg)

    # -- checkpoints -------------------------------------------------------------------------------

    def learner_state(self) -> LearnerState:
        """The state a checkpoint stores."""
        pending = self.pending_fit
        return LearnerState(
            iteration=self.iteration, updates=self.updates, actor=self.actor, critic=self.critic,
            optimizer=self.optimizer, value_generator=self.value_generator, numpy_rng=self.numpy_rng,
            visited=self.visited, extra={"total_samples": self.total_samples, "env": self.task.name,
                                         "seed": self.params.seed},
            pending_samples=pending.samples if pending else None,
            pending_record={"info": pending.info, "stats": pending.stats} if pending else None)

    def checkpoint(self) -> Path | None:
        """Checkpoint the completed iteration (learner + curriculum); a failure is logged, not fatal."""
        if not self.params.checkpoint_dir:
            return None

        def save_curriculum(directory: Path) -> None:
            request = self.checkpoint_type.Request(path=str(directory.resolve()), restore=False,
                                                   iteration=self.iteration)
            self.call(self.checkpoint_client, request, self.params.service_timeout,
                      f"saving the curriculum for iteration {self.iteration}")

        try:
            path = save_checkpoint(self.params.checkpoint_dir, self.learner_state(), save_curriculum)
        except (LearnerError, OSError) as error:
            self.get_logger().error(f"checkpoint of iteration {self.iteration} not written: {error}")
            return None
        if self.pending_fit is not None:
            self.pending_fit.checkpoint = path
        self.get_logger().info(f"checkpoint: iteration {self.iteration} in {path}")
        return path

    def restore(self) -> bool:
        """Load the last complete checkpoint and restore the curriculum from it; False if there is none."""
        if not self.params.checkpoint_dir:
            raise LearnerError("resume: true needs checkpoint_dir")
        try:
            directory = latest_checkpoint(self.params.checkpoint_dir)
        except CheckpointError as error:
            raise LearnerError(f"resume: {error}") from None
        if directory is None:
            self.get_logger().warning(f"resume: no complete checkpoint in {self.params.checkpoint_dir}; "
                                      "starting from scratch")
            return False
        state = load_checkpoint(directory, lambda critic: make_critic_optimizer(critic, self.config))
        if (state.actor.obs_dim, state.actor.act_dim) != (self.task.obs_dim, self.task.act_dim):
            raise LearnerError(f"resume: {directory} holds a policy for obs_dim {state.actor.obs_dim}, act_dim "
                               f"{state.actor.act_dim}; {self.task.name} needs {self.task.obs_dim}, "
                               f"{self.task.act_dim}")
        request = self.checkpoint_type.Request(path=str(directory.resolve()), restore=True,
                                               iteration=state.iteration)
        response = self.call(self.checkpoint_client, request, self.params.service_timeout,
                             f"restoring the curriculum from {directory}")
        if int(response.iteration) != state.iteration:
            raise LearnerError(f"resume: the curriculum restored iteration {response.iteration}, "
                               f"the learner's checkpoint is iteration {state.iteration}")
        self.actor, self.critic, self.optimizer = state.actor, state.critic, state.optimizer
        self.value_generator, self.numpy_rng = state.value_generator, state.numpy_rng
        self.iteration, self.updates, self.visited = state.iteration, state.updates, state.visited
        self.total_samples = int(state.extra.get("total_samples", 0))
        self.pending_fit = None
        if state.pending_samples is not None:  # runs during the first collect, as it would have
            self.pending_fit = PendingValueFit(state.pending_samples, state.pending_record["info"],
                                               state.pending_record["stats"], checkpoint=directory,
                                               publish=not state.pending_published)
        self.resumed_from = directory
        self.get_logger().info(f"resumed from {directory}: iteration {self.iteration}, {self.updates} updates")
        return True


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
