"""The paper's outer loop (procedure TRAIN) as plain code over three small protocols; no ROS here.

    trainer = Trainer(config, task, goals=..., collector=..., stats=..., log=...)
    trainer.run()            # bootstrap (or resume), then for i = 1..N: request goals, K updates, checkpoint

One iteration i, top to bottom (docs/design.md §4, §6):

1. `goals.request_goals(i, visited)`: the curriculum's goals for i (it closes i - 1 first).
2. K times: `collector.collect(...)` a batch with the current policy, advantages by GAE with the
   critic, the TRPO policy step, `stats.publish_policy`. The value fit of each update runs while the
   collector gathers the next update's samples (`while_waiting`), an iteration's last during the
   next iteration's first collect: the same numbers as fitting at once, in the shadow of the sims.
3. The checkpoint of iteration i (learner state + `goals.save`), then the next iteration.

`learner_node.node.LearnerNode` implements the protocols with service clients and topics;
`tests/test_training.py` with fakes. `SplitCollector` spreads one collect over several sims and
gives a failed sim's share to the others.
"""

from __future__ import annotations

import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from goid_curriculum.common.cores import torch_threads
from goid_curriculum.common.experience import ExperienceBatch, as_experience_batch
from goid_curriculum.common.policy import HIDDEN_SIZES, GaussianActor, actor_to_bytes
from goid_curriculum.common.tasks import Task
from learner_node.checkpoint import (
    CheckpointError,
    LearnerState,
    latest_checkpoint,
    load_checkpoint,
    mark_pending_fit_published,
    save_checkpoint,
)
from learner_node.critic import critic_kind, make_critic
from learner_node.trpo import RolloutSamples, TRPOConfig, compute_samples, fit_value, make_critic_optimizer, policy_step


class LearnerError(RuntimeError):
    """The loop cannot go on: a service is missing, refuses, or every sim failed."""


class LearnerShutdown(LearnerError):
    """Shut down (SIGINT / SIGTERM) while waiting for a reply."""


# A wait polls every few tens of ms; a longer gap between two polls means the process was not running.
PAUSE_GAP_S = 5.0


class PauseClock:
    """Time a polling loop's process was stopped (SIGSTOP, Ctrl-Z, a suspended machine).

    `tick()` at every poll returns the stop that just ended: a gap of more than `pause_gap` seconds
    since the last tick, less the loop's own `poll` period (0.0 for an ordinary gap).
    """

    def __init__(self, pause_gap: float = PAUSE_GAP_S, poll: float = 0.0, clock: Callable[[], float] = time.monotonic):
        self.clock, self.pause_gap, self.poll = clock, float(pause_gap), float(poll)
        self.last = clock()

    def tick(self) -> float:
        """Seconds stopped since the last tick (0.0 when the gap was an ordinary one)."""
        now = self.clock()
        gap, self.last = now - self.last, now
        return gap - self.poll if gap > self.pause_gap else 0.0


class Deadline:
    """A timeout that does not count the time the process was stopped (SIGSTOP, Ctrl-Z, a suspended machine).

    Waits ask `expired()` at every poll; a gap of more than `pause_gap` seconds between two asks moves
    the end by the gap (a `PauseClock`), so a run stopped for an hour does not time out the call it was
    waiting on.
    """

    def __init__(self, seconds: float, pause_gap: float = PAUSE_GAP_S, clock: Callable[[], float] = time.monotonic):
        self.pauses = PauseClock(pause_gap, clock=clock)
        self.end = self.pauses.last + float(seconds)

    def expired(self) -> bool:
        """True once `seconds` of running time have passed since the deadline was made."""
        self.end += self.pauses.tick()
        return self.pauses.last > self.end


# -- the three protocols ------------------------------------------------------------------------------


class GoalSource(Protocol):
    """The curriculum, as the loop sees it."""

    def request_goals(self, iteration: int, visited: np.ndarray) -> Any:
        """The goal set for `iteration` (opaque to the loop: handed to the collector as is)."""

    def save(self, directory: Path, iteration: int) -> None:
        """Write the curriculum's state of `iteration` into the checkpoint directory being made."""

    def restore(self, directory: Path, iteration: int) -> int:
        """Restore the curriculum from a checkpoint directory; returns the iteration it restored."""

    def coverage(self) -> float:
        """The last coverage the curriculum measured (NaN before the first)."""


