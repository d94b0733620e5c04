"""The outer loop (learner_node.training) in-process with fakes: no DDS, no MuJoCo stepping.

The fakes record every call into one event list, so the tests read the loop's order as the paper
states it (request goals -> K x (collect -> policy step -> publish) -> checkpoint -> next).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from goid_curriculum.common.experience import ExperienceBatch, Outcomes
from goid_curriculum.common.policy import actor_metadata
from goid_curriculum.common.tasks import make_task
from learner_node.training import (
    CollectResult,
    Deadline,
    LearnerError,
    LearnerShutdown,
    SplitCollector,
    TrainConfig,
    Trainer,
    split_samples,
    train,
)
from learner_node.trpo import TRPOConfig

TASK = make_task("point_mass_multipath")
LOG = logging.getLogger("test_training")


def fake_batch(task, num_samples, rng, num_envs=10):
    """A valid time-major batch of the task's dims: random states, some successes, bootstraps at the end."""
    num_steps = math.ceil(num_samples / num_envs)
    rows = num_steps * num_envs
    terminated = (rng.random(rows) < 0.05).astype(np.uint8)
    last = np.arange((num_steps - 1) * num_envs, rows)
    bootstrap_rows = last[terminated[last] == 0].astype(np.uint32)
    return ExperienceBatch(
        num_steps=num_steps, num_envs=num_envs, obs_dim=task.obs_dim, act_dim=task.act_dim, goal_dim=task.goal_dim,
        observations=rng.normal(size=(rows, task.obs_dim)).astype(np.float32),
        actions=rng.normal(size=(rows, task.act_dim)).astype(np.float32),
        log_probs=np.zeros(rows, np.float32), rewards=terminated.astype(np.float32), terminated=terminated,
        truncated=np.zeros(rows, np.uint8),
        achieved_goals=rng.uniform(-3, 3, size=(rows, task.goal_dim)).astype(np.float32),
        bootstrap_rows=bootstrap_rows,
        bootstrap_observations=rng.normal(size=(len(bootstrap_rows), task.obs_dim)).astype(np.float32),
        episode_steps=np.repeat(np.arange(num_steps, dtype=np.uint32), num_envs),
    ), Outcomes(goal_dim=task.goal_dim, goals=np.zeros((int(terminated.sum()), task.goal_dim), np.float32),
                success=np.ones(int(terminated.sum()), np.uint8),
                lengths=np.full(int(terminated.sum()), 10, np.uint32),
                goal_indices=np.zeros(int(terminated.sum()), np.uint32))


class Recorder:
    """The three protocols at once, every call an event."""

    def __init__(self, seed=0):
        self.events: list[tuple] = []
        self.rng = np.random.default_rng(seed)
        self.updates_published: list[tuple[int, int]] = []

    # GoalSource
    def request_goals(self, iteration, visited):
        self.events.append(("request_goals", iteration, len(visited)))
        return f"goals of {iteration}"

    def save(self, directory, iteration):
        self.events.append(("save", iteration))
        (Path(directory) / "curriculum.txt").write_text(str(iteration))

    def restore(self, directory, iteration):
        self.events.append(("restore", iteration))
        return int((Path(directory) / "curriculum.txt").read_text())

    def coverage(self):
        return float("nan")

    # Collector
    def collect(self, iteration, update, goals, num_samples, policy, while_waiting=None):
        self.events.append(("collect", iteration, update, int(actor_metadata(policy)["version"])))
        if iteration == 0:
            assert isinstance(goals, np.ndarray) and goals.shape[1] == TASK.goal_dim
        else:
            assert goals == f"goals of {iteration}"
        if while_waiting is not None:
            while_waiting()
        batch, outcomes = fake_batch(TASK, num_samples, self.rng)
        return CollectResult(batches=[batch], success=outcomes.success.astype(float),
                             lengths=outcomes.lengths.astype(float), achieved=batch.achieved_goals,
                             samples=batch.num_steps * batch.num_envs, contributors=["/sim"])

    # StatsSink
    def publish_policy(self, policy, version):
        self.events.append(("policy", version))

    def publish_update(self, info, stats):
        self.events.append(("stats", info["iteration"], info["update"]))
        assert {"train/kl", "train/value_loss", "value_fit_seconds"} <= set(stats) | set(info)


def small_config(**overrides):
    values = dict(iterations=2, updates_per_iteration=2, samples_per_update=200, num_goid=5, num_easy=3,
                  visited_points=20, trpo=TRPOConfig(value_epochs=1, value_minibatch=64))
    values.update(overrides)
    return TrainConfig(**values)


