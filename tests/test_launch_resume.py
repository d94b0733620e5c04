"""A launched run is a run like any other: the ROS 2 launch file prepares its directory as `goid launch`
does (run.json, params.yaml, the next bag), launching again continues it, and a group SIGINT at any phase
ends every node with status 0, leaving a run that resumes.

CI has no ROS 2 `launch`, so the launch file's preparation is tested through what it runs (its
`prepare_run` with the installed `goid prepare-launch`, and `runs.launch.prepare_launch_run` behind it);
the SIGINTs go through the project's own launcher, `goid launch`.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from e2e_helpers import TINY_BUDGET, ProcessOutput, load_script, manifest_iteration, start_goid, wait_for

from goid_curriculum.cli.main import build_parser
from goid_curriculum.cli.train_commands import launch_options
from goid_curriculum.runs.launch import prepare_launch_files, prepare_launch_run
from goid_curriculum.runs.train import TrainError, unlock_run_dir

# bench/sigint_phases.py: its phases, how a phase is found in the learner's log, and its exit-status line.
SIGINT_BENCH = load_script("bench/sigint_phases.py", "sigint_phases")
STATUS_LINE = SIGINT_BENCH.STATUS_LINE
read = SIGINT_BENCH.read
LAUNCH_FILE = load_script("launch/goid_launch.py", "goid_launch_file")
GOID = str(Path(sys.executable).parent / "goid")  # the console script, as colcon installs it beside the nodes


def launch_file_run(out: Path, **arguments: str):
    run = prepare_launch_run(out, arguments.pop("resume", "auto"), check_graph=False, **arguments)
    unlock_run_dir(run[0])  # one process plays both launchers here
    return run


def relative(document, run_dir: Path):
    """The params document with the run directory's path taken out (two directories compare equal)."""
    return json.loads(json.dumps(document).replace(str(run_dir), "RUN"))


def test_the_launch_files_run_directory_is_goid_launchs_for_the_same_arguments(tmp_path):
    run_dir, params_file, bag, resumed = launch_file_run(tmp_path / "a", env="point_mass_cross", method="goalgan",
                                                         seed="3", iterations="7")
    assert (resumed, bag) == (False, run_dir / "bag")
    args = build_parser().parse_args(["launch", "--env", "point_mass_cross", "--method", "goalgan", "--seed", "3",
                                      "--iterations", "7", "--out", str(tmp_path / "b")])
    options, given, out = launch_options(args)
    other, _options, other_bag, other_params = prepare_launch_files(options, out, None, given)
    unlock_run_dir(other)
    assert json.loads((run_dir / "run.json").read_text()) == json.loads((other / "run.json").read_text())
    assert relative(yaml.safe_load(params_file.read_text()), run_dir) == relative(
        yaml.safe_load(other_params.read_text()), other)
    assert yaml.safe_load(params_file.read_text())["/recorder"]["ros__parameters"]["output"] == str(bag)


def test_launching_again_continues_a_run_and_a_run_that_cannot_continue_is_refused_in_one_line(tmp_path):
    run_dir = tmp_path / "run"
    launch_file_run(run_dir, env="point_mass_cross")
    # Started, never checkpointed (stopped before iteration 1): continuing is refused, naming why.
    with pytest.raises(TrainError, match="no checkpoint/ yet"):
        launch_file_run(run_dir)
    with pytest.raises(TrainError, match="already holds a run; resume:=auto"):
        launch_file_run(run_dir, resume="false")
    with pytest.raises(TrainError, match="does not exist"):
        launch_file_run(tmp_path / "absent", resume="true")
    with pytest.raises(TrainError, match="resume:=maybe is not one of auto, true, false"):
        launch_file_run(tmp_path / "x", resume="maybe")
    with pytest.raises(TrainError, match="seed:=two is not an integer"):
        launch_file_run(tmp_path / "y", seed="two")


def test_the_launch_file_prepares_through_the_installed_goid_and_holds_the_directory_while_it_lives(
        ros_env, tmp_path):
    """No import of the project in ROS 2's Python: `goid prepare-launch --hold` prepares, locks, and lets go at EOF."""
    arguments = {name: "" for name in LAUNCH_FILE.LAUNCH_ARGUMENTS}
    prepared = LAUNCH_FILE.prepare_run(GOID, {**arguments, "out": str(tmp_path / "run"), "resume": "auto",
                                              "env": "point_mass_cross", "seed": "3"})
    holder = LAUNCH_FILE.HELD.pop()
    try:
        run_dir = Path(prepared["run_dir"])
        assert (prepared["resumed"], prepared["bag"]) == (False, str(run_dir / "bag"))
        same = launch_file_run(tmp_path / "same", env="point_mass_cross", seed="3")
        assert json.loads((run_dir / "run.json").read_text()) == json.loads((same[0] / "run.json").read_text())
        assert relative(yaml.safe_load(Path(prepared["params_file"]).read_text()), run_dir) == relative(
            yaml.safe_load(same[1].read_text()), same[0])
        with pytest.raises(TrainError, match="is in use by process .* prepare-launch"):
            launch_file_run(run_dir)
    finally:
        holder.stdin.close()  # what the launch process's exit does
        assert holder.wait(timeout=10) == 0
    with pytest.raises(TrainError, match="no checkpoint/ yet"):  # free again: now only its state refuses it
        launch_file_run(run_dir)
    with pytest.raises(RuntimeError) as refused:
        LAUNCH_FILE.prepare_run(GOID, {**arguments, "out": str(tmp_path / "absent"), "resume": "true"})
    assert str(refused.value) == (f"goid_curriculum: resume:=true, but out:={tmp_path / 'absent'} does not exist; "
                                  "give the directory of the run")
    with pytest.raises(RuntimeError, match=r"goid_curriculum: cannot run .*/absent/goid \(No such file or directory\); "
                                           "build the package with colcon"):
        LAUNCH_FILE.prepare_run(str(tmp_path / "absent" / "goid"), {**arguments, "out": str(tmp_path / "z")})
    assert not LAUNCH_FILE.HELD


