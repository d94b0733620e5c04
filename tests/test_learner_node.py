"""learner_node: checkpoints, sample splitting, and the whole loop over DDS with real peer nodes.

The curriculum and sim nodes run in other OS processes (loopback, this test's own domain); the
learner runs in the test process so its counters and weights can be checked directly.
"""

import contextlib
import copy
import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import torch
from inbox import Inbox
from safetensors.torch import load_file

from goid_curriculum import ros
from goid_curriculum.common.cores import available_cores, torch_threads
from goid_curriculum.common.policy import GaussianActor, actor_from_bytes
from learner_node.checkpoint import (
    MANIFEST,
    CheckpointError,
    LearnerState,
    latest_checkpoint,
    load_checkpoint,
    mark_pending_fit_published,
    save_checkpoint,
)
from learner_node.critic import ValueFunction
from learner_node.node import LearnerNode, LearnerParameters, build_parser, collect_seed, split_samples
from learner_node.trpo import (
    RolloutSamples,
    TRPOConfig,
    compute_samples,
    fit_value,
    make_critic_optimizer,
    policy_step,
)

# --- pure parts ---------------------------------------------------------------------------------


def test_split_samples_is_even_and_complete():
    assert split_samples(10, 3) == [4, 3, 3]
    assert split_samples(20_000, 1) == [20_000]
    assert split_samples(2, 4) == [1, 1, 0, 0]
    with pytest.raises(ValueError):
        split_samples(5, 0)


def test_collect_seeds_differ_per_call():
    seeds = {collect_seed(0, i, u, a, k) for i in range(3) for u in range(3) for a in range(2) for k in range(2)}
    assert len(seeds) == 36 and all(0 <= s < 2**32 for s in seeds)


def make_state(iteration, seed=0):
    torch.manual_seed(seed)
    actor, critic = GaussianActor(6, 2), ValueFunction(6)
    optimizer = make_critic_optimizer(critic, TRPOConfig())
    critic(torch.randn(5, 6)).sum().backward()
    optimizer.step()  # non-empty Adam state
    return LearnerState(iteration=iteration, updates=5 * iteration, actor=actor, critic=critic,
                        optimizer=optimizer, value_generator=torch.Generator().manual_seed(seed + 1),
                        numpy_rng=np.random.default_rng(seed + 2),
                        visited=np.arange(8, dtype=np.float32).reshape(4, 2), extra={"total_samples": 7})


def test_checkpoint_round_trip(tmp_path):
    state = make_state(3)
    extra_file = []
    save_checkpoint(tmp_path, state, before_commit=lambda d: extra_file.append((d / "curriculum.x").write_text("c")))
    directory = latest_checkpoint(tmp_path)
    assert directory.name == "iteration_000003" and (directory / "curriculum.x").read_text() == "c"
    loaded = load_checkpoint(directory, lambda critic: make_critic_optimizer(critic, TRPOConfig()))
    assert (loaded.iteration, loaded.updates, loaded.extra) == (3, 15, {"total_samples": 7})
    for a, b in zip(state.actor.state_dict().values(), loaded.actor.state_dict().values()):
        assert torch.equal(a, b)
    for a, b in zip(state.critic.state_dict().values(), loaded.critic.state_dict().values()):
        assert torch.equal(a, b)
    original, restored = state.optimizer.state_dict(), loaded.optimizer.state_dict()
    assert original["param_groups"][0]["lr"] == restored["param_groups"][0]["lr"]
    for index, slots in original["state"].items():
        for slot, value in slots.items():
            assert torch.equal(torch.as_tensor(value), torch.as_tensor(restored["state"][index][slot]))
    # The random streams continue where they were.
    assert torch.equal(torch.randperm(10, generator=state.value_generator),
                       torch.randperm(10, generator=loaded.value_generator))
    assert state.numpy_rng.integers(1 << 30) == loaded.numpy_rng.integers(1 << 30)
    np.testing.assert_array_equal(loaded.visited, state.visited)
    assert loaded.pending_samples is None and loaded.pending_record is None
    # Only safetensors and JSON on disk: no pickle anywhere.
    assert sorted(p.name for p in directory.iterdir()) == ["curriculum.x", "learner.json", "learner.safetensors"]


