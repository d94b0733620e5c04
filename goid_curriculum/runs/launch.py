"""`goid launch`: every node of the graph as its own OS process, as `ros2 launch` would start them.

The processes get one ROS params file (`params.yaml` in the run directory, the `/node:
ros__parameters:` format) and the same DDS environment; the learner drives the run, and when it
exits the others get SIGINT and finish (the recorder closes the bag).

Shutdown goes in stages (SHUTDOWN_STAGES): the learner first (it checkpoints its last complete
iteration, which needs the curriculum), then the curriculum and the sims, the recorder last. A
terminal's Ctrl-C also reaches every process of the group at once; the nodes take that into account
themselves (the curriculum keeps answering the learner's last checkpoint request, a sim aborts its
collect, a repeated SIGINT within a few seconds is the same request) and each stops within 2 s.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import yaml

from goid_curriculum.runs.run_dir import RUN_FILE, run_bags
from goid_curriculum.runs.train import (
    TrainError,
    TrainOptions,
    check_no_other_run,
    params_document,
    prepare_run_dir,
    sim_namespaces,
    stored_options,
)

SHUTDOWN_TIMEOUT_S = 20.0  # after this, whatever still runs is killed
STAGE_TIMEOUT_S = 5.0  # the next stage gets its SIGINT at the latest this long after the previous one
# Who gets SIGINT when: labels of node_commands (sims are "sim" or "sim_<i>").
SHUTDOWN_STAGES = (("learner",), ("curriculum", "sim"), ("recorder",))


def node_commands(options: TrainOptions, params_file: Path) -> list[tuple[str, list[str]]]:
    """(label, argv) of every process, recorder first so it sees the graph from the start."""
    python = sys.executable
    ros_args = ["--ros-args", "--params-file", str(params_file)]
    commands = [
        ("recorder", [python, "-m", "goid_curriculum.bag.recorder_node", *ros_args, "-r", "__node:=recorder"]),
        ("curriculum", [python, "-m", "goid_curriculum.curriculum_node", *ros_args]),
    ]
    for namespace in sim_namespaces(options.sim_nodes):
        commands.append((namespace.strip("/"), [python, "-m", "sim_node.node", *ros_args,
                                                "-r", f"__ns:={namespace}"]))
    commands.append(("learner", [python, "-m", "learner_node.node", *ros_args]))
    return commands


def tee(stream, path: Path) -> None:
    """Copy a child's output to our stderr and to its log file, line by line."""
    with open(path, "ab") as log:
        for line in stream:
            sys.stderr.buffer.write(line)
            sys.stderr.buffer.flush()
            log.write(line)
            log.flush()


def shutdown_stage(label: str) -> int:
    """The index in SHUTDOWN_STAGES of a process label (a sim's label is its namespace, e.g. sim_1)."""
    base = "sim" if label == "sim" or label.startswith("sim_") else label
    for index, stage in enumerate(SHUTDOWN_STAGES):
        if base in stage:
            return index
    return len(SHUTDOWN_STAGES)  # anything else goes last


def shutdown_order(labels: list[str]) -> list[list[str]]:
    """The labels grouped into the stages they get SIGINT in, first stage first (empty stages left out)."""
    stages: dict[int, list[str]] = {}
    for label in labels:
        stages.setdefault(shutdown_stage(label), []).append(label)
    return [stages[index] for index in sorted(stages)]


