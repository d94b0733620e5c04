"""The policy node at real time: does it hold the env's control rate, how fast does a goal start moving it.

One process, loopback DDS (domain 230): a policy node (`rate` 1.0) and a client node that sends goals
one after another on /reach_goal for `--seconds` and records /policy/*, /tf and the action's topics
into a bag. Measured on the client's side, from the feedback messages' arrival:

- control rate: each goal's (feedback messages - 1) / (last arrival - first arrival), median over goals,
  against the env's 1 / control step (50 Hz for the point mass); the step intervals' median and 99th
  percentile, and the share of intervals over 1.5 control steps;
- feedback rate: feedback messages received per second of driving, against the steps the results report;
- latency: send_goal's call to the first feedback (one control step taken), median and max;
- the baseline in the same run: the same policy and env stepped as fast as they go (PolicyDriver alone),
  the headroom over real time.

Writes results/policy_play.{json,md} and results/policy_play.png (the maze, each goal's disc and the
path driven for the first round of goals, drawn from the bag alone).

    .venv/bin/python bench/policy_play.py [--run tests/fixtures/demo_policy.safetensors --env point_mass_multipath]
        [--seconds 60]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from goid_curriculum.ros.config import loopback_env

ROOT = Path(__file__).resolve().parents[1]
DOMAIN = 230
# Goals for the demo's policy: the start's corridor and the cells past its first turn, one it cannot reach.
GOALS = ((2.0, 0.0), (4.0, 0.0), (4.0, -2.0), (4.0, -4.0), (2.5, -4.5), (-4.0, 4.0), (1.5, -0.5), (4.5, -3.5))


def baseline_steps_per_second(task, act, steps: int = 4000) -> float:
    from policy_node.driver import PolicyDriver

    driver = PolicyDriver(task, act)
    try:
        outcome, started, done = driver.start(np.array(GOALS[1])), time.perf_counter(), 0
        while done < steps:
            outcome = driver.step()
            done += 1
            if outcome.ended:
                outcome = driver.start(np.array(GOALS[1]))
        return done / (time.perf_counter() - started)
    finally:
        driver.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", default=str(ROOT / "tests" / "fixtures" / "demo_policy.safetensors"))
    parser.add_argument("--env", default="point_mass_multipath")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--results", type=Path, default=ROOT / "results")
    parser.add_argument("--keep-bag", action="store_true", help="keep the recorded bag (its path is printed)")
    args = parser.parse_args()
    os.environ.update(loopback_env(DOMAIN))

    from goid_curriculum import ros
    from goid_curriculum.bag.recorder import Recorder
    from goid_curriculum.common.numpy_actor import NumpyActor
    from goid_curriculum.common.policy import actor_from_bytes
    from goid_curriculum.common.tasks import make_task
    from goid_curriculum.ros.action import ActionClient
    from goid_curriculum.runs.play_data import driven_paths
    from goid_curriculum.runs.plots import arena_for_env, play_figure
    from goid_curriculum.runs.policy_source import load_played_policy
    from policy_node.driver import policy_act
    from policy_node.node import ACTION_TYPE, PolicyNode

    load_before = os.getloadavg()[0]  # other processes' share of the cores while this measured
    played = load_played_policy(args.run, env=args.env)
    task = make_task(played.env)
    baseline = baseline_steps_per_second(task, policy_act(NumpyActor(actor_from_bytes(played.data)[0])))

    ros.init([])
    server = PolicyNode(parameter_overrides={"run": args.run, "env": args.env, "rate": 1.0})
    control_dt = server.driver.control_dt
    client_node = ros.Node("policy_play_bench")
    executor = ros.MultiThreadedExecutor()
    for node in (server, client_node):
        executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    workdir = Path(tempfile.mkdtemp(prefix="policy_play_"))
    recorder = Recorder(client_node, workdir / "bag", include=["^/policy/", "^/tf$", "^/reach_goal/"])
    recorder.start()
    client = ActionClient(client_node, ACTION_TYPE, "/reach_goal")
    assert client.wait_for_server(timeout_sec=10.0)
    time.sleep(1.0)  # the recorder finds the topics

    goals, started = [], time.monotonic()
    goal_type = ros.get_type(f"{ACTION_TYPE}_Goal")
    for goal in itertools.cycle(GOALS):
        if time.monotonic() - started >= args.seconds:
            break
        arrivals: list[tuple[float, int]] = []
        sent = time.monotonic()
        handle = client.send_goal(goal_type(goal=list(goal)),
                                  feedback_callback=lambda f, a=arrivals: a.append((time.monotonic(), f.steps)),
                                  timeout_sec=10.0)
        answer = handle.get_result_async().result(timeout=60.0)
        time.sleep(0.2)  # the last feedback arrives
        goals.append({"goal": goal, "sent": sent, "arrivals": arrivals, "steps": int(answer.result.steps),
                      "reached": bool(answer.result.reached)})
        print(f"goal {goal}: {'reached' if answer.result.reached else 'not reached'} in {answer.result.steps} steps, "
              f"{len(arrivals)} feedback messages, first after {1e3 * (arrivals[0][0] - sent):.1f} ms", flush=True)
    time.sleep(1.0)
    recorder.stop()
    executor.shutdown()
    server.destroy_node()
    client_node.destroy_node()
    ros.shutdown()

    rates, intervals, latencies, received, reported, driving = [], [], [], 0, 0, 0.0
    for entry in goals:
        times = np.array([t for t, _ in entry["arrivals"]])
        received += len(times)
        reported += entry["steps"]
        latencies.append(times[0] - entry["sent"])
        if len(times) > 1:
            span = times[-1] - times[0]
            driving += span
            rates.append((len(times) - 1) / span)
            intervals.extend(np.diff(times))
    intervals = np.array(intervals)
    summary = {
        "env": task.name, "policy": played.describe().replace(str(ROOT) + "/", ""), "seconds": args.seconds,
        "goals": len(goals), "reached": sum(g["reached"] for g in goals),
        "control_step_s": control_dt, "target_rate_hz": 1.0 / control_dt,
        "control_rate_hz_median": float(np.median(rates)),
        "control_rate_over_target": float(np.median(rates) * control_dt),
        "step_interval_ms_median": float(1e3 * np.median(intervals)),
        "step_interval_ms_p99": float(1e3 * np.percentile(intervals, 99)),
        "share_of_intervals_over_1_5_steps": float(np.mean(intervals > 1.5 * control_dt)),
        "feedback_received": received, "steps_reported": reported,
        "feedback_rate_hz": received / driving if driving else float("nan"),
        "latency_ms_median": float(1e3 * np.median(latencies)), "latency_ms_max": float(1e3 * np.max(latencies)),
        "baseline_steps_per_second": baseline, "headroom_over_real_time": baseline * control_dt,
        "cores": os.cpu_count(), "load_average_at_start": load_before,
    }
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "policy_play.json").write_text(json.dumps(summary, indent=2) + "\n")
    paths = driven_paths(workdir / "bag")[:len(GOALS)]  # the first round of goals (later rounds drive the same)
    figure = play_figure(arena_for_env(task.name), paths, task.success_radius, args.results / "policy_play.png",
                         title=f"{task.name}: goals given to the policy node, the paths it drove")
    rows = [
        f"# The policy node at real time ({task.name})",
        "",
        f"`bench/policy_play.py`: {summary['goals']} goals one after another for {args.seconds:g} s at `rate` 1.0 "
        f"({summary['reached']} reached), {summary['policy']}; loopback DDS, one process, {os.cpu_count()} cores, "
        f"load average {load_before:.1f} when it started (other processes on the machine).",
        "",
        "| measure | value |",
        "|---|---|",
        f"| control rate (median over goals) | {summary['control_rate_hz_median']:.2f} Hz of "
        f"{summary['target_rate_hz']:g} Hz ({summary['control_rate_over_target']:.3f}x) |",
        f"| step interval, median / 99th percentile | {summary['step_interval_ms_median']:.1f} / "
        f"{summary['step_interval_ms_p99']:.1f} ms (control step {1e3 * control_dt:g} ms) |",
        f"| intervals over 1.5 control steps | {100 * summary['share_of_intervals_over_1_5_steps']:.2f} % |",
        f"| feedback received / steps reported | {received} / {reported} ({summary['feedback_rate_hz']:.2f} Hz "
        "while driving) |",
        f"| goal sent to first feedback (one step taken), median / max | {summary['latency_ms_median']:.1f} / "
        f"{summary['latency_ms_max']:.1f} ms |",
        f"| baseline: the same policy and env as fast as they step | {baseline:,.0f} steps/s, "
        f"{summary['headroom_over_real_time']:.0f}x real time |",
        "",
        f"![paths driven]({figure.name})",
        "",
    ]
    (args.results / "policy_play.md").write_text("\n".join(rows))
    print("\n".join(rows))
    print(f"wrote {args.results / 'policy_play.json'}, {args.results / 'policy_play.md'}, {figure}")
    if not args.keep_bag:
        shutil.rmtree(workdir, ignore_errors=True)
    else:
        print(f"bag kept: {workdir / 'bag'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