def sigint_session(env, run_dir: Path, where: list[str], ready, delay: float, what: str) -> tuple[dict, str]:
    """One `goid launch` session, SIGINT to its process group once `ready()` (+ `delay` s); its nodes' statuses."""
    launcher = start_goid(env, "launch", "--iterations", "100", *TINY_BUDGET, *where,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    output = ProcessOutput(launcher)
    try:
        wait_for(ready, 120, what, launcher)
        time.sleep(delay)
        os.killpg(launcher.pid, signal.SIGINT)
        launcher.wait(timeout=60)
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
    text = output.text()
    found = STATUS_LINE.search(text)
    assert found, (what, text[-3000:])
    statuses = dict(item.rsplit(" ", 1) for item in found["statuses"].split(", "))
    assert set(statuses) == {"recorder", "curriculum", "sim", "learner"}, (what, statuses)
    assert all(code == "0" for code in statuses.values()), (what, statuses, text[-3000:])
    assert "Traceback" not in text, (what, text[-3000:])
    return statuses, text


@pytest.mark.e2e
def test_a_sigint_at_every_phase_ends_every_node_with_0_and_the_run_goes_on(ros_env, tmp_path):
    """Ctrl-C (SIGINT to the launcher's whole process group) during the bootstrap, a collect, the value fit
    inside the next collect, a checkpoint write and a coverage evaluation, each in a session of its own:
    every node exits 0, and each next session resumes from the checkpoint the last one left."""
    # The bootstrap: nothing to continue afterwards, and continuing is refused in one line.
    early = tmp_path / "early"
    sigint_session(ros_env, early, ["--out", str(early)],
                   lambda: "bootstrap:" in read(early / "logs" / "learner.log"), 0.0, "the bootstrap")
    refused = start_goid(ros_env, "launch", "--resume", str(early), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    refusal = refused.communicate(timeout=60)[0]
    assert refused.returncode == 2 and refusal.strip().splitlines()[-1].endswith(
        "no checkpoint/ yet (the run ended before iteration 1)"), refusal

    run_dir = tmp_path / "run"
    log = run_dir / "logs" / "learner.log"

    reached = 0
    for session, (phase, (marker, delay)) in enumerate(SIGINT_BENCH.PHASES.items()):  # the bench's phases
        where = ["--out", str(run_dir)] if session == 0 else ["--resume", str(run_dir)]
        ready = SIGINT_BENCH.after_checkpoint(log, run_dir, len(read(log).splitlines()), marker)
        sigint_session(ros_env, run_dir, where, ready, delay, phase)
        assert (run_dir / ("bag" if session == 0 else f"bag_{session}") / "metadata.yaml").is_file(), phase
        assert not list((run_dir / "checkpoint").glob("*.tmp")), phase
        now = manifest_iteration(run_dir)
        assert now > reached, (phase, now, reached)  # each session checkpointed, and nothing was lost
        reached = now



@pytest.mark.e2e
def test_four_bare_node_processes_make_a_working_graph(ros_env, tmp_path):
    """As four `ros2 run`s: each node under its default name and namespace (no remaps), only the budget
    given as parameters; the learner finds the sim and the curriculum, the recorder records them, and
    every node exits 0 (the learner when done, the others on SIGINT)."""
    import sys

    from goid_curriculum.bag.reader import open_bag

    def node(module: str, *parameters: str) -> subprocess.Popen:
        argv = [sys.executable, "-m", module, "--ros-args", *[item for p in parameters for item in ("-p", p)]]
        return subprocess.Popen(argv, env=ros_env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)

    recorder = node("goid_curriculum.bag.recorder_node", f"output:={tmp_path / 'bag'}")
    time.sleep(1.0)
    others = [node("goid_curriculum.curriculum_node", "coverage_every:=1", "coverage_rollouts:=1"),
              node("sim_node.node", "num_envs:=200", "evaluate_envs:=200")]
    learner = node("learner_node.node", "iterations:=1", "updates_per_iteration:=1", "samples_per_update:=1000",
                   "num_goid:=20", "num_easy:=10")
    try:
        output = learner.communicate(timeout=180)[0]
        assert learner.returncode == 0, output[-3000:]
        assert "finished: 1 iterations complete" in output, output[-2000:]
    finally:
        for process in [*others, recorder]:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        statuses = []
        for process in [*others, recorder]:
            try:
                process.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.communicate()
            statuses.append(process.returncode)
    assert statuses == [0, 0, 0]
    with open_bag(tmp_path / "bag") as bag:
        assert {"/curriculum/stats", "/learner/stats", "/sim/scene", "/curriculum/labels"} <= set(bag.topics)


def test_every_node_declares_use_sim_time_as_rclpy_does(ros_env):
    from goid_curriculum import ros

    ros.init([])
    node = ros.Node("plain")
    try:
        assert node.get_parameter("use_sim_time").value is False
    finally:
        node.destroy_node()
    with pytest.raises(ros.ParameterError, match="wall time"):
        ros.Node("simulated", parameter_overrides={"use_sim_time": True})