def stop_processes(processes: list[tuple[str, subprocess.Popen]]) -> dict[str, int]:
    """SIGINT the live processes stage by stage (SHUTDOWN_STAGES), SIGKILL what runs after SHUTDOWN_TIMEOUT_S.

    A stage gets its SIGINT once every process of the stage before has exited, or STAGE_TIMEOUT_S
    after that stage's SIGINT. Returns each process's exit status (negative: the signal that ended it).
    """
    try:  # a second Ctrl-C must not leave the children half stopped: the deadline below ends it all
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread
        previous = None
    try:
        by_label = dict(processes)
        deadline = time.monotonic() + SHUTDOWN_TIMEOUT_S
        for stage in shutdown_order([label for label, _ in processes]):
            for label in stage:
                if by_label[label].poll() is None:
                    by_label[label].send_signal(signal.SIGINT)
            stage_deadline = min(deadline, time.monotonic() + STAGE_TIMEOUT_S)
            while time.monotonic() < stage_deadline and any(by_label[label].poll() is None for label in stage):
                time.sleep(0.02)
        for label, process in processes:
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.send_signal(signal.SIGUSR1)  # its threads' stacks into its log, to see what it waits for
                time.sleep(0.5)
                print(f"goid launch: {label} did not stop in {SHUTDOWN_TIMEOUT_S:.0f} s; killing it (its threads' "
                      "stacks are at the end of its log)", file=sys.stderr)
                process.kill()
                process.wait()
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return {label: process.returncode for label, process in processes}


def status_line(statuses: dict[str, int]) -> str:
    """`exit status: recorder 0, curriculum 0, sim 0, learner 0` (a signal shown by name)."""
    def shown(code: int) -> str:
        if code is not None and code < 0 and -code in signal.Signals._value2member_map_:
            return signal.Signals(-code).name
        return str(code)

    return "exit status: " + ", ".join(f"{label} {shown(code)}" for label, code in statuses.items())


def prepare_launch_files(options: TrainOptions, out: Path | None, resume: Path | None,
                         given: dict[str, Any]) -> tuple[Path, TrainOptions, Path, Path]:
    """The run directory of a launched graph: run.json, params.yaml, the next bag; (run_dir, options, bag, params).

    `goid launch` and the ROS 2 launch file both prepare it here, so either's run resumes with the other.
    """
    run_dir, options, bag_path = prepare_run_dir(out, resume, options, given)
    params_file = run_dir / "params.yaml"
    params_file.write_text(yaml.safe_dump(params_document(options, run_dir, resume is not None, bag_path),
                                          sort_keys=False))
    return run_dir, options, bag_path, params_file


def launch(options: TrainOptions, out: Path | None, resume: Path | None, given: dict[str, Any]) -> int:
    """Start the graph's processes, wait for the learner, stop the rest; returns the learner's status."""
    check_no_other_run(keep_context=False)  # before the run directory is touched
    run_dir, options, bag_path, params_file = prepare_launch_files(options, out, resume, given)
    logs = run_dir / "logs"
    logs.mkdir(exist_ok=True)
    processes: list[tuple[str, subprocess.Popen]] = []
    print(f"run {run_dir}: {len(node_commands(options, params_file))} processes, logs in {logs}", file=sys.stderr)
    status = 1
    try:
        for label, argv in node_commands(options, params_file):
            # The learner's progress goes to the terminal and its log; the others log to files only.
            if label == "learner":
                process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
                threading.Thread(target=tee, args=(process.stdout, logs / f"{label}.log"), daemon=True).start()
            else:
                with open(logs / f"{label}.log", "ab") as log:  # the child keeps its own copy
                    process = subprocess.Popen(argv, stdout=log, stderr=log)
            processes.append((label, process))
            if label == "recorder":
                time.sleep(1.0)  # let the recorder subscribe before the first latched topics appear
        learner = processes[-1][1]
        while learner.poll() is None:
            for label, process in processes[:-1]:
                if process.poll() is not None and label in ("curriculum", "recorder"):
                    print(f"goid launch: {label} exited with {process.returncode}; see {logs / label}.log",
                          file=sys.stderr)
                    learner.send_signal(signal.SIGINT)
                    break
            time.sleep(0.5)
        status = learner.returncode
        if status < 0:  # ended by a signal nobody here sent: say which, and where its log is
            name = signal.Signals(-status).name if -status in signal.Signals._value2member_map_ else str(-status)
            print(f"goid launch: the learner was ended by {name}; see {logs / 'learner'}.log", file=sys.stderr)
            status = 128 - status
        elif status not in (0, 130):
            print(f"goid launch: the learner exited with {status}; see {logs / 'learner'}.log", file=sys.stderr)
    except KeyboardInterrupt:
        status = 130
    finally:
        running = {label for label, process in processes if process.poll() is None}
        statuses = stop_processes(processes)
        print(status_line(statuses), file=sys.stderr)
    # A node that ended during the run (a crash, a kill) was reported and worked around; one that did not
    # stop cleanly when asked to makes the launch fail.
    failed = [label for label, code in statuses.items() if code != 0 and label in running and label != "learner"]
    if failed and status in (0, 130):
        print(f"goid launch: {', '.join(failed)} did not stop cleanly; see {logs}", file=sys.stderr)
        status = 1
    try:
        from goid_curriculum.runs.run_data import write_figures

        for figure in write_figures([run_dir], run_dir / "figures"):
            print(f"figure {figure}")
    except ValueError as error:
        print(f"goid launch: no figures: {error}", file=sys.stderr)
    print(f"bag {bag_path}, checkpoint {run_dir / 'checkpoint'}")
    return status