def test_iteration_order_is_the_papers_train_procedure(tmp_path):
    fake = Recorder()
    trainer = train(small_config(checkpoint_dir=str(tmp_path / "ckpt")), TASK, fake, fake, fake, LOG)
    assert trainer.iteration == 2 and trainer.updates == 4
    assert fake.events == [
        ("policy", 0), ("collect", 0, 0, 0),                    # bootstrap: initial policy, no update
        ("request_goals", 1, 20),                               # visited states of the bootstrap
        ("collect", 1, 1, 0), ("policy", 1),
        ("collect", 1, 2, 1), ("stats", 1, 1), ("policy", 2),   # update 1's value fit during update 2's collect
        ("save", 1),
        ("request_goals", 2, 20),
        ("collect", 2, 1, 2), ("stats", 1, 2), ("policy", 3),   # an iteration's last fit: the next first collect
        ("collect", 2, 2, 3), ("stats", 2, 1), ("policy", 4),
        ("save", 2),
        ("stats", 2, 2),                                        # the run's last fit before it returns
        ("request_goals", 3, 20),                               # closes iteration 2 for the bag
    ]


def test_stop_ends_the_run_after_the_current_update_without_checkpoint(tmp_path):
    fake = Recorder()
    calls = []

    def should_stop():
        calls.append(1)
        return any(event[:3] == ("collect", 1, 1) for event in fake.events)

    trainer = Trainer(small_config(checkpoint_dir=str(tmp_path)), TASK, fake, fake, fake, LOG)
    assert trainer.run(should_stop=should_stop) == 0
    assert ("save", 1) not in fake.events and trainer.updates == 1
    assert fake.events[-1] == ("stats", 1, 1)  # the pending fit still runs: the critic in memory is complete


def test_resume_at_iteration_i_continues_as_the_stopped_run_would(tmp_path):
    first = Recorder()
    config = small_config(checkpoint_dir=str(tmp_path / "ckpt"))
    trainer = train(config, TASK, first, first, first, LOG)

    second = Recorder()
    resumed = Trainer(small_config(checkpoint_dir=str(tmp_path / "ckpt"), resume=True), TASK, second, second, second,
                      LOG)
    assert resumed.restore()
    assert second.events == [("restore", 2)] and resumed.iteration == 2 and resumed.updates == 4
    for got, want in zip(resumed.actor.state_dict().values(), trainer.actor.state_dict().values()):
        assert torch.equal(got, want)
    # The checkpoint holds the last update's samples with the critic from before their fit; fitting
    # them now gives the critic the stopped run ended with, bit for bit, and publishes nothing twice.
    resumed.finish_value_fit()
    for got, want in zip(resumed.critic.state_dict().values(), trainer.critic.state_dict().values()):
        assert torch.equal(got, want)
    assert ("stats", 2, 2) not in second.events

    third = Recorder()
    again = Trainer(small_config(checkpoint_dir=str(tmp_path / "ckpt"), resume=True), TASK, third, third, third, LOG)
    assert again.run(iterations=3) == 3
    assert third.events[:3] == [("restore", 2), ("policy", 4), ("request_goals", 3, 20)]
    assert ("collect", 0, 0, 0) not in third.events  # no second bootstrap


def test_a_failed_curriculum_save_costs_only_that_checkpoint(tmp_path):
    fake = Recorder()

    def refuse(directory, iteration):
        raise LearnerError("curriculum refused")

    fake.save = refuse
    trainer = train(small_config(iterations=1, checkpoint_dir=str(tmp_path)), TASK, fake, fake, fake, LOG)
    assert trainer.iteration == 1
    assert not any(path.name.endswith(".tmp") for path in tmp_path.iterdir())  # nothing half-written left


# --- SplitCollector ------------------------------------------------------------------------------------


class Handle:
    def __init__(self, response=None, never=False):
        self.response, self.never, self._cancelled = response, never, False

    def done(self):
        return self._cancelled or not self.never

    def cancelled(self):
        return self._cancelled

    def cancel(self):
        self._cancelled = True
        return True

    def result(self, timeout=None):
        if self._cancelled:
            raise RuntimeError("cancelled")
        return self.response

    def wait(self, timeout=None):
        return self.done()


class FakeSim:
    """A sim endpoint: 'ok', 'refuse', 'hang', or 'leave' (goes off the graph once called)."""

    def __init__(self, behaviour="ok"):
        self.behaviour, self.calls, self.is_ready = behaviour, [], True
        self.rng = np.random.default_rng(len(behaviour))

    def ready(self):
        return self.is_ready

    def collect_async(self, iteration, goals, num_samples, seed, policy):
        self.calls.append((iteration, num_samples, seed))
        if self.behaviour == "refuse":
            return Handle(SimpleNamespace(ok=False, error="goals out of bounds"))
        if self.behaviour == "hang":
            return Handle(never=True)
        if self.behaviour == "leave":
            self.is_ready = False
            return Handle(never=True)
        batch, outcomes = fake_batch(TASK, num_samples, self.rng, num_envs=1)
        return Handle(SimpleNamespace(ok=True, error="", batch=batch, outcomes=outcomes))