def test_checkpoint_keeps_the_pending_value_fit(tmp_path):
    state = make_state(2)
    generator = torch.Generator().manual_seed(3)
    samples = RolloutSamples(*(torch.randn(40, *shape, generator=generator)
                               for shape in ((6,), (2,), (), (), (), (), (), ())))
    record = {"info": {"iteration": 2, "update": 5, "policy_seconds": 0.25, "return": float("nan")},
              "stats": {"train/kl": 0.009}}
    state.pending_samples, state.pending_record = samples, record
    directory = save_checkpoint(tmp_path, state)
    loaded = load_checkpoint(directory, lambda critic: make_critic_optimizer(critic, TRPOConfig()))
    assert not loaded.pending_published
    # Once the fit ran and its stats went out, a resume knows not to publish them again.
    mark_pending_fit_published(directory)
    assert load_checkpoint(directory, lambda critic: make_critic_optimizer(critic, TRPOConfig())).pending_published
    for name, value in samples._asdict().items():
        assert torch.equal(getattr(loaded.pending_samples, name), value), name
    assert loaded.pending_record["stats"] == record["stats"]
    assert loaded.pending_record["info"]["update"] == 5 and np.isnan(loaded.pending_record["info"]["return"])
    # Fitting after the load gives the weights fitting before the save would have given.
    fit_value(state.critic, state.optimizer, samples, TRPOConfig(), state.value_generator)
    fit_value(loaded.critic, loaded.optimizer, loaded.pending_samples, TRPOConfig(), loaded.value_generator)
    for a, b in zip(state.critic.state_dict().values(), loaded.critic.state_dict().values()):
        assert torch.equal(a, b)


def test_crash_before_the_manifest_leaves_the_previous_checkpoint(tmp_path):
    save_checkpoint(tmp_path, make_state(1))

    def crash(_directory):
        raise OSError("killed while the curriculum was saving")

    with pytest.raises(CheckpointError, match="killed while the curriculum was saving.*iteration 1 is kept"):
        save_checkpoint(tmp_path, make_state(2, seed=9), before_commit=crash)
    assert not list(tmp_path.glob("*.tmp"))  # nothing of the failed attempt is left
    assert json.loads((tmp_path / MANIFEST).read_text())["iteration"] == 1
    assert latest_checkpoint(tmp_path).name == "iteration_000001"
    # Later iterations keep the newest two complete directories.
    for iteration in (2, 3, 4):
        save_checkpoint(tmp_path, make_state(iteration))
    assert sorted(p.name for p in tmp_path.glob("iteration_*") if not p.name.endswith(".tmp")) == [
        "iteration_000003", "iteration_000004"]


def test_parameters_have_paper_defaults_and_help():
    defaults = LearnerParameters()
    assert (defaults.iterations, defaults.updates_per_iteration, defaults.num_goid, defaults.num_easy) == (
        500, 5, 200, 100)
    assert defaults.trpo_config() == TRPOConfig()
    text = build_parser().format_help()
    for flag in ("--samples-per-update", "--sim-namespaces", "--checkpoint-dir", "--resume", "--max-kl",
                 "--collect-timeout"):
        assert flag in text


# --- over DDS -------------------------------------------------------------------------------------

PEER_SCRIPT = r"""
import json, sys, time
from goid_curriculum import ros
spec = json.loads(sys.argv[1])
ros.init([])
from sim_node.node import SimNode
nodes = []
if spec.get("curriculum") is not None:
    from goid_curriculum.curriculum_node import CurriculumNode
    nodes.append(CurriculumNode(parameter_overrides=spec["curriculum"]))


class HangingSim(SimNode):
    # A real sim node whose first training collect announces itself and hangs (the test kills it).
    def on_collect(self, request, response):
        if spec.get("hang_marker") and request.iteration >= 1:
            open(spec["hang_marker"], "w").close()
            time.sleep(600)
        return super().on_collect(request, response)


for ns in spec.get("sims", []):
    nodes.append(HangingSim(namespace=ns, parameter_overrides=spec["sim"]))
executor = ros.MultiThreadedExecutor(num_threads=2 + len(nodes))
for node in nodes:
    executor.add_node(node)
executor.spin()
for node in nodes:
    node.destroy_node()
ros.shutdown()
"""

SIM = {"num_envs": 10, "horizon": 30, "nthread": 1, "pose_rate": 0.0}
CURRICULUM = {"coverage_every": 1, "coverage_rollouts": 1, "rollouts_per_goal": 1, "coverage_spacing": 1.0}
UPDATES = 2


def learner_parameters(checkpoint_dir, **overrides):
    params = {"iterations": 2, "updates_per_iteration": UPDATES, "samples_per_update": 300,
              "num_goid": 10, "num_easy": 5, "visited_points": 200, "checkpoint_dir": str(checkpoint_dir),
              "collect_timeout": 20.0, "discovery_timeout": 20.0, "service_timeout": 30.0}
    params.update(overrides)
    return params


