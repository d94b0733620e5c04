"""A whole `goid train` run against its physics floor: run time over the same env steps stepped raw.

One `goid train` subprocess (curriculum, sim, learner and recorder on loopback DDS in its own domain),
at the paper's budget by default, alone on the machine. Its bag's `/sim/stats` give every env step
the sims took: the collects' (training samples and the bootstrap) and the evaluations' (coverage,
rollout labels, the oracle). The floor is those steps stepped raw with zero actions on the sim's own
shards and threads (`bench/throughput.py`'s (a2)), at the width each kind ran at: the collect copies
(`num_envs`) for collects, the evaluation copies (`evaluate_envs`, 1,024) for evaluations. An
evaluation's tail steps fewer copies than its width, so its floor is a lower bound (it flatters the
physics). Raw rates are measured just before and just after the run; their mean is the rate.

    floor_ratio.end_to_end   process start to exit / the floor
    floor_ratio.collect      the sims' collect seconds / the collects' floor (the policy acting, the
                             sim's Python, and whatever the learner's value fit takes from them)
    floor_ratio.evaluate     the sims' evaluate seconds / the evaluations' floor

The process time is split into the sims' collects and evaluations, the learner's TRPO steps (the
value fits run inside the collects) and the rest (start-up, curriculum, round trips, checkpoints,
figures). The run's last training batch, replayed raw (the final policy's states and actions,
`bench/throughput.py`'s (a3)), gives the physics a trained policy costs against zero actions'
(its wall contacts): `final_policy_floor_ratio`. And the run's own physics: the sim runs with
`physics_timing` on and its `/sim/stats` carry the CPU seconds its shards spent inside
`mujoco.rollout`; over the threads that step them side by side that is `in_run_floor_s`, the
physics as the run did it (its policy's contacts included) on the machine as it was during the
run, and `in_run_floor_ratio` the run against it, immune to the machine's drift. Where the raw
rates before and after differ by more than 10 % (the machine's speed drifts) it warns and records
the end-to-end ratio at each rate alone (`end_to_end_at`). Printed, and written as JSON with the
run's `env`.

    .venv/bin/python bench/floor_run.py --env point_mass_multipath --value-baseline linear \\
        --json results/floor_run_point_mass_linear.json
    .venv/bin/python bench/floor_run.py --env free_ant --value-baseline mlp --json results/floor_run_free_ant_mlp.json

Extra `goid train` options follow `--`, e.g. `--num-envs 200 -- --samples-per-update 1000` (a smoke run).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from throughput import raw_rate, replay_rate, run_batch  # (a2), (a3) of bench/throughput.py on a ShardedEnv

from goid_curriculum.bag.reader import open_bag
from goid_curriculum.common.cores import available_cores, cpu_times, steal_share
from goid_curriculum.common.tasks import TASKS, make_task
from goid_curriculum.ros import loopback_env
from goid_curriculum.runs.run_data import bag_paths, diagnostic_values
from learner_node import VALUE_BASELINES
from sim_node.batched_env import DEFAULT_SHARDS, ShardedEnv
from sim_node.node import REQUEST_KINDS, SimParameters

SIM_STATS_TOPIC, LEARNER_STATS_TOPIC = "/sim/stats", "/learner/stats"
DRIFT_WARNING = 0.10  # raw stepping before and after a run further apart than this: the ratio is uncertain


def run_sums(run_dir: Path) -> dict[str, dict[str, float]]:
    """Per request kind the sims' env steps and seconds, and the learner's stage seconds, over the run's bags."""
    sums = {kind: {"env_steps": 0.0, "seconds": 0.0, "requests": 0.0, "copies": 0.0, "physics_seconds": 0.0}
            for kind in REQUEST_KINDS}
    learner = {"collect_seconds": 0.0, "policy_seconds": 0.0, "value_fit_seconds": 0.0, "updates": 0.0}
    for bag_path in bag_paths(run_dir):
        with open_bag(bag_path) as bag:
            if SIM_STATS_TOPIC not in bag.topics:
                raise RuntimeError(f"{bag_path}: no {SIM_STATS_TOPIC}; it was recorded by a sim without it")
            for item in bag.messages([SIM_STATS_TOPIC, LEARNER_STATS_TOPIC]):
                values = diagnostic_values(item.message)
                if item.topic == SIM_STATS_TOPIC:
                    kind = sums[values["request"]]
                    kind["env_steps"] += float(values["env_steps"])
                    kind["seconds"] += float(values["seconds"])
                    kind["physics_seconds"] += float(values.get("physics_seconds", 0.0))
                    kind["requests"] += 1
                    kind["copies"] = float(values["copies"])
                elif "collect_seconds" in values:
                    for key in ("collect_seconds", "policy_seconds", "value_fit_seconds"):
                        learner[key] += float(values[key])
                    learner["updates"] += 1
    return {**sums, "learner": learner}


