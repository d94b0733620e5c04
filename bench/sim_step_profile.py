"""Where one shard's collect step goes: physics, the policy, the env's Python and the runner's.

One BatchedEnv shard as the sim node runs it in `goid train` (25 copies of the point mass, 100 of
the free ant: the default copies over 2 shards, no pool of its own), one thread, a fresh policy. Its
`collect_shard` loop runs unchanged; the policy's `act`, the env's `step` and the `rollout` call
inside it are wrapped with timers, so per control step:

- physics: the `mujoco.rollout` call (`BatchedEnv.rollout`, with threads taking turns its wait
  for the turn back too);
- policy: `NumpyActor.act` (forward pass, noise, log-probabilities);
- env Python: the rest of `BatchedEnv.step` (clipping, wall undo, rewards, terminations, observations);
- runner: the rest of the loop (recording the experience, bootstraps, outcomes, resets);
- raw: for comparison, the same shard's zero-action `rollout` calls from its start state, one per
  control step, as `bench/throughput.py`'s floor steps them (the policy's physics can cost more:
  it moves the copies into walls).

The sim's own Python is (policy + env Python + runner) / physics. With `--shards 2` two shards run
side by side, each in its own thread, as the sim node runs them: then a shard's "physics" also holds
its wait to take the GIL back after `rollout`, and `wall / raw wall` compares the two shards' collect
with their raw stepping side by side (`bench/throughput.py`'s (b) against (a2)). The figures need
quiet cores; we print each stage's median over rounds in microseconds per step.

    .venv/bin/python bench/sim_step_profile.py [--envs point_mass_multipath free_ant] [--shards 1 2]
        [--rounds 7] [--steps 400] [--json results/sim_step_profile.json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import threading
import time

import numpy as np
import torch
from sim_throughput import raw_rollout  # (a) of bench/sim_throughput.py

from goid_curriculum.common.numpy_actor import NumpyActor
from goid_curriculum.common.policy import GaussianActor
from goid_curriculum.common.tasks import make_task
from sim_node.batched_env import BatchedEnv, ShardedEnv
from sim_node.runner import collect_shard, shard_streams

COPIES_PER_SHARD = {"point_mass_multipath": 25, "free_ant": 100}
# Per shard (mean over shards), then the wall-clock of the shards side by side: collect and raw stepping.
STAGES = ("raw", "physics", "policy", "env_python", "runner", "wall", "raw_wall")


class CallTimer:
    """Times every call of `owner.name` (an instance attribute shadowing the method) until `restore()`."""

    def __init__(self, owner, name: str):
        self.owner, self.name, self.seconds = owner, name, 0.0
        plain = getattr(owner, name)

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return plain(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - start

        setattr(owner, name, timed)

    def restore(self) -> None:
        delattr(self.owner, self.name)


def raw_seconds(env: BatchedEnv, steps: int) -> float:
    """Seconds of `steps` zero-action rollout calls on the shard's copies from its start state."""
    return steps * env.num_envs / raw_rollout(env, steps)


def profile_shard(env: BatchedEnv, policy: NumpyActor, goals: np.ndarray, steps: int, seed: int,
                  index: int) -> dict[str, float]:
    """Seconds of each stage over one `collect_shard` of `steps` steps on shard `index`."""
    timers = [CallTimer(env, "step"), CallTimer(env, "rollout"), CallTimer(policy, "act")]
    goal_rng, action_rng = shard_streams(seed, index)
    start = time.perf_counter()
    try:
        collect_shard(env, policy, goals, steps, goal_rng, action_rng, reset=True, on_step=None)
    finally:
        total = time.perf_counter() - start
        for timer in timers:
            timer.restore()
    step, physics, act = (timer.seconds for timer in timers)
    return {"physics": physics, "policy": act, "env_python": step - physics, "runner": total - step - act}