@contextlib.contextmanager
def peer(env_vars, **spec):
    """Curriculum and/or sim nodes in one other OS process; SIGTERM at the end."""
    process = subprocess.Popen([sys.executable, "-c", PEER_SCRIPT, json.dumps(spec)], env=env_vars,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        yield process
    finally:
        if process.poll() is None:
            process.terminate()
        try:
            process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.communicate()


@contextlib.contextmanager
def spinning(*nodes):
    executor = ros.MultiThreadedExecutor(num_threads=2 + len(nodes))
    for node in nodes:
        executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        yield executor
    finally:
        executor.shutdown(timeout_sec=5)
        thread.join(timeout=5)


def stat_values(msg):
    return {kv.key: kv.value for kv in msg.status[0].values}


def manifest_iteration(checkpoint_dir):
    try:
        return json.loads((checkpoint_dir / MANIFEST).read_text())["iteration"]
    except (OSError, ValueError, KeyError):
        return 0


def test_two_iterations_over_dds_then_kill_and_resume(ros_env, tmp_path):
    checkpoints = tmp_path / "checkpoint"
    with peer(ros_env, curriculum={**CURRICULUM, "checkpoint_dir": str(checkpoints)}, sims=["/sim"], sim=SIM):
        ros.init([], install_signal_handlers=False)
        probe = ros.Node("learner_probe")
        policies, stats, curriculum_stats = Inbox(), Inbox(), Inbox()
        probe.create_subscription(ros.get_type("std_msgs/msg/UInt8MultiArray"), "/learner/policy", policies,
                                  ros.qos.LATCHED)
        diagnostic = ros.get_type("diagnostic_msgs/msg/DiagnosticArray")
        probe.create_subscription(diagnostic, "/learner/stats", stats, ros.qos.DEFAULT)
        probe.create_subscription(diagnostic, "/curriculum/stats", curriculum_stats, ros.qos.DEFAULT)

        # 1. Two outer iterations: bootstrap, request_goals, collect, TRPO, policy, stats, checkpoint.
        learner = LearnerNode(parameter_overrides=learner_parameters(checkpoints))
        start_actor, start_critic = copy.deepcopy(learner.actor), copy.deepcopy(learner.critic)
        start_generator = learner.value_generator.get_state()
        collected, real_collect = [], learner.collect

        def recording_collect(iteration, update, *args, **kwargs):
            result = real_collect(iteration, update, *args, **kwargs)
            if update > 0:  # not the bootstrap's
                collected.append(result)
            return result

        learner.collect = recording_collect
        events = []
        with spinning(probe, learner):
            assert learner.run(progress=events.append) == 2
            assert learner.updates == 2 * UPDATES
            received = stats.wait(2 * UPDATES)
            final_policy = policies.wait(2 * UPDATES + 1)[-1]
        updates = [e for e in events if e["event"] == "update"]
        assert [(e["iteration"], e["update"]) for e in updates] == [(1, 1), (1, 2), (2, 1), (2, 2)]
        assert [e["iteration"] for e in events if e["event"] == "iteration"] == [1, 2]
        assert events[0]["event"] == "bootstrap" and events[0]["visited"] > 0
        assert all(e["samples"] >= 300 and 0 <= e["success_rate"] <= 1 for e in updates)
        assert np.isfinite(updates[-1]["coverage"])  # from /curriculum/stats (coverage after iteration 1)
        assert len(received) == 2 * UPDATES
        values = stat_values(received[-1])
        for key in ("return", "success_rate", "kl", "entropy", "line_search_success", "explained_variance",
                    "samples_per_second", "iteration", "update", "train/kl", "train/value_loss"):
            assert key in values, key
        assert (values["iteration"], values["update"]) == ("2", "2")
        assert curriculum_stats.wait(1)
        actor, version = actor_from_bytes(bytes(final_policy.data))
        assert version == 2 * UPDATES
        for a, b in zip(actor.state_dict().values(), learner.actor.state_dict().values()):
            assert torch.equal(a, b)
        assert manifest_iteration(checkpoints) == 2
        assert (latest_checkpoint(checkpoints) / "curriculum.safetensors").is_file()
        # Each value fit ran during the next collect: the same weights as one update after the other
        # (trpo_update's stages, with the learner's threads: every core for the policy step, one for the fit).
        assert learner.policy_threads == available_cores()
        optimizer = make_critic_optimizer(start_critic, learner.config)
        generator = torch.Generator()
        generator.set_state(start_generator)
        for result in collected:
            with torch_threads(learner.policy_threads):
                samples = compute_samples(result.batches, start_critic, learner.config.gamma, learner.config.lam)
                policy_step(start_actor, samples, learner.config)
            with torch_threads(1):
                fit_value(start_critic, optimizer, samples, learner.config, generator)
        assert len(collected) == 2 * UPDATES
        for mine, theirs in ((start_actor, learner.actor), (start_critic, learner.critic)):
            for (name, a), b in zip(mine.state_dict().items(), theirs.state_dict().values()):
                assert torch.equal(a, b), name
        assert {"value_fit_seconds", "policy_seconds", "update_seconds"} <= values.keys()
        # The checkpoint was written before iteration 2's last value fit ran: it holds that fit's
        # samples, and running it on the loaded critic gives the learner's critic exactly.
        saved = load_checkpoint(latest_checkpoint(checkpoints), lambda c: make_critic_optimizer(c, learner.config))
        assert saved.pending_record["info"]["iteration"] == 2 and saved.pending_record["info"]["update"] == UPDATES
        with torch_threads(1):
            fit_value(saved.critic, saved.optimizer, saved.pending_samples, learner.config, saved.value_generator)
        for a, b in zip(saved.critic.state_dict().values(), learner.critic.state_dict().values()):
            assert torch.equal(a, b)
        learner.destroy_node()

        # 2. The learner as its own process resumes at 3, and is killed (SIGKILL) mid-run.
        command = [sys.executable, "-m", "learner_node.node", "--iterations", "100", "--resume", "true"]
        for key, value in learner_parameters(checkpoints, iterations=100).items():
            if key != "iterations":
                command += ["--" + key.replace("_", "-"), str(value)]
        process = subprocess.Popen(command, env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                   text=True)
        try:
            deadline = time.monotonic() + 60
            while manifest_iteration(checkpoints) < 4 and time.monotonic() < deadline:
                assert process.poll() is None, process.communicate()[1]
                time.sleep(0.05)
        finally:
            process.send_signal(signal.SIGKILL)
            process.communicate()
        k = manifest_iteration(checkpoints)
        assert k >= 4
        on_disk = load_file(str(latest_checkpoint(checkpoints) / "learner.safetensors"))

        # 3. Resume in this process: counters and weights continue from iteration k.
        resumed = LearnerNode(parameter_overrides=learner_parameters(checkpoints, iterations=k + 1,
                                                                     resume=True))
        events, weights_at_resume = [], {}

        def progress(info):
            events.append(info)
            if info["event"] == "resumed":
                weights_at_resume.update({k: v.clone() for k, v in resumed.actor.state_dict().items()})

        with spinning(probe, resumed):
            assert resumed.run(progress=progress) == k + 1
            last_policy = policies.wait(2 * UPDATES + 2)[-1]
        assert resumed.resumed_from == checkpoints / f"iteration_{k:06d}"
        assert events[0]["event"] == "resumed" and (events[0]["iteration"], events[0]["updates"]) == (
            k, k * UPDATES)
        assert weights_at_resume.keys() == {name[len("actor."):] for name in on_disk if name.startswith("actor.")}
        for name, value in weights_at_resume.items():
            assert torch.equal(value, on_disk[f"actor.{name}"]), name
        updates = [e for e in events if e["event"] == "update"]
        assert [(e["iteration"], e["updates"]) for e in updates] == [(k + 1, k * UPDATES + 1),
                                                                      (k + 1, k * UPDATES + 2)]
        assert manifest_iteration(checkpoints) == k + 1
        deadline = time.monotonic() + 5
        while actor_from_bytes(bytes(last_policy.data))[1] != (k + 1) * UPDATES and time.monotonic() < deadline:
            last_policy = policies.wait(len(policies.messages) + 1, timeout=0.2)[-1]
        assert actor_from_bytes(bytes(last_policy.data))[1] == (k + 1) * UPDATES
        resumed.destroy_node()
        probe.destroy_node()


def test_sim_killed_mid_collect_does_not_lose_the_iteration(ros_env, tmp_path):
    marker = tmp_path / "hanging"
    with peer(ros_env, curriculum={**CURRICULUM, "sim_namespace": "/sim_0", "checkpoint_dir": str(tmp_path)},
              sims=["/sim_0"], sim=SIM), \
            peer(ros_env, sims=["/sim_1"], sim=SIM, hang_marker=str(marker)) as doomed:
        ros.init([], install_signal_handlers=False)
        learner = LearnerNode(parameter_overrides=learner_parameters(
            tmp_path / "checkpoint", iterations=1, sim_namespaces=["/sim_0", "/sim_1"], collect_timeout=4.0))

        def kill_when_hanging():
            deadline = time.monotonic() + 60
            while not marker.exists() and time.monotonic() < deadline:
                time.sleep(0.02)
            doomed.send_signal(signal.SIGKILL)

        killer = threading.Thread(target=kill_when_hanging, daemon=True)
        killer.start()
        events = []
        with spinning(learner):
            assert learner.run(progress=events.append) == 1
        killer.join(timeout=5)
        assert marker.exists() and doomed.poll() is not None
        updates = [e for e in events if e["event"] == "update"]
        assert [e["update"] for e in updates] == [1, 2]
        # /sim_1 hung in update 1: /sim_0 collected its share too, and alone in update 2.
        assert all(e["samples"] >= 300 and e["sim_nodes"] == 1 for e in updates)
        assert manifest_iteration(tmp_path / "checkpoint") == 1
        learner.destroy_node()