@dataclass
class CollectResult:
    """The batches and outcomes one collect gathered."""

    batches: list[ExperienceBatch]
    success: np.ndarray  # (episodes,) success of the episodes that finished
    lengths: np.ndarray  # (episodes,)
    achieved: np.ndarray  # (rows, goal_dim) achieved goals of every sample
    samples: int
    contributors: list[str] = field(default_factory=list)  # the sims that returned a batch
    failures: list[str] = field(default_factory=list)  # "sim: reason" for every failed call


class Collector(Protocol):
    """The sims, as the loop sees them."""

    def collect(self, iteration: int, update: int, goals: Any, num_samples: int, policy: bytes,
                while_waiting: Callable[[], None] | None = None) -> CollectResult:
        """`num_samples` samples with the policy (actor bytes) on `goals` (a goal set, or an (N, d) array).

        `while_waiting()` runs once while the sims simulate.
        """


class StatsSink(Protocol):
    """Where the loop's outputs go (the node: `/learner/policy`, `/learner/stats`)."""

    def publish_policy(self, policy: bytes, version: int) -> None:
        """The current actor (safetensors bytes) and its version (the update count)."""

    def publish_update(self, info: dict[str, Any], stats: dict[str, float]) -> None:
        """One update's loop numbers and TRPO statistics, once its value fit is done."""


class Logger(Protocol):
    """What the loop logs with (a node's logger, or `logging.getLogger`)."""

    def info(self, message: str) -> None: ...  # noqa: D102

    def warning(self, message: str) -> None: ...  # noqa: D102

    def error(self, message: str) -> None: ...  # noqa: D102


# -- the loop's settings ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainConfig:
    """The outer loop's numbers (the node's parameters of the same names)."""

    iterations: int = 500  # outer iterations N (paper: 500)
    updates_per_iteration: int = 5  # TRPO updates K per iteration (paper: 5)
    samples_per_update: int = 20_000
    bootstrap_samples: int = 0  # 0: samples_per_update
    num_goid: int = 200
    num_easy: int = 100
    visited_points: int = 2000  # achieved goals (subsampled) handed to request_goals
    seed: int = 0
    init_log_std: float = 0.0
    actor_hidden_sizes: tuple[int, ...] = HIDDEN_SIZES
    actor_init: str = "paper"  # the actor's initial weights: ACTOR_INITS
    policy_threads: int = 1  # torch threads of the advantages and the policy step
    checkpoint_dir: str = ""  # empty: no checkpoints
    resume: bool = False
    trpo: TRPOConfig = TRPOConfig()


@dataclass
class PendingValueFit:
    """An update whose value fit has not run yet: its samples, loop numbers and policy stats."""

    samples: RolloutSamples
    info: dict[str, Any]
    stats: dict[str, float]
    checkpoint: Path | None = None  # the checkpoint that holds this fit (it is marked once published)
    publish: bool = True  # False: restored from a checkpoint whose run already published these stats


def collect_seed(seed: int, iteration: int, update: int, attempt: int, index: int) -> int:
    """A uint32 seed per collect call, from the run's seed and the call's place in the run."""
    return int(np.random.SeedSequence([seed, iteration, update, attempt, index]).generate_state(1)[0])


