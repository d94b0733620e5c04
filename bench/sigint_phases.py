"""Ctrl-C at every phase of a launched run, many times: does every node exit 0, does the run go on.

One run directory, `goid launch` sessions one after another (the first with --out, the rest with
--resume), each ended by a SIGINT to the launcher's whole process group (a terminal's Ctrl-C) at one
phase: a collect, the value fit inside the next collect, a checkpoint write, a coverage evaluation
(found from the learner's log and the checkpoint directory, tiny budget, loopback DDS, domain 215);
plus, in runs of their own, the bootstrap. Prints each session's node exit statuses, and per phase how
many of the sessions ended with every node at 0 and the checkpoint moving forward, and in how many a
node's teardown outlived its limit (the node then ends with its status all the same and logs its stacks).

    .venv/bin/python bench/sigint_phases.py [--rounds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from goid_curriculum.ros.config import loopback_env

ROOT = Path(__file__).resolve().parents[1]
DOMAIN = 215
TINY = ["--samples-per-update", "1000", "--num-envs", "200", "--num-goid", "20", "--num-easy", "10",
        "--coverage-every", "1", "--coverage-rollouts", "1", "--iterations", "100000"]
STATUS_LINE = re.compile(r"^exit status: (?P<statuses>.+)$", re.M)
# phase -> (log marker after this session's first checkpoint line, delay); None: a checkpoint's .tmp exists
PHASES = {"collect": (": 30 goals", 0.05), "value fit": (": 30 goals", 0.3), "checkpoint write": (None, 0.0),
          "coverage": ("checkpoint: iteration", 0.3)}


def read(path: Path) -> str:
    try:
        return path.read_text()
    except OSError:
        return ""


def teardown_warnings(logs: Path) -> int:
    """How many times the nodes' logs under `logs` say a teardown outlived its limit."""
    return sum(read(path).count("teardown did not finish") for path in logs.glob("*.log"))


def manifest_iteration(run_dir: Path) -> int:
    try:
        return int(json.loads((run_dir / "checkpoint" / "manifest.json").read_text())["iteration"])
    except (OSError, ValueError, KeyError):
        return 0


def session(env: dict, where: list[str], ready, delay: float, timeout: float = 120.0) -> dict[str, str]:
    """One `goid launch`, SIGINT to its group once ready() and `delay` s later; the nodes' exit statuses."""
    launcher = subprocess.Popen([sys.executable, "-m", "goid_curriculum.cli.main", "launch", *TINY, *where],
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
    deadline = time.monotonic() + timeout
    try:
        while not ready() and launcher.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(delay)
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGINT)
        output = launcher.communicate(timeout=60)[0]
    except subprocess.TimeoutExpired:
        os.killpg(launcher.pid, signal.SIGKILL)
        output = launcher.communicate()[0]
    found = STATUS_LINE.search(output)
    if not found:
        return {"launcher": f"no status line (exit {launcher.returncode})"}
    return dict(item.rsplit(" ", 1) for item in found["statuses"].split(", "))


def after_checkpoint(log: Path, run_dir: Path, start: int, marker: str | None):
    def ready() -> bool:
        lines = read(log).splitlines()[start:]
        first = next((i for i, line in enumerate(lines) if "checkpoint: iteration" in line), None)
        if first is None:
            return False
        if marker is None:
            return any(entry.name.endswith(".tmp") for entry in os.scandir(run_dir / "checkpoint"))
        return marker == "checkpoint: iteration" or any(marker in line for line in lines[first + 1:])
    return ready


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=10, help="sessions per phase (default 10)")
    parser.add_argument("--phases", nargs="+", choices=["bootstrap", *PHASES], default=["bootstrap", *PHASES])
    parser.add_argument("--results", type=Path, default=ROOT / "results" / "sigint_phases.md")
    parser.add_argument("--keep", type=Path, default=ROOT / "bags" / "sigint_failures",
                        help="where the logs of a session that did not end cleanly are kept")
    args = parser.parse_args()
    env = {**os.environ, **loopback_env(DOMAIN)}
    work = Path(tempfile.mkdtemp(prefix="sigint_phases_"))
    clean: dict[str, int] = {phase: 0 for phase in args.phases}
    slow_teardowns: dict[str, int] = {phase: 0 for phase in args.phases}
    try:
        for number in range(args.rounds if "bootstrap" in args.phases else 0):
            early = work / f"early_{number}"
            statuses = session(env, ["--out", str(early)],
                               lambda e=early: "bootstrap:" in read(e / "logs" / "learner.log"), 0.0)
            ok = all(code == "0" for code in statuses.values())
            clean["bootstrap"] += ok
            slow_teardowns["bootstrap"] += teardown_warnings(early / "logs") > 0
            print(f"bootstrap #{number + 1}: {statuses}", flush=True)
        run_dir, reached = work / "run", 0
        log = run_dir / "logs" / "learner.log"
        first = True
        for number in range(args.rounds):
            for phase, (marker, delay) in PHASES.items():
                if phase not in args.phases:
                    continue
                where = ["--out", str(run_dir)] if first else ["--resume", str(run_dir)]
                first = False
                warnings_before = teardown_warnings(run_dir / "logs")
                statuses = session(env, where, after_checkpoint(log, run_dir, len(read(log).splitlines()), marker),
                                   delay)
                now = manifest_iteration(run_dir)
                ok = all(code == "0" for code in statuses.values()) and now > reached
                slow = teardown_warnings(run_dir / "logs") > warnings_before
                slow_teardowns[phase] += slow
                if not ok or slow:  # keep what the nodes logged (a node that had to be killed dumped its stacks there)
                    kept = args.keep / f"{phase.replace(' ', '_')}_{number + 1}"
                    shutil.copytree(run_dir / "logs", kept, dirs_exist_ok=True)
                    print(f"  logs of that session kept in {kept}", flush=True)
                reached = max(reached, now)
                clean[phase] += ok
                print(f"{phase} #{number + 1}: {statuses}, checkpoint at iteration {now}", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    rows = ["# Ctrl-C at every phase of a launched run", "",
            f"`bench/sigint_phases.py --rounds {args.rounds}`: `goid launch` sessions (tiny budget, loopback DDS) "
            "ended by a SIGINT to the whole process group at one phase each; the bootstrap in runs of its own, "
            "the other phases one after another on one run, each session resuming the last. Load average "
            f"{os.getloadavg()[0]:.1f} at the end (other processes on the machine).", "",
            "| phase | sessions with every node at 0 and the checkpoint moving on | a teardown past its limit |",
            "|---|---|---|"]
    rows += [f"| {phase} | {count} / {args.rounds} | {slow_teardowns[phase]} |" for phase, count in clean.items()]
    print("\n".join(rows))
    args.results.write_text("\n".join(rows) + "\n")
    return 0 if all(count == args.rounds for count in clean.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