def side_by_side(work, count: int) -> tuple[list, float]:
    """[work(i) for i < count], each in its own thread when count > 1; and the wall seconds."""
    results: list = [None] * count

    def run(i: int) -> None:
        results[i] = work(i)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(count)]
    start = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return results, time.perf_counter() - start


def profile_round(env: ShardedEnv, policies: list[NumpyActor], goals: np.ndarray, steps: int,
                  seed: int) -> dict[str, float]:
    """Microseconds per control step: each stage (mean over the shards), raw stepping, and the wall-clock of both."""
    raws, raw_wall = side_by_side(lambda i: raw_seconds(env.shards[i], steps), len(env.shards))
    start = time.perf_counter()
    stages = env.map(lambda i, shard: profile_shard(shard, policies[i], goals, steps, seed, i))
    wall = time.perf_counter() - start
    seconds = {stage: float(np.mean([shard[stage] for shard in stages])) for stage in STAGES[1:-2]}
    seconds.update(raw=float(np.mean(raws)), wall=wall, raw_wall=raw_wall)
    return {stage: 1e6 * value / steps for stage, value in seconds.items()}


def shard_setup(name: str, copies: int, index: int) -> tuple[BatchedEnv, NumpyActor, np.ndarray]:
    """Shard `index` of `name` (`copies`, seed [0, index], no pool), a fresh policy (seed 0) and 256 goals."""
    task = make_task(name)
    env = BatchedEnv(task, copies, nthread=0, seed=[0, index])
    torch.manual_seed(0)
    policy = NumpyActor(GaussianActor(task.obs_dim, task.act_dim))
    goals = np.random.default_rng(0).uniform(task.goal_low, task.goal_high, size=(256, task.goal_dim))
    return env, policy, goals


class ThreadShards:
    """Shards in threads of this process, as the sim node's ShardedEnv runs them (turns=False: without
    its Python turns, each numpy call that releases the GIL letting the other shard's Python cut in)."""

    def __init__(self, name: str, copies: int, shards: int, turns: bool):
        task = make_task(name)
        self.env = ShardedEnv(task, copies * shards, nthread=shards, seed=0, shards=shards)
        if not turns:
            self.env.python_turn = None
        torch.manual_seed(0)
        actor = GaussianActor(task.obs_dim, task.act_dim)
        self.policies = [NumpyActor(actor) for _ in range(shards)]
        self.goals = np.random.default_rng(0).uniform(task.goal_low, task.goal_high, size=(256, task.goal_dim))

    def round(self, steps: int, seed: int) -> dict[str, float]:
        return profile_round(self.env, self.policies, self.goals, steps, seed)

    def close(self) -> None:
        self.env.close()


def shard_process(name: str, copies: int, index: int, rounds: int, steps: int, barrier, results) -> None:
    """A child process's shard: per round, raw stepping then the collect, each between barriers."""
    env, policy, goals = shard_setup(name, copies, index)
    for r in range(rounds + 1):  # round 0 warms up
        count = 20 if r == 0 else steps
        barrier.wait()
        raw = raw_seconds(env, count)
        barrier.wait()
        stages = profile_shard(env, policy, goals, count, r, index)
        barrier.wait()
        results.put((index, raw, stages))
    env.close()


class ProcessShards:
    """Every shard in a process of its own (no GIL between the shards), stepped in rounds between barriers."""

    def __init__(self, name: str, copies: int, shards: int, rounds: int, steps: int):
        context = multiprocessing.get_context("fork")
        self.shards, self.barrier, self.results = shards, context.Barrier(shards + 1), context.Queue()
        self.children = [context.Process(target=shard_process, args=(name, copies, i, rounds, steps, self.barrier,
                                                                    self.results)) for i in range(shards)]
        for child in self.children:
            child.start()

    def round(self, steps: int, seed: int) -> dict[str, float]:
        self.barrier.wait()
        start = time.perf_counter()
        self.barrier.wait()
        raw_done = time.perf_counter()
        self.barrier.wait()
        wall = time.perf_counter() - raw_done
        reports = [self.results.get() for _ in range(self.shards)]
        seconds = {stage: float(np.mean([report[2][stage] for report in reports])) for stage in STAGES[1:-2]}
        seconds.update(raw=float(np.mean([report[1] for report in reports])), raw_wall=raw_done - start, wall=wall)
        return {stage: 1e6 * value / steps for stage, value in seconds.items()}

    def close(self) -> None:
        for child in self.children:
            child.join()