def test_deadline_counts_running_time_only():
    now = [100.0]
    deadline = Deadline(10.0, pause_gap=5.0, clock=lambda: now[0])
    for _ in range(9):  # polls one second apart: 9 s of running time
        now[0] += 1.0
        assert not deadline.expired()
    now[0] += 3600.0  # the process was stopped for an hour between two polls
    assert not deadline.expired()
    now[0] += 0.5
    assert not deadline.expired()  # 9.5 s of running time
    now[0] += 1.0
    assert deadline.expired()  # 10.5 s
    # Gaps up to pause_gap are running time: polls 4 s apart time out after 12 s, not later.
    now[0] = 0.0
    deadline = Deadline(10.0, pause_gap=5.0, clock=lambda: now[0])
    polls = []
    while not polls or not deadline.expired():
        now[0] += 4.0
        polls.append(now[0])
    assert polls[-1] == 12.0


def test_split_samples_is_even_with_the_remainder_first():
    assert split_samples(10, 3) == [4, 3, 3] and sum(split_samples(20_000, 7)) == 20_000
    with pytest.raises(ValueError):
        split_samples(10, 0)


@pytest.mark.parametrize("behaviour, reason", [("refuse", "refused: goals out of bounds"),
                                               ("hang", "no reply within 0.2 s"),
                                               ("leave", "left the graph during collect")])
def test_a_dead_collectors_share_goes_to_the_others(behaviour, reason):
    sims = {"/sim_0": FakeSim(), "/sim_1": FakeSim(behaviour), "/sim_2": FakeSim()}
    collector = SplitCollector(sims, seed=0, goal_dim=2, timeout=0.2, log=LOG)
    result = collector.collect(1, 1, "goals", 900, b"policy")
    assert result.samples == 900 and result.contributors == ["/sim_0", "/sim_2", "/sim_0", "/sim_2"]
    assert result.failures == [f"/sim_1: {reason}"]
    assert [call[1] for call in sims["/sim_0"].calls] == [300, 150]
    assert [call[1] for call in sims["/sim_2"].calls] == [300, 150]
    assert len({call[2] for sim in sims.values() for call in sim.calls}) == 5  # every call its own seed
    # The failed sim is skipped for the rest of the iteration, retried at the next one (if it is there).
    collector.collect(1, 2, "goals", 900, b"policy")
    assert len(sims["/sim_1"].calls) == 1
    sims["/sim_1"].behaviour, sims["/sim_1"].is_ready = "ok", True
    collector.collect(2, 1, "goals", 900, b"policy")
    assert sims["/sim_1"].calls[-1][:2] == (2, 300)


def test_a_sim_seen_gone_and_back_is_asked_again_within_the_iteration():
    sims = {"/sim_0": FakeSim(), "/sim_1": FakeSim("refuse")}
    collector = SplitCollector(sims, seed=0, goal_dim=2, timeout=0.2, log=LOG)
    collector.collect(1, 1, "goals", 100, b"policy")
    sims["/sim_1"].is_ready = False  # restarted: first gone ...
    collector.collect(1, 2, "goals", 100, b"policy")
    sims["/sim_1"].behaviour, sims["/sim_1"].is_ready = "ok", True  # ... then back
    result = collector.collect(1, 3, "goals", 100, b"policy")
    assert result.contributors == ["/sim_0", "/sim_1"]


def test_no_sim_left_is_an_error_that_names_every_failure():
    sims = {"/sim_0": FakeSim("refuse"), "/sim_1": FakeSim("hang")}
    collector = SplitCollector(sims, seed=0, goal_dim=2, timeout=0.1, log=LOG)
    with pytest.raises(LearnerError, match=r"no sim node left.*/sim_0: refused.*/sim_1: no reply"):
        collector.collect(1, 1, "goals", 100, b"policy")


def test_a_stop_cancels_the_calls_in_flight():
    sims = {"/sim_0": FakeSim("hang")}
    stops = iter([False, False, True])
    collector = SplitCollector(sims, seed=0, goal_dim=2, timeout=10, log=LOG, should_stop=lambda: next(stops))
    with pytest.raises(LearnerShutdown, match="shut down while collecting"):
        collector.collect(1, 1, "goals", 100, b"policy")