RESUME_CHOICES = ("auto", "true", "false")
# The ROS 2 launch file's arguments that define a run (an empty value: the run's own, or this default).
LAUNCH_DEFAULTS = {"env": "point_mass_multipath", "method": "perturbation", "labeling": "training", "seed": 0,
                   "iterations": 500}


def holds_a_run(run_dir: Path) -> bool:
    """Whether a directory already holds (part of) a run: its run.json, a checkpoint or a bag."""
    return run_dir.is_dir() and ((run_dir / RUN_FILE).is_file() or (run_dir / "checkpoint").exists()
                                 or bool(run_bags(run_dir)))


def prepare_launch_run(out: str | Path, resume: str = "auto", check_graph: bool = True,
                       **given: str) -> tuple[Path, Path, Path, bool]:
    """The run directory `ros2 launch goid_curriculum goid_launch.py` starts: (run_dir, params file, bag, resumed).

    The same preparation as `goid launch`: run.json, params.yaml (the graph's params document) and the
    next bag (bag, bag_1, ...). `resume` auto continues a directory that holds a run and starts a new one
    otherwise; true insists on continuing, false on a new run. `given` are the launch arguments env,
    method, labeling, seed, iterations as text ("" for not given): a new run takes the defaults for the
    missing ones, a resumed run its own, and a given value that differs from the run's is refused. Every
    problem is one TrainError line, raised before any node starts.
    """
    if resume not in RESUME_CHOICES:
        raise TrainError(f"resume:={resume} is not one of {', '.join(RESUME_CHOICES)}")
    run_dir = Path(out)
    existing = holds_a_run(run_dir)
    if resume == "false" and existing:
        raise TrainError(f"out:={run_dir} already holds a run; resume:=auto (or true) continues it, or choose "
                         "another out")
    resuming = resume == "true" or (resume == "auto" and existing)
    values: dict[str, object] = {}
    for name, default in LAUNCH_DEFAULTS.items():
        text = str(given.get(name, "") or "").strip()
        if not text:
            continue
        try:
            values[name] = type(default)(text)
        except ValueError:
            raise TrainError(f"{name}:={text} is not {'an integer' if isinstance(default, int) else 'valid'}"
                             ) from None
    if check_graph:
        check_no_other_run(keep_context=False)  # before the run directory is touched
    if resuming:
        if not run_dir.is_dir():
            raise TrainError(f"resume:=true, but out:={run_dir} does not exist; give the directory of the run")
        stored = stored_options(run_dir)
        for name, value in values.items():
            if name != "iterations" and name in stored and stored[name] != value:
                raise TrainError(f"out:={run_dir} holds a {name} {stored[name]!r} run; {name}:={value} differs "
                                 f"(leave {name} out to continue it, or choose another out)")
        overrides = {"iterations": values["iterations"]} if "iterations" in values else {}
        run_dir, _options, bag_path, params_file = prepare_launch_files(TrainOptions(**stored), None, run_dir,
                                                                        overrides)
    else:
        options = TrainOptions(**{**LAUNCH_DEFAULTS, **values}).check()
        run_dir, _options, bag_path, params_file = prepare_launch_files(options, run_dir, None, dict(values))
    return run_dir, params_file, bag_path, resuming