LAYOUTS = ("threads", "threads without turns", "processes")


def profile_env(name: str, copies: int, shards: int, rounds: int, steps: int, layouts: list[str]) -> list[dict]:
    """Per layout: median microseconds per step of each stage, and the sim's Python as a share of its
    physics; the layouts' rounds interleaved, so the machine's drift hits each alike."""
    runners = {layout: ProcessShards(name, copies, shards, rounds, steps) if layout == "processes"
               else ThreadShards(name, copies, shards, turns=layout == "threads") for layout in layouts}
    for runner in runners.values():
        runner.round(20, seed=0)  # warm-up: caches, first-call costs
    per_round = {layout: [] for layout in layouts}
    for r in range(rounds):
        for layout, runner in runners.items():
            per_round[layout].append(runner.round(steps, seed=r + 1))
    for runner in runners.values():
        runner.close()
    results = []
    for layout in layouts:
        medians = {stage: float(np.median([figures[stage] for figures in per_round[layout]])) for stage in STAGES}
        python = medians["policy"] + medians["env_python"] + medians["runner"]
        results.append({"env": name, "shards": shards, "side_by_side": layout,
                        "copies_per_shard": copies, "rounds": rounds, "steps": steps,
                        "us_per_step": medians, "python_share_of_physics": python / medians["physics"],
                        "wall_over_raw_wall": medians["wall"] / medians["raw_wall"],
                        "rounds_us_per_step": per_round[layout]})
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["point_mass_multipath", "free_ant"])
    parser.add_argument("--shards", type=int, nargs="+", default=[1, 2],
                        help="shards side by side, each in its own thread (the sim node runs 2)")
    parser.add_argument("--layouts", nargs="+", choices=LAYOUTS, default=list(LAYOUTS),
                        help="how 2 or more shards run side by side: the sim's threads taking turns at Python, "
                             "threads without turns, or processes of their own (no GIL between them)")
    parser.add_argument("--copies", type=int, help="copies per shard (default: 25 for the point mass, 100 for "
                        "the ant, what `goid train` collects with; its evaluations run 512)")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()
    if args.rounds < 1 or args.steps < 1 or min(args.shards) < 1 or (args.copies or 1) < 1:
        parser.error(f"--rounds, --steps, --shards and --copies must be >= 1, got {args.rounds}, {args.steps}, "
                     f"{args.shards}, {args.copies}")
    results = []
    for name in args.envs:
        for shards in args.shards:
            copies = args.copies or COPIES_PER_SHARD.get(name, 25)
            for result in profile_env(name, copies, shards, args.rounds, args.steps,
                                      args.layouts if shards > 1 else ["threads"]):
                report(result)
                results.append(result)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
            f.write("\n")


def report(result: dict) -> None:
    """One line per layout: each stage's microseconds per step, the Python's share, wall over raw wall."""
    stages = ", ".join(f"{stage} {result['us_per_step'][stage]:.1f}" for stage in STAGES)
    layout = f"{result['shards']} x {result['copies_per_shard']} copies in {result['side_by_side']}"
    print(f"{result['env']}, {layout}, us per step: {stages}; the sim's Python "
          f"{100 * result['python_share_of_physics']:.0f} % of its physics, wall / raw wall "
          f"{result['wall_over_raw_wall']:.2f}", flush=True)


if __name__ == "__main__":
    main()