class Trainer:
    """The actor, the critic, their optimiser and random streams, and the outer loop over them."""

    def __init__(self, config: TrainConfig, task: Task, goals: GoalSource, collector: Collector, stats: StatsSink,
                 log: Logger):
        self.config, self.task = config, task
        self.goals, self.collector, self.stats, self.log = goals, collector, stats, log
        # Seeded initialisation without touching the process's global torch RNG (other nodes share it).
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.actor = GaussianActor(task.obs_dim, task.act_dim, config.actor_hidden_sizes,
                                       init_log_std=config.init_log_std, init=config.actor_init)
            self.critic = make_critic(config.trpo.value_baseline, task.obs_dim)
        self.optimizer = make_critic_optimizer(self.critic, config.trpo)
        self.value_generator = torch.Generator().manual_seed(config.seed)
        self.numpy_rng = np.random.default_rng(config.seed)
        self.iteration = 0  # last complete outer iteration
        self.updates = 0  # TRPO updates so far: the policy version
        self.visited = np.zeros((0, task.goal_dim), dtype=np.float32)
        self.total_samples = 0
        self.resumed_from: Path | None = None
        self.started = False
        self.next_goals: tuple[int, Any] | None = None  # goals served for the iteration after the last one
        self.pending_fit: PendingValueFit | None = None  # the last update's value fit, run during the next collect

    def run(self, iterations: int | None = None, progress: Callable[[dict[str, Any]], None] | None = None,
            stop: threading.Event | None = None, should_stop: Callable[[], bool] = lambda: False) -> int:
        """Train until `iterations` (default: the config's) outer iterations are complete; returns how many are.

        `progress(info)` gets a dict per update (`event: "update"`), per iteration (`"iteration"`) and
        once after the bootstrap or the resume. `stop` (or `should_stop()`) ends the run after the
        current update; an unfinished iteration is not checkpointed and is redone on resume.
        """
        target = self.config.iterations if iterations is None else int(iterations)
        start = time.monotonic()

        def stopped() -> bool:
            return (stop is not None and stop.is_set()) or should_stop()

        def report(info: dict[str, Any]) -> None:
            if progress is not None:
                progress({**info, "iterations": target, "coverage": self.goals.coverage(),
                          "elapsed": time.monotonic() - start})

        if not self.started:
            self.started = True
            if self.config.resume and self.restore():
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
            goals = self.request_goals(iteration)
            visited_parts: list[np.ndarray] = []
            iteration_successes: list[np.ndarray] = []
            for update in range(1, self.config.updates_per_iteration + 1):
                if stopped():
                    self.finish_value_fit()
                    return self.iteration
                info = self.update(iteration, update, goals, visited_parts, iteration_successes)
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
            report({"event": "iteration", "iteration": iteration, "update": self.config.updates_per_iteration,
                    "updates": self.updates, "success_rate": success_rate, "samples_per_second": float("nan")})
        self.finish_value_fit()  # the critic in memory is fitted on every batch when run returns
        if self.iteration >= target and not stopped():
            self.close_last_iteration()
        return self.iteration

    def log_progress(self, iteration: int, target: int, success_rate: float, start: float,
                     first_iteration: int, samples_at_start: int) -> None:
        """One INFO line per iteration: what `goid launch` and `ros2 run` users watch."""
        elapsed = time.monotonic() - start
        eta = elapsed / max(iteration - first_iteration, 1) * (target - iteration)
        rate = (self.total_samples - samples_at_start) / max(elapsed, 1e-9)
        self.log.info(
            f"iteration {iteration}/{target}: success {success_rate:.2f}, coverage {self.goals.coverage():.2f}, "
            f"{self.total_samples:,} samples, {rate:,.0f} samples/s, ETA {int(eta // 60)}:{int(eta % 60):02d}")

    def request_goals(self, iteration: int) -> Any:
        """The curriculum's goals for `iteration` (served already if `close_last_iteration` asked)."""
        if self.next_goals is not None and self.next_goals[0] == iteration:
            return self.next_goals[1]
        return self.goals.request_goals(iteration, self.visited)

    def close_last_iteration(self) -> None:
        """Ask for iteration N + 1's goals so the curriculum labels iteration N and logs its coverage.

        The curriculum closes an iteration when the next one's goals are requested (docs/design.md §3);
        without this the bag would lack the last labeling. The goals are kept for a later `run`.
        """
        iteration = self.iteration + 1
        try:
            self.next_goals = (iteration, self.goals.request_goals(iteration, self.visited))
        except LearnerError as error:
            self.log.warning(f"could not close iteration {self.iteration}: {error}")

    def policy_bytes(self) -> bytes:
        """The actor as the sims and `/learner/policy` take it."""
        return actor_to_bytes(self.actor, self.updates)

    def publish_policy(self) -> None:
        """The current actor to the stats sink, version = update count."""
        self.stats.publish_policy(self.policy_bytes(), self.updates)

    def update(self, iteration: int, update: int, goals: Any, visited_parts: list[np.ndarray],
               iteration_successes: list[np.ndarray]) -> dict[str, Any]:
        """One update: collect, the TRPO policy step, publish the policy; the value fit waits in `pending_fit`.

        The pending fit runs while the collector gathers the next update's samples (the next collect
        needs only the new policy; the next advantages need the fitted critic, so the fit always
        finishes first).
        """
        t0 = time.monotonic()
        result = self.collector.collect(iteration, update, goals, self.config.samples_per_update,
                                        self.policy_bytes(), while_waiting=self.finish_value_fit)
        self.finish_value_fit()  # in case the collect did not wait (a pending fit must precede the advantages)
        t1 = time.monotonic()
        # Every core by default: the sims are idle now (ant policy step 0.20 -> 0.11 s on 2 cores).
        with torch_threads(self.config.policy_threads):
            trpo = self.config.trpo
            samples = compute_samples(result.batches, self.critic, trpo.gamma, trpo.lam, trpo.bootstrap_timeouts)
            stats = policy_step(self.actor, samples, self.config.trpo)
        t2 = time.monotonic()
        self.updates += 1
        self.total_samples += result.samples
        self.publish_policy()
        share = max(1, self.config.visited_points // self.config.updates_per_iteration)
        if len(result.achieved):
            pick = self.numpy_rng.choice(len(result.achieved), size=min(share, len(result.achieved)), replace=False)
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
        """Run the pending value fit, if any, and publish that update's stats."""
        pending, self.pending_fit = self.pending_fit, None
        if pending is None:
            return
        start = time.monotonic()
        # One thread beside the sims' MuJoCo threads: two made the point mass's small Adam steps 8x slower.
        with torch_threads(1):
            fit_stats = fit_value(self.critic, self.optimizer, pending.samples, self.config.trpo,
                                  self.value_generator)
        seconds = time.monotonic() - start
        if not pending.publish:
            return
        # update_seconds: the TRPO work of the update (policy step + value fit), wherever it ran.
        info = {**pending.info, "value_fit_seconds": seconds,
                "update_seconds": pending.info["policy_seconds"] + seconds}
        self.stats.publish_update(info, {**pending.stats, **fit_stats})
        if pending.checkpoint is not None:
            mark_pending_fit_published(pending.checkpoint)

    def bootstrap(self) -> None:
        """Initial-policy rollouts (no update); their achieved goals are iteration 1's visited states."""
        samples = self.config.bootstrap_samples or self.config.samples_per_update
        # Episodes need goals to be conditioned on; before any curriculum, uniform feasible ones.
        goals = self.task.sample_feasible(max(1, self.config.num_goid + self.config.num_easy), self.numpy_rng)
        result = self.collector.collect(0, 0, goals, samples, self.policy_bytes())
        self.visited = self.subsample(result.achieved, self.config.visited_points)
        self.log.info(f"bootstrap: {result.samples} samples of the initial policy, "
                      f"{len(self.visited)} visited states for the curriculum")

    def subsample(self, points: np.ndarray, count: int) -> np.ndarray:
        """At most `count` rows of points, drawn without replacement."""
        if len(points) <= count:
            return points.astype(np.float32)
        return points[self.numpy_rng.choice(len(points), size=count, replace=False)].astype(np.float32)

    # -- checkpoints -------------------------------------------------------------------------------------

    def learner_state(self) -> LearnerState:
        """The state a checkpoint stores."""
        pending = self.pending_fit
        return LearnerState(
            iteration=self.iteration, updates=self.updates, actor=self.actor, critic=self.critic,
            optimizer=self.optimizer, value_generator=self.value_generator, numpy_rng=self.numpy_rng,
            visited=self.visited, extra={"total_samples": self.total_samples, "env": self.task.name,
                                         "seed": self.config.seed},
            pending_samples=pending.samples if pending else None,
            pending_record={"info": pending.info, "stats": pending.stats} if pending else None)

    def checkpoint(self) -> Path | None:
        """Checkpoint the completed iteration (learner + curriculum); a failure is logged, not fatal."""
        if not self.config.checkpoint_dir:
            return None
        unfinished: list[Path] = []  # the temporary directory, left behind if the curriculum fails

        def save_curriculum(directory: Path) -> None:
            unfinished.append(directory)
            self.goals.save(directory, self.iteration)

        try:
            path = save_checkpoint(self.config.checkpoint_dir, self.learner_state(), save_curriculum)
        except (LearnerError, CheckpointError, OSError) as error:
            self.log.error(f"checkpoint of iteration {self.iteration} not written: {error}")
            for directory in unfinished:
                shutil.rmtree(directory, ignore_errors=True)
            return None
        if self.pending_fit is not None:
            self.pending_fit.checkpoint = path
        self.log.info(f"checkpoint: iteration {self.iteration} in {path}")
        return path

    def restore(self) -> bool:
        """Load the last complete checkpoint and restore the curriculum from it; False if there is none."""
        if not self.config.checkpoint_dir:
            raise LearnerError("resume: true needs checkpoint_dir")
        try:
            directory = latest_checkpoint(self.config.checkpoint_dir)
        except CheckpointError as error:
            raise LearnerError(f"resume: {error}") from None
        if directory is None:
            self.log.warning(f"resume: no complete checkpoint in {self.config.checkpoint_dir}; starting from scratch")
            return False
        try:
            state = load_checkpoint(directory, lambda critic: make_critic_optimizer(critic, self.config.trpo))
        except CheckpointError as error:
            raise LearnerError(f"resume: {error}") from None
        if critic_kind(state.critic) != self.config.trpo.value_baseline:
            raise LearnerError(f"resume: {directory} holds a {critic_kind(state.critic)} critic, value_baseline is "
                               f"{self.config.trpo.value_baseline}; resume with value_baseline "
                               f"{critic_kind(state.critic)}")
        if (state.actor.obs_dim, state.actor.act_dim) != (self.task.obs_dim, self.task.act_dim):
            raise LearnerError(f"resume: {directory} holds a policy for obs_dim {state.actor.obs_dim}, act_dim "
                               f"{state.actor.act_dim}; {self.task.name} needs {self.task.obs_dim}, "
                               f"{self.task.act_dim}")
        restored = self.goals.restore(directory, state.iteration)
        if int(restored) != state.iteration:
            raise LearnerError(f"resume: the curriculum restored iteration {restored}, "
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
        self.log.info(f"resumed from {directory}: iteration {self.iteration}, {self.updates} updates")
        return True


def train(config: TrainConfig, task: Task, goals: GoalSource, collector: Collector, stats: StatsSink,
          log: Logger, **run_options: Any) -> Trainer:
    """Procedure TRAIN of the paper: a Trainer over the three protocols, run to the end; returns it."""
    trainer = Trainer(config, task, goals, collector, stats, log)
    trainer.run(**run_options)
    return trainer


# -- one collect over several sims -----------------------------------------------------------------------


class CallHandle(Protocol):
    """A pending call to one sim (a service future)."""

    def done(self) -> bool: ...  # noqa: D102

    def cancelled(self) -> bool: ...  # noqa: D102

    def cancel(self) -> bool: ...  # noqa: D102

    def result(self, timeout: float | None = None) -> Any: ...  # noqa: D102

    def wait(self, timeout: float | None = None) -> bool: ...  # noqa: D102


class SimEndpoint(Protocol):
    """One sim's collect service, as `SplitCollector` uses it."""

    def ready(self) -> bool:
        """Whether the service is on the graph now."""

    def collect_async(self, iteration: int, goals: Any, num_samples: int, seed: int, policy: bytes) -> CallHandle:
        """Start a collect; the handle's result has `ok`, `error`, `batch` and `outcomes`."""


def split_samples(total: int, parts: int) -> list[int]:
    """`total` samples over `parts` collectors as evenly as possible (the first ones get the remainder)."""
    if parts < 1:
        raise ValueError(f"cannot split samples over {parts} collectors")
    base, remainder = divmod(int(total), parts)
    return [base + (1 if i < remainder else 0) for i in range(parts)]


class SplitCollector:
    """A `Collector` over several sims: the samples split evenly, a failed sim's share given to the others.

    A sim fails when its call times out (`timeout`), answers ok=false, or leaves the graph while it
    collects. Failed sims are skipped until they are seen gone and back, or until the next iteration.
    `should_stop()` (a ROS shutdown) cancels the calls and raises LearnerShutdown.
    """

    def __init__(self, sims: dict[str, SimEndpoint], seed: int, goal_dim: int, timeout: float, log: Logger,
                 should_stop: Callable[[], bool] = lambda: False, poll_seconds: float = 0.02):
        self.sims, self.seed, self.goal_dim, self.timeout = sims, seed, goal_dim, timeout
        self.log, self.should_stop, self.poll_seconds = log, should_stop, poll_seconds
        self.dead: dict[str, bool] = {}  # name -> seen gone since it failed

    def available(self, name: str) -> bool:
        """Whether to ask this sim now: its service is there and it has not failed lately."""
        ready = self.sims[name].ready()
        if name in self.dead:
            if not ready:
                self.dead[name] = True  # seen gone: a later reappearance is a restarted node
                return False
            if not self.dead[name]:
                return False
            del self.dead[name]
            self.log.info(f"sim node {name} is back")
        return ready

    def collect(self, iteration: int, update: int, goals: Any, num_samples: int, policy: bytes,
                while_waiting: Callable[[], None] | None = None) -> CollectResult:
        """`num_samples` samples from the sims in parallel; raises LearnerError if no sim is left."""
        if update == 1:
            self.dead.clear()  # a new iteration retries every sim
        batches: list[ExperienceBatch] = []
        successes: list[np.ndarray] = []
        lengths: list[np.ndarray] = []
        achieved: list[np.ndarray] = []
        contributors: list[str] = []
        failures: list[str] = []
        remaining, attempt = num_samples, 0
        while remaining > 0:
            if self.should_stop():
                raise LearnerShutdown(f"iteration {iteration} update {update}: shut down while collecting")
            alive = [name for name in self.sims if self.available(name)]
            if not alive:
                raise LearnerError(f"iteration {iteration} update {update}: no sim node left to collect "
                                   f"{remaining} samples ({'; '.join(failures) or 'none available'})")
            pending: dict[str, tuple[CallHandle, int]] = {}
            for index, (name, share) in enumerate(zip(alive, split_samples(remaining, len(alive)))):
                if share:
                    seed = collect_seed(self.seed, iteration, update, attempt, index)
                    pending[name] = (self.sims[name].collect_async(iteration, goals, share, seed, policy), share)
            if while_waiting is not None:
                while_waiting()
                while_waiting = None
            self.wait(pending, iteration, update)
            if self.should_stop():  # the sims' answers came after the same signal (aborted collects): a stop
                raise LearnerShutdown(f"iteration {iteration} update {update}: shut down while collecting")
            for name, (handle, share) in pending.items():
                response, reason = self.outcome(handle)
                if reason is not None:
                    failures.append(f"{name}: {reason}")
                    self.dead[name] = False
                    self.log.warning(f"collect from {name} failed ({reason}); its {share} samples go to the other "
                                     "sim nodes")
                    continue
                batch = as_experience_batch(response.batch)
                batches.append(batch)
                successes.append(np.asarray(response.outcomes.success, dtype=np.float64))
                lengths.append(np.asarray(response.outcomes.lengths, dtype=np.float64))
                achieved.append(batch.achieved_goals)
                contributors.append(name)
                remaining -= share
            attempt += 1
        return CollectResult(
            batches=batches,
            success=np.concatenate(successes) if successes else np.zeros(0),
            lengths=np.concatenate(lengths) if lengths else np.zeros(0),
            achieved=np.concatenate(achieved) if achieved else np.zeros((0, self.goal_dim), np.float32),
            samples=sum(b.num_steps * b.num_envs for b in batches), contributors=contributors, failures=failures)

    def wait(self, pending: dict[str, tuple[CallHandle, int]], iteration: int, update: int) -> None:
        """Until every call is done, the timeout passed, or a stop; a sim that left the graph is cancelled."""
        deadline = Deadline(self.timeout)
        while any(not handle.done() for handle, _ in pending.values()):
            if self.should_stop():
                for handle, _share in pending.values():
                    handle.cancel()
                raise LearnerShutdown(f"iteration {iteration} update {update}: shut down while collecting")
            if deadline.expired():
                return
            for name, (handle, _share) in pending.items():
                if not handle.done() and not self.sims[name].ready():  # it will never answer
                    handle.cancel()
            # Wake as soon as a reply lands (a sleep would add half a poll period per update).
            waiting = [handle for handle, _share in pending.values() if not handle.done()]
            if waiting:
                waiting[0].wait(self.poll_seconds)

    def outcome(self, handle: CallHandle) -> tuple[Any, str | None]:
        """(response, None) for a good reply, (None or response, reason) for a failed call."""
        if handle.cancelled():
            return None, "left the graph during collect"
        if not handle.done():
            handle.cancel()
            return None, f"no reply within {self.timeout:g} s"
        try:
            response = handle.result(timeout=0)
        except Exception as error:  # noqa: BLE001 - a bad reply is one more failed sim
            return None, f"bad reply ({error})"
        if not response.ok:
            return response, f"refused: {response.error}"
        return response, None