def raw_rates(task_name: str, widths: dict[str, int], nthread: int, seconds: float, steps: int
              ) -> dict[str, float]:
    """(a2) per request kind: zero-action env steps/s on shards of that kind's width, `steps` steps a run."""
    task, rates = make_task(task_name), {}
    for kind, width in widths.items():
        env = ShardedEnv(task, width, nthread=nthread, seed=0, shards=DEFAULT_SHARDS)
        try:
            raw_rate(env, 0.3, steps)  # warm-up: thread pool, caches
            rates[kind] = raw_rate(env, seconds, steps)
        finally:
            env.close()
    return rates


def final_policy_rate(run_dir: Path, task_name: str, width: int, nthread: int) -> float:
    """(a3): env steps/s of the run's last training batch (the final policy's states and actions) replayed raw.

    Zero actions keep the agent at its start, away from the walls; a trained policy presses on them,
    and its contacts cost physics that the floor does not hold. This rate says how much.
    """
    env = ShardedEnv(make_task(task_name), width, nthread=nthread, seed=0, shards=DEFAULT_SHARDS)
    try:
        return replay_rate(env, *run_batch(run_dir))
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", choices=sorted(TASKS), default="point_mass_multipath")
    parser.add_argument("--value-baseline", choices=VALUE_BASELINES, default="mlp")
    parser.add_argument("--iterations", type=int, default=500, help="outer iterations (default: the paper's 500)")
    parser.add_argument("--num-envs", type=int, default=0, help="goid train --num-envs (0: the sim's default)")
    parser.add_argument("--threads", type=int, default=0, help="goid train --threads and the raw stepping's "
                                                                "(0: every core)")
    parser.add_argument("--raw-seconds", type=float, default=5.0, help="length of each raw stepping measurement")
    parser.add_argument("--raw-steps", type=int, default=0, help="control steps per raw run (0: the horizon)")
    parser.add_argument("--domain", type=int, default=208, help="DDS domain id of the run")
    parser.add_argument("--out", type=Path, help="the run's directory (default: a new temporary one, kept)")
    parser.add_argument("--json", type=Path, help="also write the numbers here")
    parser.add_argument("train_args", nargs=argparse.REMAINDER, help="-- then more goid train options")
    args = parser.parse_args()
    extra = args.train_args[1:] if args.train_args[:1] == ["--"] else args.train_args
    task = make_task(args.env)
    nthread = args.threads or available_cores()
    widths = {"collect": args.num_envs or task.default_num_envs(), "evaluate": SimParameters().evaluate_envs}
    run_dir = args.out or Path(tempfile.mkdtemp(prefix="goid-floor-run-")) / "run"
    if run_dir.exists():
        parser.error(f"--out {run_dir} exists; give a new directory")

    before = raw_rates(args.env, widths, nthread, args.raw_seconds, args.raw_steps)
    command = [sys.executable, "-m", "goid_curriculum.cli.main", "train", "--env", args.env,
               "--iterations", str(args.iterations), "--value-baseline", args.value_baseline,
               "--out", str(run_dir), *(["--threads", str(args.threads)] if args.threads else []),
               *(["--num-envs", str(args.num_envs)] if args.num_envs else []),
               "--param", "sim.physics_timing=true", *extra]
    print(f"floor run: {' '.join(command[3:])}", flush=True)
    cpu_before = cpu_times()
    start = time.perf_counter()
    result = subprocess.run(command, env={**os.environ, **loopback_env(args.domain)}, timeout=6 * 3600)
    process_s = time.perf_counter() - start
    stolen = steal_share(cpu_before, cpu_times())
    if result.returncode != 0:
        sys.exit(f"floor_run: goid train exited {result.returncode}; its run is in {run_dir}")
    after = raw_rates(args.env, widths, nthread, args.raw_seconds, args.raw_steps)
    rates = {kind: (before[kind] + after[kind]) / 2 for kind in widths}
    final_policy = final_policy_rate(run_dir, args.env, widths["collect"], nthread)

    sums = run_sums(run_dir)
    floor = {kind: sums[kind]["env_steps"] / rates[kind] for kind in REQUEST_KINDS}
    floor_s = sum(floor.values())
    learner = sums["learner"]
    sim_s = {kind: sums[kind]["seconds"] for kind in REQUEST_KINDS}
    floor_ratio = {"end_to_end": process_s / floor_s,
                   **{kind: sim_s[kind] / floor[kind] for kind in REQUEST_KINDS if floor[kind] > 0}}
    # The machine's speed can drift during a run: the end-to-end ratio at the rate before and after alone.
    ratio_at = {name: process_s / sum(sums[kind]["env_steps"] / measured[kind] for kind in REQUEST_KINDS)
                for name, measured in (("raw_before", before), ("raw_after", after))}
    drift = max(abs(after[kind] / before[kind] - 1) for kind in widths)
    # The floor as the run stepped it: its shards' CPU seconds inside rollout, over the threads that
    # step them side by side (as (a2) does), on the machine as it was during the run.
    workers = min(DEFAULT_SHARDS, nthread)
    in_run_floor = {kind: sums[kind]["physics_seconds"] / workers for kind in REQUEST_KINDS}
    in_run_ratio = ({"end_to_end": process_s / sum(in_run_floor.values()),
                     **{kind: sim_s[kind] / in_run_floor[kind] for kind in REQUEST_KINDS if in_run_floor[kind] > 0}}
                    if sum(in_run_floor.values()) > 0 else None)
    # The collects against the final policy's own physics instead of zero actions' (a bound: early
    # policies touch the walls less).
    # Replayed right after the after-rate was measured: its ratio to that, applied to the run's rate.
    final_policy_factor = final_policy / after["collect"]
    final_policy_floor = {"collect": sums["collect"]["env_steps"] / (final_policy_factor * rates["collect"]),
                          "evaluate": floor["evaluate"]}
    final_policy_ratio = {"collect": sim_s["collect"] / final_policy_floor["collect"],
                          "end_to_end": process_s / sum(final_policy_floor.values())}
    rest_s = process_s - sim_s["collect"] - sim_s["evaluate"] - learner["policy_seconds"]
    breakdown = {"sim_collect": sim_s["collect"], "sim_evaluate": sim_s["evaluate"],
                 "learner_policy_step": learner["policy_seconds"],
                 "learner_value_fit_inside_collects": learner["value_fit_seconds"], "rest": rest_s}
    print(f"{args.env}, value_baseline {args.value_baseline}: {args.iterations} iterations in "
          f"{process_s / 60:.1f} min on {nthread} threads"
          + ("" if stolen is None else f" (the host's CPU steal {100 * stolen:.1f} %)"))
    for kind in REQUEST_KINDS:
        print(f"  {kind:8s}: {sums[kind]['env_steps']:14,.0f} env steps in {sums[kind]['requests']:5.0f} requests, "
              f"{sim_s[kind]:8.1f} s in the sims; floor {floor[kind]:7.1f} s at {rates[kind]:9,.0f} raw steps/s "
              f"({widths[kind]} copies; before {before[kind]:,.0f}, after {after[kind]:,.0f})")
    print(f"  floor ratio: end to end {floor_ratio['end_to_end']:.2f} (process {process_s:.0f} s / floor "
          f"{floor_s:.0f} s); " + ", ".join(f"{kind} {floor_ratio[kind]:.2f}" for kind in REQUEST_KINDS
                                               if kind in floor_ratio))
    for label, seconds in breakdown.items():
        print(f"    {label:36s} {seconds:8.1f} s  {100 * seconds / process_s:5.1f} %")
    if in_run_ratio is not None:
        print(f"  in the run, its physics (rollout CPU seconds / {workers} threads): collect "
              f"{in_run_floor['collect']:.1f} s, evaluate {in_run_floor['evaluate']:.1f} s; against it the run is "
              f"{in_run_ratio['end_to_end']:.2f}, " + ", ".join(f"{kind} {in_run_ratio[kind]:.2f}"
                                                           for kind in REQUEST_KINDS if kind in in_run_ratio))
    print(f"  the final policy's last batch replayed raw: {final_policy:,.0f} steps/s, {final_policy_factor:.2f} of "
          f"zero actions' just before it; against it the collects are {final_policy_ratio['collect']:.2f} times "
          f"their physics, the run {final_policy_ratio['end_to_end']:.2f}")
    if drift > DRIFT_WARNING:
        print(f"  warning: raw stepping moved {100 * drift:.0f} % between before and after the run; the end-to-end "
              f"ratio is {ratio_at['raw_before']:.2f} at the before-rate, {ratio_at['raw_after']:.2f} at the "
              f"after-rate. Run it again with nothing else on the machine.")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        record = {"env": args.env, "value_baseline": args.value_baseline, "floor_ratio": floor_ratio,
                  "iterations": args.iterations, "train_args": extra, "nthread": nthread, "widths": widths,
                  "process_s": process_s, "floor_s": floor, "raw_steps_per_s": rates,
                  "raw_before": before, "raw_after": after, "raw_drift": drift,
                  "end_to_end_at": ratio_at, "in_run_floor_s": in_run_floor, "in_run_floor_ratio": in_run_ratio,
                  "final_policy_steps_per_s": final_policy, "final_policy_over_raw_after": final_policy_factor,
                  "final_policy_floor_ratio": final_policy_ratio,
                  "env_steps": {kind: sums[kind]["env_steps"] for kind in REQUEST_KINDS},
                  "breakdown_s": breakdown, "learner_updates": learner["updates"], "cpu_steal": stolen,
                  "load_average": os.getloadavg(), "run_dir": str(run_dir)}
        args.json.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
