"""bench/floor_run.py on a tiny run: every env step the sims took is in the floor, and the ratio is run time over it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ITERATIONS, UPDATES, SAMPLES = 2, 2, 1000


def test_the_floor_holds_every_collect_and_evaluation_step_of_the_run(ros_env, tmp_path):
    out = tmp_path / "floor.json"
    command = [sys.executable, "bench/floor_run.py", "--iterations", str(ITERATIONS), "--raw-seconds", "0.2",
               "--raw-steps", "20", "--threads", "1", "--domain", ros_env["ROS_DOMAIN_ID"],
               "--out", str(tmp_path / "run"),
               "--json", str(out), "--num-envs", "200", "--", "--samples-per-update", str(SAMPLES),
               "--updates-per-iteration", str(UPDATES), "--coverage-every", "1", "--coverage-rollouts", "1"]
    result = subprocess.run(command, cwd=ROOT, env=ros_env, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    record = json.loads(out.read_text())
    # The learner's samples and its bootstrap collect, as /sim/stats counted them.
    assert record["env_steps"]["collect"] == ITERATIONS * UPDATES * SAMPLES + SAMPLES
    # Coverage after iterations 0, 1 and 2: 272 grid goals once each, at least one step per episode.
    assert record["env_steps"]["evaluate"] >= 3 * 272
    floor = record["floor_s"]
    for kind in ("collect", "evaluate"):
        assert abs(floor[kind] - record["env_steps"][kind] / record["raw_steps_per_s"][kind]) < 1e-9
    assert record["floor_ratio"]["end_to_end"] == record["process_s"] / sum(floor.values())
    # The run does more than step physics: start-up, the learner and the figures are on top of it.
    assert record["floor_ratio"]["end_to_end"] > 1 and record["env"] == "point_mass_multipath"
    assert "floor ratio: end to end" in result.stdout
    # The ratio at each raw rate alone (the machine's speed can drift), and a drift past 10 % is said.
    for name, at in record["end_to_end_at"].items():
        floor_at = sum(record["env_steps"][k] / record[name][k] for k in ("collect", "evaluate"))
        assert abs(at - record["process_s"] / floor_at) < 1e-9
    drift = max(abs(record["raw_after"][k] / record["raw_before"][k] - 1) for k in ("collect", "evaluate"))
    # The final policy's batch replayed: a rate, and the collects' ratio against it.
    factor = record["final_policy_steps_per_s"] / record["raw_after"]["collect"]
    assert factor == record["final_policy_over_raw_after"]
    replayed_floor = record["env_steps"]["collect"] / (factor * record["raw_steps_per_s"]["collect"])
    assert abs(record["final_policy_floor_ratio"]["collect"] * replayed_floor
               - record["breakdown_s"]["sim_collect"]) < 1e-6
    # The run's own physics, as its sims timed it: there, and less than the sims' seconds.
    for kind in ("collect", "evaluate"):
        assert record["in_run_floor_s"][kind] > 0 and record["in_run_floor_ratio"][kind] > 0.5
    assert record["in_run_floor_ratio"]["end_to_end"] > record["in_run_floor_ratio"]["collect"]
    assert record["raw_drift"] == drift and ("warning: raw stepping moved" in result.stdout) == (drift > 0.10)
