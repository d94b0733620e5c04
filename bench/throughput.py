"""Samples/s of `goid train` (recorder on) against raw batched MuJoCo stepping, same run (issue 7, "Measure").

Per env, rounds interleave, all with the same model, num_envs and rollout threads:

(a) raw: zero-action `mujoco.rollout` calls, one per control step, states carried between calls (the
    physics floor of closed-loop stepping; as (a) of bench/sim_throughput.py), through one pool of
    every core, and (a2) the same split as the sim node splits its copies (its shards, each stepped
    by its own thread, or in turn on fewer threads as the sim runs them with fewer; (a2) of
    bench/sim_throughput.py); both measured just before and just after each
    `goid train` run; the baseline of a round is the faster of the two;
(a3) the physics the run actually did: its last update's batch (the newest checkpoint's pending
    value-fit samples) stepped raw on the sim's shards, one rollout call per recorded step from the
    recorded states (qpos, qvel from the observations) with the recorded actions; printed with the
    share of those states in contact, to show what a trained policy's wall contacts cost against
    zero actions (information, not the baseline: it is one batch, the last and most trained);
(b) in-process `sim_node.runner.collect` of one update's samples with a fresh policy (the sim node's
    ShardedEnv + policy, no DDS), to split the learner's collect time into simulation and transfer;
(c) a real `goid train` subprocess (curriculum, sim, learner and recorder on loopback DDS in its own
    domain) for a few iterations; coverage evaluation is off (--coverage-every > iterations) because
    it is evaluation, not training. From the bag: the training window runs from the curriculum's
    stats for iteration 1 (bootstrap done) to its stats for iteration N + 1 (iteration N labelled);
    samples are the learner's total_samples; /learner/stats gives each update's collect, policy-step
    and value-fit seconds; the rest of the window is curriculum (labelling, buffers, goal generation),
    the run's last value fit (the others run inside the next collect), request round trips,
    checkpoints and policy/stat publishing.
    The end-to-end figure is env samples over process start to exit (start-up, bootstrap and
    figures included).

"beyond in-process collect" is the learner's collect time minus what (b) needs for the same samples:
the previous update's value fit, which the learner runs while the sims collect (on 2 cores it
takes CPU from the MuJoCo threads: +40 ms per point-mass collect), a trained policy's wall contacts
(collects slow down as the policy learns), the /sim/collect round trip, pose/report publishing, and
the recorder's and the other nodes' threads inside the goid train process, plus load noise between
(b) and (c).

The floor ratio is the run's time over its physics floor: the same env steps (training samples, and for
end to end the bootstrap's too) stepped raw with zero actions on the sim's shards and threads, (a2);
it is `floor_ratio` (window, end_to_end) in the JSON, beside `env`.

Ratios are medians over rounds of (c) / the baseline (the faster of the mean (a) and the mean (a2)
runs next to it); (c)/(a), (c)/(a2) and (c)/(a3) are printed too. Targets: >= 0.8 for the ant,
>= 0.5 for the point mass. The machine may be shared: the load average is printed with each env.

    .venv/bin/python bench/throughput.py [--envs point_mass_multipath free_ant] [--rounds 2]
        [--iterations-point-mass 3] [--iterations-ant 2] [--updates-per-iteration 5]
        [--num-envs 0] [--threads 0] [--domain 200] [--keep DIR] [--json results/throughput.json]
        [--value-baselines mlp linear] [--shard-layouts threads processes]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import mujoco
import numpy as np
from safetensors.numpy import load_file
from sim_throughput import raw_rollout  # (a) of bench/sim_throughput.py

from goid_curriculum.bag.reader import open_bag
from goid_curriculum.common.cores import available_cores, cpu_times, steal_share
from goid_curriculum.common.policy import GaussianActor
from goid_curriculum.common.tasks import make_task
from goid_curriculum.ros import loopback_env
from goid_curriculum.runs.run_data import diagnostic_values
from goid_curriculum.runs.train import TrainOptions
from learner_node import VALUE_BASELINES
from learner_node.checkpoint import LEARNER_TENSORS, latest_checkpoint
from sim_node.batched_env import BatchedEnv, ShardedEnv
from sim_node.runner import collect

TARGETS = {"point_mass": 0.5, "ant": 0.8}  # by agent: every point-mass maze, every ant


def raw_rate(env: BatchedEnv | ShardedEnv, seconds: float, steps: int = 0) -> float:
    """(a) on a BatchedEnv (its pool), (a2) on a ShardedEnv (its shards), for about `seconds`: median of runs.

    Each run is `steps` control steps (0: the task's horizon) from the start state.
    """
    steps = steps or env.task.horizon
    rates, start = [], time.perf_counter()
    while time.perf_counter() - start < seconds or len(rates) < 3:
        rates.append(steps_per_s(env, steps, lambda _index, shard: raw_rollout(shard, steps)))
    return statistics.median(rates)


def replay_controls(env: BatchedEnv, observations: np.ndarray, actions: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """A shard's recorded steps as rollout inputs: states (T, B, nstate) and controls (T, B, frame_skip, nu).

    The observations start with qpos and qvel (checked), which with the model's initial state are
    the full physics state (time aside); actions are clipped as `BatchedEnv.step` clips them.
    """
    model, task = env.model, env.task
    probe = np.random.default_rng(0).standard_normal((1, model.nq + model.nv))
    state = np.empty((1, task.state_dim))
    task.agent_state(probe[:, : model.nq], probe[:, model.nq:], state)
    if not np.allclose(state[:, : model.nq + model.nv], probe):
        raise ValueError(f"{task.name}: observations do not start with (qpos, qvel); cannot replay them")
    steps = len(observations) // env.num_envs
    states = np.tile(env.initial_state, (steps, env.num_envs, 1))
    states[:, :, env.qpos_slice] = observations[:, : model.nq].reshape(steps, env.num_envs, model.nq)
    states[:, :, env.qvel_slice] = observations[:, model.nq: model.nq + model.nv].reshape(steps, env.num_envs,
                                                                                       model.nv)
    clipped = np.clip(actions.reshape(steps, env.num_envs, model.nu), env.ctrl_low, env.ctrl_high)
    controls = np.ascontiguousarray(np.repeat(clipped[:, :, None, :], task.frame_skip, axis=2))
    return states, controls


def replay(env: BatchedEnv, states: np.ndarray, controls: np.ndarray) -> None:
    """One rollout call per recorded step, each from the recorded states with the recorded controls."""
    for step_states, step_controls in zip(states, controls):
        env.rollout(step_states, step_controls, env.trajectory, env.sensordata)


def run_batch(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Observations and actions of the run's last update (its newest checkpoint's pending value fit)."""
    directory = latest_checkpoint(run_dir / "checkpoint")
    if directory is None:
        raise RuntimeError(f"{run_dir}: no checkpoint to replay")
    tensors = load_file(directory / LEARNER_TENSORS)
    return tensors["pending.observations"], tensors["pending.actions"]


def replay_rate(env: ShardedEnv, observations: np.ndarray, actions: np.ndarray, repeats: int = 3) -> float:
    """(a3): env-steps/s of the recorded batch stepped raw on the sim's shards, on the sim's threads.

    The batch is time-major over the sim's copies, shard 0's first in each step (`runner.merge_shards`).
    """
    steps = len(observations) // env.num_envs
    rows = np.arange(steps * env.num_envs).reshape(steps, env.num_envs)
    bounds = np.cumsum([0] + [shard.num_envs for shard in env.shards])
    inputs = [replay_controls(shard, observations[rows[:, low:high].ravel()], actions[rows[:, low:high].ravel()])
              for shard, low, high in zip(env.shards, bounds[:-1], bounds[1:])]
    return statistics.median(steps_per_s(env, steps, lambda index, shard: replay(shard, *inputs[index]))
                             for _ in range(repeats))


def steps_per_s(env: BatchedEnv | ShardedEnv, steps: int, work: Callable[[int, BatchedEnv], object]) -> float:
    """Env-steps/s of `work(i, shard)` (`steps` control steps of every shard) through `env.map`.

    `map` runs the shards on the sim's own threads (in turn when there are fewer threads than
    shards, as with `--threads 1`); a BatchedEnv is one shard stepped through its pool.
    """
    start = time.perf_counter()
    env.map(work)
    return steps * env.num_envs / (time.perf_counter() - start)


def contact_fraction(env: BatchedEnv, observations: np.ndarray, samples: int = 2000) -> float:
    """Share of the recorded states (a random subset) in which the agent touches something."""
    model, data = env.model, mujoco.MjData(env.model)
    rows = np.random.default_rng(0).choice(len(observations), size=min(samples, len(observations)), replace=False)
    touching = 0
    for row in rows:
        data.qpos[:] = observations[row, : model.nq]
        data.qvel[:] = observations[row, model.nq: model.nq + model.nv]
        mujoco.mj_forward(model, data)
        touching += data.ncon > 0
    return touching / len(rows)


def direct_collect_rate(env: ShardedEnv, actor: GaussianActor, goals: np.ndarray, samples: int, seed: int) -> float:
    """(b): samples/s of one in-process collect of `samples`."""
    start = time.perf_counter()
    experience, _ = collect(env, actor, goals, samples, seed)
    return experience.num_steps * experience.num_envs / (time.perf_counter() - start)


@dataclass
class TrainRun:
    """What one `goid train` run took, read from its bag and its process."""

    iterations: int
    samples: float
    window_s: float  # curriculum stats of iteration 1 -> of iteration N + 1
    collect_s: float  # sum over updates of the learner's collect_seconds (the last value fit runs inside)
    policy_s: float  # sum of policy_seconds (advantages + TRPO policy step, between collects)
    value_fit_s: float  # sum of value_fit_seconds (during the next collect; the run's last one at its end)
    rest_s: float  # window - collect - policy: curriculum, the last fit, round trips, checkpoints, publishing
    before_window_s: float  # process start -> iteration 1 (start-up + bootstrap)
    end_to_end_s: float  # process start -> exit
    update_count: int

    @property
    def samples_per_s(self) -> float:
        """Training throughput over the training window."""
        return self.samples / self.window_s

    @property
    def end_to_end_samples_per_s(self) -> float:
        """Env samples over the whole process lifetime."""
        return self.samples / self.end_to_end_s


def read_train_run(bag_path: Path, iterations: int, started_ns: int, end_to_end_s: float) -> TrainRun:
    """Training window, samples and the learner's collect/update seconds from a run's bag."""
    stats_time: dict[int, int] = {}
    collect_s = policy_s = value_fit_s = samples = 0.0
    updates = 0
    with open_bag(bag_path) as bag:
        for item in bag.messages(["/curriculum/stats", "/learner/stats"]):
            values = diagnostic_values(item.message)
            if "iteration" not in values:
                continue
            iteration = int(float(values["iteration"]))
            if item.topic == "/curriculum/stats":
                stats_time.setdefault(iteration, item.log_time_ns)
            elif "collect_seconds" in values and 1 <= iteration <= iterations:
                collect_s += float(values["collect_seconds"])
                policy_s += float(values["policy_seconds"])
                value_fit_s += float(values["value_fit_seconds"])
                samples = max(samples, float(values["total_samples"]))
                updates += 1
    if 1 not in stats_time or iterations + 1 not in stats_time:
        raise RuntimeError(f"{bag_path}: no curriculum stats for iteration 1 and {iterations + 1} "
                           f"(have {sorted(stats_time)}); did the run finish?")
    window = (stats_time[iterations + 1] - stats_time[1]) / 1e9
    return TrainRun(iterations=iterations, samples=samples, window_s=window, collect_s=collect_s,
                    policy_s=policy_s, value_fit_s=value_fit_s, rest_s=window - collect_s - policy_s,
                    before_window_s=(stats_time[1] - started_ns) / 1e9, end_to_end_s=end_to_end_s,
                    update_count=updates)


def run_goid_train(env_name: str, iterations: int, updates: int, num_envs: int, threads: int, domain: int,
                   out: Path, log: Path, value_baseline: str, shard_processes: bool | None = None) -> TrainRun:
    """(c): one `goid train` subprocess on loopback DDS; its numbers from the bag.

    shard_processes: the sim's shards in processes of their own (True) or threads (False); None leaves
    the sim parameter at its default.
    """
    command = [sys.executable, "-m", "goid_curriculum.cli.main", "train", "--env", env_name,
               "--iterations", str(iterations), "--updates-per-iteration", str(updates),
               "--num-envs", str(num_envs), "--coverage-every", str(iterations + 1), "--out", str(out),
               "--value-baseline", value_baseline]
    if shard_processes is not None:
        command += ["--param", f"sim.shard_processes={str(shard_processes).lower()}"]
    if threads:
        command += ["--threads", str(threads)]
    env = {**os.environ, **loopback_env(domain)}
    started_ns = time.time_ns()
    start = time.perf_counter()
    with open(log, "wb") as log_file:
        result = subprocess.run(command, stdout=log_file, stderr=subprocess.STDOUT, env=env, timeout=3600)
    end_to_end = time.perf_counter() - start
    if result.returncode != 0:
        raise RuntimeError(f"goid train exited {result.returncode}; see {log}")
    return read_train_run(out / "bag", iterations, started_ns, end_to_end)


def bench_env(name: str, value_baseline: str, args: argparse.Namespace, work: Path, domain: int,
              shard_layout: str = "processes") -> dict:
    """Interleaved rounds of (a), (b), (c), (a) for one env and critic; prints and returns medians and ratios.

    shard_layout "processes": (b) and (c) with the sim's shards in processes of their own (sim
    parameter shard_processes); (a2) stays raw stepping in threads, the same floor.
    """
    task = make_task(name)
    num_envs = args.num_envs or task.default_num_envs()
    nthread = args.threads or available_cores()  # the sim node's default: every core
    iterations = args.iterations_point_mass if name.startswith("point_mass") else args.iterations_ant
    processes = shard_layout == "processes"
    env = BatchedEnv(task, num_envs, nthread=nthread, seed=0)
    sharded = ShardedEnv(task, num_envs, nthread=nthread, seed=0)  # the sim node's defaults
    collecting = ShardedEnv(task, num_envs, nthread=nthread, seed=0, processes=True) if processes else sharded
    actor = GaussianActor(task.obs_dim, task.act_dim)
    goals = task.sample_feasible(300, np.random.default_rng(0))
    raw_rate(env, 0.5)  # warm-up: thread pool, caches
    raw_rate(sharded, 0.5)
    direct_collect_rate(collecting, actor, goals, num_envs * 5, seed=0)
    rows = []
    for r in range(args.rounds):
        cpu_before = cpu_times()
        pooled_before, split_before = raw_rate(env, args.raw_seconds), raw_rate(sharded, args.raw_seconds)
        direct = direct_collect_rate(collecting, actor, goals, task.samples_per_update, seed=r)
        run_name = f"{name}_{value_baseline}_{shard_layout}_r{r}"
        run = run_goid_train(name, iterations, args.updates_per_iteration, num_envs, args.threads, domain + r,
                             work / run_name, work / f"{run_name}.log", value_baseline, processes)
        pooled_after, split_after = raw_rate(env, args.raw_seconds), raw_rate(sharded, args.raw_seconds)
        observations, actions = run_batch(work / run_name)
        replayed = replay_rate(sharded, observations, actions)
        touching = contact_fraction(env, observations)
        pooled, split = (pooled_before + pooled_after) / 2, (split_before + split_after) / 2
        stolen = steal_share(cpu_before, cpu_times())  # the host's share: ratios under steal are suspect
        rows.append({"raw_pooled": pooled, "raw_split": split, "raw_replay": replayed, "contact_fraction": touching,
                     "direct_collect": direct, "train": run.samples_per_s, "end_to_end": run.end_to_end_samples_per_s,
                     "raw": max(pooled, split), "ratio": run.samples_per_s / max(pooled, split),
                     "ratio_pooled": run.samples_per_s / pooled, "ratio_split": run.samples_per_s / split,
                     "ratio_replay": run.samples_per_s / replayed,
                     "ratio_end_to_end": run.end_to_end_samples_per_s / max(pooled, split), "run": asdict(run),
                     "cpu_steal": stolen})
        print(f"  round {r}: raw pooled {pooled:,.0f} ({pooled_before:,.0f}, {pooled_after:,.0f}), split "
              f"{split:,.0f} ({split_before:,.0f}, {split_after:,.0f}), the run's last batch replayed {replayed:,.0f} "
              f"({100 * touching:.0f} % of its states in contact), in-process collect {direct:,.0f}, goid train "
              f"{run.samples_per_s:,.0f} samples/s over {run.window_s:.1f} s ({run.samples:,.0f} samples), "
              f"end-to-end {run.end_to_end_samples_per_s:,.0f}"
              + ("" if stolen is None else f", the host's CPU steal {100 * stolen:.1f} %"), flush=True)
    env.close()
    sharded.close()
    collecting.close()

    def median(key: str) -> float:
        return float(np.median([row[key] for row in rows]))

    def median_run(key: str) -> float:
        return float(np.median([row["run"][key] for row in rows]))

    samples = median_run("samples")
    window, collect_s, policy_s, value_fit_s, rest_s = (
        median_run(k) for k in ("window_s", "collect_s", "policy_s", "value_fit_s", "rest_s"))
    updates = median_run("update_count")
    sim_s = samples / median("direct_collect")  # what the same samples cost in-process (fresh policy)
    physics_s = samples / median("raw_replay")  # at the rate of the run's last batch, stepped raw
    target = TARGETS["point_mass" if name.startswith("point_mass") else "ant"]
    ratio = median("ratio")
    load = os.getloadavg()
    print(f"{name}, value_baseline {value_baseline}: num_envs {num_envs} in {len(sharded.shards)} shards "
          f"({shard_layout}), "
          f"nthread {nthread}, {iterations} iterations x "
          f"{args.updates_per_iteration} updates x {task.samples_per_update:,} samples, rounds {args.rounds}, "
          f"load {load[0]:.1f}/{load[1]:.1f} (1/5 min) on {os.cpu_count()} cores")
    print(f"  (a)  raw rollout, zero actions, one pool   : {median('raw_pooled'):10,.0f} env-steps/s")
    print(f"  (a2) raw rollout, zero actions, the shards : {median('raw_split'):10,.0f} env-steps/s")
    print(f"  (a3) raw rollout, the run's last batch     : {median('raw_replay'):10,.0f} env-steps/s   "
          f"({100 * median('contact_fraction'):.0f} % of its states in contact; (a3)/(a2) "
          f"{median('raw_replay') / median('raw_split'):.2f})")
    print(f"  (b)  in-process collect, fresh policy      : {median('direct_collect'):10,.0f} samples/s")
    print(f"  (c)  goid train, training window           : {median('train'):10,.0f} samples/s   "
          f"(c)/baseline = {ratio:.3f} (target >= {target}) {'ok' if ratio >= target else 'MISSED'}; (c)/(a) "
          f"{median('ratio_pooled'):.3f}, (c)/(a2) {median('ratio_split'):.3f}, (c)/(a3) {median('ratio_replay'):.3f}")
    print(f"       goid train, end-to-end                : {median('end_to_end'):10,.0f} samples/s   / baseline = "
          f"{median('ratio_end_to_end'):.3f}  (start-up + bootstrap {median_run('before_window_s'):.1f} s, "
          f"process {median_run('end_to_end_s'):.1f} s)")
    # The physics floor: the run's env steps (its training samples, and the bootstrap's before the window)
    # stepped raw with zero actions on the sim's own shards and threads, (a2).
    floor_window_s = samples / median("raw_split")
    bootstrap_steps = task.samples_per_update  # the learner's bootstrap collect, inside the end-to-end time
    floor_end_to_end_s = (samples + bootstrap_steps) / median("raw_split")
    floor_ratio = {"window": window / floor_window_s, "end_to_end": median_run("end_to_end_s") / floor_end_to_end_s}
    print(f"  floor ratio (time / the same env steps stepped raw on the shards, (a2)): window "
          f"{floor_ratio['window']:.2f}, end-to-end {floor_ratio['end_to_end']:.2f}")
    print(f"  where the training window goes (medians, {window:.1f} s, {updates:.0f} updates):")
    for label, seconds in (("collect (learner's view)", collect_s),
                           ("  of which simulation, in-process rate", min(sim_s, collect_s)),
                           ("  of which physics alone, at (a3)'s rate", physics_s),
                           ("  beyond in-process collect (see doc)", max(collect_s - sim_s, 0.0)),
                           ("value fits (all but the last inside collects)", value_fit_s),
                           ("TRPO policy step + advantages", policy_s),
                           ("curriculum, last fit, round trips, ckpts", rest_s)):
        print(f"    {label:40s} {seconds:7.2f} s  {100 * seconds / window:5.1f} %")
    return {"env": name, "value_baseline": value_baseline, "shard_layout": shard_layout, "floor_ratio": floor_ratio,
            "num_envs": num_envs,
            "nthread": nthread,
            "iterations": iterations,
            "updates_per_iteration": args.updates_per_iteration, "samples_per_update": task.samples_per_update,
            "rounds": rows, "load_average": load, "target": target,
            "shards": len(sharded.shards),
            "median": {"raw_pooled": median("raw_pooled"), "raw_split": median("raw_split"),
                       "raw_replay": median("raw_replay"), "contact_fraction": median("contact_fraction"),
                       "raw": median("raw"), "ratio_pooled": median("ratio_pooled"),
                       "ratio_split": median("ratio_split"), "ratio_replay": median("ratio_replay"),
                       "direct_collect": median("direct_collect"), "train": median("train"),
                       "end_to_end": median("end_to_end"),
                       "ratio": ratio, "ratio_end_to_end": median("ratio_end_to_end")},
            "breakdown_s": {"window": window, "collect": collect_s, "simulation_in_process": sim_s,
                            "physics_raw": physics_s, "policy_step": policy_s, "value_fit": value_fit_s,
                            "rest": rest_s}}


def main() -> None:
    """Run the benchmark for the chosen envs."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["point_mass_multipath", "free_ant"])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--iterations-point-mass", type=int, default=3)
    parser.add_argument("--iterations-ant", type=int, default=2)
    parser.add_argument("--updates-per-iteration", type=int, default=5)
    parser.add_argument("--num-envs", type=int, default=0, help="0: the sim node's default, samples/horizon")
    parser.add_argument("--threads", type=int, default=0,
                        help="threads of the raw baselines and `goid train --threads` (0: every core, the default); "
                             "below the core count, the learner's work gets cores of its own")
    parser.add_argument("--raw-seconds", type=float, default=3.0, help="length of each raw stepping measurement")
    parser.add_argument("--domain", type=int, default=200, help="DDS domain id of the first goid train run")
    parser.add_argument("--keep", type=Path, help="keep the runs' directories here (default: a temp dir)")
    parser.add_argument("--json", type=Path, help="also write the numbers here")
    parser.add_argument("--value-baselines", nargs="+", choices=VALUE_BASELINES,
                        default=[TrainOptions().value_baseline],
                        help="the learner's critics to run (c) with, each against its own raw stepping")
    parser.add_argument("--shard-layouts", nargs="+", choices=("threads", "processes"), default=["processes"],
                        help="the sim's shards in processes of their own (its default) or in threads "
                             "(sim parameter shard_processes), each measured in turn")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="goid-throughput-")) if args.keep is None else args.keep
    work.mkdir(parents=True, exist_ok=True)
    results = []
    try:
        entries = [(name, baseline, layout) for name in args.envs for baseline in args.value_baselines
                   for layout in args.shard_layouts]
        for index, (name, baseline, layout) in enumerate(entries):
            results.append(bench_env(name, baseline, args, work, args.domain + index * args.rounds, layout))
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
