"""`goid train` end to end, as a user runs it: bag, checkpoint, figures, resume, bad options, SIGKILL.

Each run is a `goid` subprocess on loopback DDS in its own domain (point mass, tiny budget).
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from e2e_helpers import (
    GRAPH_TOPICS,
    TINY_BUDGET,
    assert_real_png,
    diagnostic_values,
    learner_stats,
    load_script,
    manifest_iteration,
    mcap_decoded,
    mcap_files,
    mcap_topics,
    policy_versions,
    run_goid,
    start_goid,
    topic_counts,
    wait_for,
)

from goid_curriculum.bag.reader import open_bag
from goid_curriculum.cli.main import main as goid_main
from goid_curriculum.cli.train_commands import ProgressBar
from goid_curriculum.common.pointcloud import cloud_to_goals
from goid_curriculum.common.tasks import make_task
from goid_curriculum.runs.train import TrainError, TrainOptions, node_parameters, prepare_run_dir, resumed_env

UPDATES = 2  # K: TRPO updates per outer iteration in these runs
INIT_LOG_STD = -1.0  # the trained run's `--param learner.init_log_std` (the default policy starts at std 1)
# Free cells of maze_id 11 (docs/design.md §5) times 16 goals per 2 m cell at 0.5 m spacing: the anchor's 272.
COVERAGE_GRID_GOALS = 17 * 16


def train_args(*extra: str) -> list[str]:
    return ["train", *TINY_BUDGET, "--updates-per-iteration", str(UPDATES), *extra]


@pytest.fixture(scope="module")
def trained_run(ros_module_env, tmp_path_factory):
    """One `goid train --iterations 2` run shared by the tests that only read it."""
    run_dir = tmp_path_factory.mktemp("train") / "run"
    start = time.monotonic()
    result = run_goid(ros_module_env, *train_args("--iterations", "2", "--out", str(run_dir),
                                                  "--param", f"learner.init_log_std={INIT_LOG_STD}"))
    return run_dir, result, time.monotonic() - start


def test_two_iterations_leave_every_topic_a_checkpoint_and_figures(trained_run):
    run_dir, result, _seconds = trained_run
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Traceback" not in result.stderr
    assert f"done after iteration 2: bag {run_dir / 'bag'}" in result.stdout
    assert manifest_iteration(run_dir) == 2
    assert (run_dir / "checkpoint" / "iteration_000002").is_dir()

    # Our reader: every docs/design.md §3 topic with its type, the bag closed properly.
    bag_dir = run_dir / "bag"
    with open_bag(bag_dir) as bag:
        assert not bag.recovered
        assert {name: info.type for name, info in bag.topics.items()} == GRAPH_TOPICS
    counts = topic_counts(bag_dir)
    assert set(counts) == set(GRAPH_TOPICS) and all(counts[t] > 0 for t in GRAPH_TOPICS)

    # The independent mcap reader: same topics, types and counts.
    assert mcap_topics(bag_dir) == {topic: (GRAPH_TOPICS[topic], counts[topic]) for topic in GRAPH_TOPICS}
    decoded = mcap_decoded(bag_dir, ["/sim/agent_pose", "/curriculum/labels", "/learner/stats", "/rosout"])
    poses = [m for t, m in decoded if t == "/sim/agent_pose"]
    assert poses and all(p.header.frame_id == "map" for p in poses)
    labels = [m for t, m in decoded if t == "/curriculum/labels"]
    assert labels and [f.name for f in labels[-1].fields][:2] == ["x", "y"]
    assert {"success", "label"} <= {f.name for f in labels[-1].fields}
    stats = [{kv.key: kv.value for kv in m.status[0].values} for t, m in decoded if t == "/learner/stats"]
    assert [(s["iteration"], s["updates"]) for s in stats] == [("1", "1"), ("1", "2"), ("2", "3"), ("2", "4")]
    assert {m.name for t, m in decoded if t == "/rosout"} >= {"learner", "curriculum", "sim.sim_node", "recorder"}

    # Our reader agrees on the stats; the policy went out at every update (version = update count).
    assert [(s["iteration"], s["update"]) for s in learner_stats(bag_dir)] == [
        ("1", "1"), ("1", "2"), ("2", "1"), ("2", "2")]
    assert policy_versions(bag_dir) == [0, 1, 2, 3, 4]
    # Labels of what the curriculum labelled: codes 0/1/2 only, goals inside the maze's [-4.5, 4.5]².
    with open_bag(bag_dir) as bag:
        for item in bag.messages(["/curriculum/labels"]):
            goals, attributes = cloud_to_goals(item.message)
            assert set(attributes["label"].tolist()) <= {0.0, 1.0, 2.0}
            assert (abs(goals) <= 4.5).all()

    # The last coverage measurement (iteration 2's, after its progress line) is printed as the bag has it.
    with open_bag(bag_dir) as bag:
        last_map = list(bag.messages(["/curriculum/coverage_map"]))[-1].message
    _, attributes = cloud_to_goals(last_map)
    assert int(attributes["iteration"][0]) == 2
    assert f"coverage {attributes['success'].mean():.3f} at iteration 2 (its last measurement)" in result.stdout

    # Into a pipe the progress is one line after the bootstrap and one per iteration, no carriage returns.
    assert "\r" not in result.stderr
    progress = [line for line in result.stderr.splitlines() if line.startswith(("bootstrap done", "iteration: "))]
    assert [line.split(",")[0] for line in progress] == ["bootstrap done", "iteration: 1/2", "iteration: 2/2"]
    assert progress[0].startswith("bootstrap done, iteration: 0/2, elapsed ")
    for line in progress[1:]:
        assert re.fullmatch(r"iteration: \d/2, elapsed [\d:]+, ETA [\d:?]+, coverage (\d\.\d\d|nan) "
                            r"success \d\.\d\d [\d,]+ samples/s", line), line

    # /sim/stats: the sim's collects are the learner's samples, bootstrap included; coverage ran evaluations.
    sim_stats = [{kv.key: kv.value for kv in m.status[0].values}
                 for t, m in mcap_decoded(bag_dir, ["/sim/stats"]) if t == "/sim/stats"]
    collects = [int(s["env_steps"]) for s in sim_stats if s["request"] == "collect"]
    assert sum(collects) == int(float(learner_stats(bag_dir)[-1]["total_samples"])) + collects[0]
    assert int(sim_stats[-1]["total/collect/env_steps"]) == sum(collects)
    assert sum(int(s["env_steps"]) for s in sim_stats if s["request"] == "evaluate") > COVERAGE_GRID_GOALS

    # `--param learner.init_log_std` reached the learner: its policy started at std e^-1, not 1.
    first_std = float(learner_stats(bag_dir)[0]["train/std"])
    assert abs(first_std - math.exp(INIT_LOG_STD)) < 0.05, first_std

    # Figures: printed, real images.
    figures = [run_dir / "figures" / name for name in ("goals_run.png", "coverage_point_mass_multipath.png")]
    for figure in figures:
        assert f"figure {figure}" in result.stdout
        assert_real_png(figure)


def test_resume_continues_at_iteration_3(trained_run, ros_env, tmp_path):
    source, first, _seconds = trained_run
    assert first.returncode == 0
    run_dir = tmp_path / "run"
    shutil.copytree(source, run_dir)
    # The budget and the machine's threads may change on resume.
    result = run_goid(ros_env, "train", "--resume", str(run_dir), "--iterations", "3", "--threads", "1")
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"done after iteration 3: bag {run_dir / 'bag_1'}" in result.stdout
    assert [line.split(",")[0] for line in result.stderr.splitlines()
            if line.startswith(("bootstrap done", "iteration: "))] == ["iteration: 3/3"]
    # The restored curriculum (serving iteration 2, as checkpointed) states the coverage it had then, not NaN.
    def stats(bag_dir: Path) -> list[dict[str, str]]:
        with open_bag(bag_dir) as bag:
            return [diagnostic_values(item.message) for item in bag.messages(["/curriculum/stats"])]
    serving_2 = [s["coverage"] for s in stats(run_dir / "bag") if s["iteration"] == "2"]
    restored = stats(run_dir / "bag_1")[0]
    assert serving_2[0] != "nan" and (restored["iteration"], restored["coverage"]) == ("2", serving_2[0])
    assert manifest_iteration(run_dir) == 3
    # The first session's bag is untouched; the new one holds iteration 3 only.
    assert [s["iteration"] for s in learner_stats(run_dir / "bag")] == ["1", "1", "2", "2"]
    resumed = learner_stats(run_dir / "bag_1")
    assert [(s["iteration"], s["update"], s["updates"]) for s in resumed] == [("3", "1", "5"), ("3", "2", "6")]
    # The policy version continues from the checkpoint's 4 updates (republished first) to 6.
    assert policy_versions(run_dir / "bag_1") == [4, 5, 6]
    assert '"iterations": 3' in (run_dir / "run.json").read_text()
    assert '"threads": 1' in (run_dir / "run.json").read_text()
    # The run's --param stays with it, and a resume starts the nodes with it again.
    assert json.loads((run_dir / "run.json").read_text())["params"] == [f"learner.init_log_std={INIT_LOG_STD}"]
    _, options, _ = prepare_run_dir(None, run_dir, TrainOptions(), {})
    assert node_parameters(options, run_dir, resume=True)["learner"]["init_log_std"] == INIT_LOG_STD


class TerminalStream(io.StringIO):
    def isatty(self) -> bool:
        return True


def feed_progress(bar: ProgressBar, iterations: range) -> None:
    """The learner's calls for a bootstrap and two updates per iteration."""
    bar({"event": "bootstrap"})
    for iteration in iterations:
        for update in (1, 2):
            bar({"event": "update", "iteration": iteration, "update": update, "success_rate": 0.25 * update,
                 "samples_per_second": 12345.0})
        bar({"event": "iteration", "iteration": iteration, "coverage": iteration / 10})
    bar.close()


def test_progress_is_one_line_per_iteration_into_a_file_and_a_bar_on_a_terminal():
    log = io.StringIO()
    feed_progress(ProgressBar(3, 0, stream=log), range(1, 4))
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and len(lines) == 4
    assert lines[0].startswith("bootstrap done, iteration: 0/3, elapsed ")
    for iteration, line in enumerate(lines[1:], start=1):
        assert line.startswith(f"iteration: {iteration}/3, elapsed ")
        assert line.endswith(f"coverage {iteration / 10:.2f} success 0.50 12,345 samples/s")

    terminal = TerminalStream()
    feed_progress(ProgressBar(3, 0, stream=terminal), range(1, 4))
    screen = terminal.getvalue()
    assert screen.count("\r") >= 7  # redrawn in place after the bootstrap and every update
    assert "iteration 3 update 2" in screen and "3/3" in screen and "coverage 0.30 success 0.50" in screen


def test_a_stop_is_left_out_of_elapsed_and_eta_after_unpause():
    log, now = io.StringIO(), [0.0]
    bar = ProgressBar(4, 0, stream=log)
    bar.bar._time = lambda: now[0]  # tqdm's clock, so the test need not sleep
    bar.bar.start_t = bar.bar.last_print_t = 0.0
    for iteration in (1, 2):
        now[0] += 10.0  # 10 s per iteration
        bar({"event": "iteration", "iteration": iteration, "coverage": 0.1})
    now[0] += 3600.0  # stopped for an hour (Ctrl-Z), then SIGCONT
    bar.unpause()
    now[0] += 10.0
    bar({"event": "iteration", "iteration": 3, "coverage": 0.1})
    bar.close()
    last = log.getvalue().splitlines()[-1]
    assert last.startswith("iteration: 3/4, elapsed 00:30, ETA 00:"), last


def test_param_sets_any_other_node_parameter_checked_against_its_declaration(tmp_path):
    options = TrainOptions(params=("curriculum.max_size=60", "curriculum.noise_variance=1", "sim.shards=4",
                                   "learner.init_log_std=-0.5", "sim.continue_episodes=false",
                                   "curriculum.eviction=fifo", "curriculum.max_size=90")).check()
    params = node_parameters(options, tmp_path, resume=False)
    # YAML values typed as declared (an int for a float parameter); the last of a name given twice wins.
    assert params["curriculum"]["max_size"] == 90 and params["curriculum"]["eviction"] == "fifo"
    assert params["curriculum"]["noise_variance"] == 1.0 and isinstance(params["curriculum"]["noise_variance"], float)
    assert params["sim"]["shards"] == 4 and params["sim"]["continue_episodes"] is False
    assert params["learner"]["init_log_std"] == -0.5
    for param, named in [
        ("max_size=60", "is not NODE.NAME=VALUE"),
        ("planner.max_size=60", "node 'planner' is unknown; choose one of curriculum, learner, sim"),
        ("curriculum.max_sise=60", "curriculum has no parameter 'max_sise'"),
        ("curriculum.seed=3", "goid train sets curriculum.seed itself; use --seed"),
        ("sim.nthread=3", "use --threads"),
        ("curriculum.max_size=0", "curriculum.max_size must be > 0"),
        ("curriculum.max_size=2.5", "curriculum.max_size takes an integer, not '2.5'"),
        ("curriculum.max_size=true", "takes an integer"),
        ("sim.continue_episodes=3", "sim.continue_episodes takes true or false"),
        ("curriculum.eviction=lifo", "curriculum.eviction must be one of uniform, fifo"),
    ]:
        with pytest.raises(TrainError, match=re.escape(named)):
            TrainOptions(params=(param,)).check()


def test_threads_go_to_every_sim_and_the_policy_step(tmp_path):
    options = TrainOptions(sim_nodes=2, threads=3).check()
    params = node_parameters(options, tmp_path, resume=False)
    assert params["sim"]["nthread"] == 3 and params["learner"]["policy_threads"] == 3
    # 0 (the default) leaves both nodes at their own default: every core.
    params = node_parameters(TrainOptions().check(), tmp_path, resume=False)
    assert "nthread" not in params["sim"] and "policy_threads" not in params["learner"]


@pytest.mark.parametrize("args, named", [
    (["--env", "nope"], "--env 'nope'"),
    (["--iterations", "0"], "--iterations 0"),
    (["--method", "sgd"], "--method 'sgd'"),
    (["--threads", "-2"], "--threads -2"),
    (["--param", "curriculum.noise_variance=loud"], "curriculum.noise_variance takes a number, not 'loud'"),
])
def test_bad_option_is_one_line_naming_the_value(ros_env, tmp_path, args, named):
    out = tmp_path / "run"
    result = run_goid(ros_env, "train", *args, "--out", str(out), timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0, result.stderr
    assert result.stderr.startswith("goid train: error: ") and named in result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()


@pytest.mark.parametrize("as_module", [False, True], ids=["goid", "python -m"])
def test_out_that_holds_a_run_is_refused(ros_env, tmp_path, as_module):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "run.json").write_text("{}\n")
    if as_module:  # how bench/reproduce.py starts its runs
        argv = [sys.executable, "-m", "goid_curriculum.cli.main", "train", "--out", str(out)]
        result = subprocess.run(argv, env=ros_env, capture_output=True, text=True, timeout=60)
    else:
        result = run_goid(ros_env, "train", "--out", str(out), timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and f"--out {out}" in result.stderr
    assert "Traceback" not in result.stderr
    assert sorted(p.name for p in out.iterdir()) == ["run.json"]


def mcap_stream_message_count(file) -> int:
    """Messages the mcap stream reader yields before a cut-off file ends (independent of our reader)."""
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    count = 0
    with open(file, "rb") as stream:
        try:
            for record in StreamReader(stream).records:
                count += isinstance(record, Message)
        except Exception:  # noqa: BLE001 - the cut-off tail of a killed recorder's file
            pass
    return count


@pytest.mark.slow
def test_sigkill_mid_iteration_then_resume_completes(ros_env, tmp_path):
    run_dir = tmp_path / "run"
    process = start_goid(ros_env, *train_args("--iterations", "2", "--out", str(run_dir)),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_for(lambda: manifest_iteration(run_dir) == 1, 120, "the checkpoint of iteration 1", process)
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        process.stderr.close()
    assert process.returncode == -signal.SIGKILL
    assert manifest_iteration(run_dir) == 1  # killed during iteration 2

    # The bag of the killed session reads up to its last complete chunk, as mcap's stream reader does.
    with open_bag(run_dir / "bag") as bag:
        assert bag.recovered
        items = list(bag.messages())
        assert len(items) == bag.message_count > 0
        # What was flushed (a chunk at least every second): the start-up log lines surely, nothing of iteration 2.
        assert "/rosout" in {item.topic for item in items} and {item.topic for item in items} <= set(GRAPH_TOPICS)
        assert {diagnostic_values(item.message)["iteration"] for item in items if item.topic == "/learner/stats"} \
            <= {"1"}
    assert len(items) == sum(mcap_stream_message_count(f) for f in mcap_files(run_dir / "bag"))

    # Iteration 1's last value fit runs during iteration 2's first collect; if the kill came before it
    # published its stats, the resumed session runs it from the checkpoint and publishes them.
    published = (run_dir / "checkpoint" / "iteration_000001" / "value_fit_published").exists()
    result = run_goid(ros_env, "train", "--resume", str(run_dir))
    assert result.returncode == 0, result.stderr[-3000:]
    assert "done after iteration 2" in result.stdout
    assert manifest_iteration(run_dir) == 2
    expected = ([] if published else [("1", "2")]) + [("2", "3"), ("2", "4")]
    assert [(s["iteration"], s["updates"]) for s in learner_stats(run_dir / "bag_1")] == expected
    assert policy_versions(run_dir / "bag_1")[-1] == 2 * UPDATES


@pytest.mark.slow
def test_a_run_stopped_longer_than_its_timeouts_goes_on_after_sigcont(ros_env, tmp_path):
    """SIGSTOP (Ctrl-Z, a suspended laptop) past the learner's call timeouts, then SIGCONT: the run finishes."""
    run_dir = tmp_path / "run"
    timeouts = ["--param", "learner.service_timeout=10", "--param", "learner.collect_timeout=10"]
    process = start_goid(ros_env, *train_args("--iterations", "3", "--out", str(run_dir),
                                              *timeouts), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_for(lambda: manifest_iteration(run_dir) == 1, 120, "the checkpoint of iteration 1", process)
        os.killpg(process.pid, signal.SIGSTOP)
        time.sleep(16.0)  # longer than both timeouts: every wait in flight sees its deadline pass
        os.killpg(process.pid, signal.SIGCONT)
        stdout, stderr = process.communicate(timeout=180)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode == 0, stderr[-3000:]
    assert "done after iteration 3" in stdout
    # The stop did not count against any call's timeout: no call timed out and was retried.
    assert "did not reply" not in stdout + stderr and "no reply within" not in stdout + stderr, stdout[-3000:]
    assert [s["iteration"] for s in learner_stats(run_dir / "bag")][-1] == "3"


def test_plot_and_eval_on_a_run(trained_run, tmp_path, capsys):
    # In this process through the CLI's own entry point (same parser and commands as the console script).
    run_dir, first, _seconds = trained_run
    assert first.returncode == 0
    figures = tmp_path / "figures"
    assert goid_main(["plot", str(run_dir), "--out", str(figures), "--iterations", "1", "2"]) == 0
    paths = [Path(line) for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert sorted(paths) == sorted(figures.glob("*.png")) and len(paths) >= 2
    for path in paths:
        assert_real_png(path)

    assert goid_main(["eval", str(run_dir), "--iteration", "1", "--rollouts", "1"]) == 0
    output = capsys.readouterr().out.strip()
    match = re.fullmatch(r"point_mass_multipath: policy version (\d+) \(iteration 1\) coverage ([0-9.]+) "
                         r"over (\d+) goals x 1 rollouts in [0-9.]+ s", output)
    assert match, output
    assert int(match[1]) == UPDATES  # the policy after iteration 1's K updates
    assert 0.0 <= float(match[2]) <= 1.0
    assert int(match[3]) == COVERAGE_GRID_GOALS


def test_horizon_probe_coverage_grows_with_the_horizon_under_the_mean_action(trained_run):
    # bench/horizon_probe.py on the run's last policy: with the mean action (deterministic start and physics)
    # a longer episode keeps every success of a shorter one, so coverage cannot fall as the horizon grows.
    probe = load_script("bench/horizon_probe.py", "horizon_probe")
    run_dir, _, _ = trained_run
    version, rows = probe.coverage_by_horizon(run_dir, [1, 40, 400], rollouts=1)
    assert version == 2 * UPDATES  # the last logged policy: iteration 2's
    mean_action = [row["coverage"] for row in rows if row["deterministic"]]
    assert mean_action == sorted(mean_action)
    assert mean_action[0] == 0.0  # in one 0.02 s step from rest nothing moves to a grid goal (0.35 m > ε 0.3)
    assert all(0.0 <= row["coverage"] <= 1.0 for row in rows)


def test_plot_draws_label_counts_and_the_logged_policies_success(trained_run, tmp_path, capsys):
    from goid_curriculum.runs.evaluation import evaluate_logged_policy, success_maps
    from goid_curriculum.runs.run_data import load_run

    run_dir, first, _seconds = trained_run
    assert first.returncode == 0
    run = load_run(run_dir)
    # /curriculum/stats of each iteration i served: the labels of iteration i - 1 (the bootstrap's 200 goals
    # at i = 1), so every goal served for i - 1 was labelled once.
    stats = run.curriculum_stats
    assert sorted(stats) == [1, 2, 3]

    def labelled(i: int) -> float:
        return sum(stats[i][f"labels/{name}"] for name in ("easy", "goid", "hard", "unlabeled"))

    assert labelled(1) == 200
    for i in (2, 3):
        served = sum(stats[i - 1][f"served/{source}"] for source in ("easy", "goid", "bootstrap"))
        assert labelled(i) == served == 30
    figures = tmp_path / "figures"
    assert goid_main(["plot", str(run_dir), "--out", str(figures), "--policy-iterations", "0", "2",
                      "--rollouts", "1"]) == 0
    written = {Path(line).name for line in capsys.readouterr().out.splitlines() if line.strip()}
    assert {"curriculum_run.png", "success_run.png", "scene_run.png"} <= written
    assert_real_png(figures / "scene_run.png")
    assert_real_png(figures / "success_run.png")
    # The heat map's numbers are goid eval's: the same policy, grid, rollouts and seed.
    expected = evaluate_logged_policy(run_dir, 2, rollouts=1, seed=0).coverage
    drawn = success_maps(run_dir, [2], tmp_path / "again.png", rollouts=1, seed=0)
    assert drawn.is_file() and 0.0 <= expected <= 1.0
    assert goid_main(["plot", str(run_dir), "--out", str(figures), "--policy-iterations", "99"]) == 2
    assert "--iteration 99 is not logged" in capsys.readouterr().err


def test_a_resumed_run_keeps_the_task_revision_it_ran(trained_run, tmp_path):
    source, first, _seconds = trained_run
    assert first.returncode == 0
    stored = json.loads((source / "run.json").read_text())
    assert stored["env"] == "point_mass_multipath" and stored["env_revision"] == 2
    # A run.json from before env_revision was recorded: the run's bag says which revision ran.
    run_dir = tmp_path / "run"
    shutil.copytree(source, run_dir)
    del stored["env_revision"]
    assert resumed_env(run_dir, stored) == "point_mass_multipath"
    # A run of the first ants resumes on their model, under its new name; a bag-less old run keeps its name.
    assert resumed_env(tmp_path, {"env": "free_ant", "env_revision": 1}) == "free_ant_20hz"
    assert resumed_env(tmp_path, {"env": "maze_ant", "env_revision": 2}) == "maze_ant"
    assert resumed_env(tmp_path / "nothing", {"env": "maze_ant"}) == "maze_ant"


# -- damaged runs: every --resume problem is one line before the graph starts ------------------------------

def edit_json(path: Path, **changes) -> None:
    content = json.loads(path.read_text())
    content.update(changes)
    path.write_text(json.dumps(content))


def last_iteration_dir(run_dir: Path) -> Path:
    return run_dir / "checkpoint" / json.loads((run_dir / "checkpoint" / "manifest.json").read_text())["directory"]


def without_sums(run_dir: Path) -> None:
    """A manifest as written before checksums: the files themselves are read then."""
    manifest = run_dir / "checkpoint" / "manifest.json"
    content = json.loads(manifest.read_text())
    content.pop("sha256")
    manifest.write_text(json.dumps(content))


def truncate(path: Path, size: int) -> None:
    path.write_bytes(path.read_bytes()[:size])


def flip_byte(path: Path, offset: int = -100) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


DAMAGES = {
    "truncated learner tensors": (lambda d: truncate(last_iteration_dir(d) / "learner.safetensors", 500),
                                  "learner.safetensors has changed since it was written"),
    "flipped byte in the curriculum": (lambda d: flip_byte(last_iteration_dir(d) / "curriculum.safetensors"),
                                       "curriculum.safetensors has changed since it was written"),
    "truncated, an old manifest": (lambda d: (without_sums(d), truncate(last_iteration_dir(d) / "learner.safetensors",
                                                                          500)), "not a readable safetensors file"),
    "empty learner tensors": (lambda d: (without_sums(d), truncate(last_iteration_dir(d) / "learner.safetensors", 0)),
                              "not a readable safetensors file"),
    "huge header": (lambda d: (without_sums(d), (last_iteration_dir(d) / "learner.safetensors").write_bytes(
        (1 << 40).to_bytes(8, "little") + b"{}")), "not a readable safetensors file"),
    "learner.json gone": (lambda d: (last_iteration_dir(d) / "learner.json").unlink(), "has no learner.json"),
    "curriculum file gone": (lambda d: (last_iteration_dir(d) / "curriculum.safetensors").unlink(),
                             "curriculum.safetensors is missing"),
    "manifest not JSON": (lambda d: (d / "checkpoint" / "manifest.json").write_text("{"), "cannot be read as JSON"),
    "manifest points outside": (lambda d: edit_json(d / "checkpoint" / "manifest.json", directory="../../etc"),
                                "is not an iteration directory"),
    "no manifest": (lambda d: (d / "checkpoint" / "manifest.json").unlink(), "no complete checkpoint"),
    "run.json not JSON": (lambda d: (d / "run.json").write_text("{\"env\": "), "is not readable JSON"),
    "run.json a list": (lambda d: (d / "run.json").write_text("[1, 2]"), "holds a list"),
    "iterations a text": (lambda d: edit_json(d / "run.json", iterations="abc"), "field iterations is 'abc'"),
    "params not a list": (lambda d: edit_json(d / "run.json", params=3), "field params is not a list"),
    "method edited": (lambda d: edit_json(d / "run.json", method="goalgan"),
                      "is a method 'perturbation' curriculum, run.json says method 'goalgan'"),
    "labeling edited": (lambda d: edit_json(d / "run.json", labeling="rollouts"), "labeling 'training' curriculum"),
    "critic edited": (lambda d: edit_json(d / "run.json", value_baseline="linear"), "holds a mlp critic"),
    "env edited to the ant": (lambda d: edit_json(d / "run.json", env="free_ant",
                                                  env_revision=make_task("free_ant").revision),
                              "holds a policy for obs_dim 6, act_dim 2; free_ant"),
    "env unknown": (lambda d: edit_json(d / "run.json", env="moon_ant"), "--env 'moon_ant' is unknown"),
    "method unknown": (lambda d: edit_json(d / "run.json", method="vae"), "--method 'vae' is unknown"),
}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_run_is_refused_in_one_line_naming_the_problem(trained_run, tmp_path, damage):
    source, first, _seconds = trained_run
    assert first.returncode == 0
    run_dir = tmp_path / "run"
    shutil.copytree(source, run_dir)
    harm, says = DAMAGES[damage]
    harm(run_dir)
    run_json = (run_dir / "run.json").read_text()
    with pytest.raises(TrainError) as error:
        prepare_run_dir(None, run_dir, TrainOptions(), {})
    message = str(error.value)
    assert says in message and "\n" not in message and str(run_dir) in message, message
    assert (run_dir / "run.json").read_text() == run_json  # nothing rewritten before the refusal


def test_goid_train_resume_of_a_damaged_run_is_rc_2_and_one_line(trained_run, tmp_path, capsys):
    source, _first, _seconds = trained_run
    run_dir = tmp_path / "run"
    shutil.copytree(source, run_dir)
    flip_byte(last_iteration_dir(run_dir) / "learner.safetensors")
    assert goid_main(["train", "--resume", str(run_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "learner.safetensors has changed" in err[0] and not (run_dir / "bag_1").exists()


def test_a_run_directory_in_use_is_refused_naming_its_process_and_free_once_it_ends(trained_run, tmp_path):
    source, _first, _seconds = trained_run
    run_dir = tmp_path / "run"
    shutil.copytree(source, run_dir)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pathlib import Path; "
         "from goid_curriculum.runs.train import lock_run_dir; lock_run_dir(Path(sys.argv[1])); print('held', "
         "flush=True); time.sleep(60)", str(run_dir)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(TrainError, match=rf"in use by process {holder.pid} "):
            prepare_run_dir(None, run_dir, TrainOptions(), {})
    finally:
        holder.kill()
        holder.wait()
    # The holder died without unlocking: the kernel let the lock go, the run resumes.
    run, options, bag = prepare_run_dir(None, run_dir, TrainOptions(), {})
    assert bag == run_dir / "bag_1" and options.iterations == 2


def test_a_checkpoint_that_cannot_be_written_leaves_no_tmp_and_keeps_the_last(trained_run, tmp_path, monkeypatch):
    """A full disk during the tensors' write (safetensors raises its own error type): one line, nothing left."""
    import errno

    from safetensors import SafetensorError

    from learner_node import checkpoint
    from learner_node.checkpoint import CheckpointError, latest_checkpoint, load_checkpoint, save_checkpoint

    source, _first, _seconds = trained_run
    run_dir = tmp_path / "run"
    shutil.copytree(source, run_dir)
    root = run_dir / "checkpoint"
    state = load_checkpoint(latest_checkpoint(root), lambda critic: None)
    state.iteration = 3
    for failure in (SafetensorError("Error while serializing: IoError(Os { code: 28, kind: StorageFull })"),
                    OSError(errno.ENOSPC, "No space left on device")):
        def full_disk(*args, failure=failure, **kwargs):
            raise failure

        monkeypatch.setattr(checkpoint, "save_file", full_disk)
        with pytest.raises(CheckpointError) as error:
            save_checkpoint(root, state)
        assert "iteration 3" in str(error.value) and "iteration 2 is kept" in str(error.value)
        assert "\n" not in str(error.value)
        assert sorted(p.name for p in root.iterdir()) == ["iteration_000001", "iteration_000002", "manifest.json"]
        assert latest_checkpoint(root).name == "iteration_000002"


def test_a_full_disk_during_a_checkpoint_leaves_no_tmp_and_keeps_the_last(trained_run, tmp_path):
    """The same on a real full file system: a tmpfs with room for one checkpoint and a half."""
    from learner_node.checkpoint import CheckpointError, latest_checkpoint, load_checkpoint, save_checkpoint

    source, _first, _seconds = trained_run
    state = load_checkpoint(latest_checkpoint(source / "checkpoint"), lambda critic: None)
    probe = save_checkpoint(tmp_path / "probe", state)
    size = sum(-(-path.stat().st_size // 4096) * 4096 for path in probe.iterdir()) + 4096  # tmpfs counts pages
    mount = tmp_path / "small_disk"
    mount.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={int(size * 1.5) + 16384}", "tmpfs", str(mount)],
                             capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({mounted.stderr.strip() or 'not permitted'})")
    try:
        root = mount / "checkpoint"
        save_checkpoint(root, state)
        state.iteration += 1
        with pytest.raises(CheckpointError, match=rf"No space left on device.*iteration {state.iteration - 1} is kept"):
            save_checkpoint(root, state)
        assert not [p for p in root.iterdir() if p.name.endswith(".tmp")]
        assert latest_checkpoint(root).name == f"iteration_{state.iteration - 1:06d}"
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)


@pytest.mark.parametrize("command, says", [
    (["plot", "{run}", "--out", "{file}"], "--out {file} is a file; give a directory"),
    (["plot", "{run}", "--out", "{file}/figures"], "is a file, so the directory cannot be made"),
    (["eval", "{run}", "--figure", "{dir}"], "--figure {dir}: the name must end in"),
    (["eval", "{run}", "--figure", "{dir}/missing/map.png"], "the directory {dir}/missing does not exist"),
    (["eval", "{run}", "--figure", "{dir}/sub.png"], "--figure {dir}/sub.png is a directory"),
    (["video", "{run}", "--iteration", "1", "-o", "{dir}/missing/clip.mp4"], "does not exist"),
    (["video", "{run}", "--iteration", "1", "-o", "{file}/clip.mp4"], "does not exist"),
    (["video", "{run}", "--iteration", "1", "-o", "{dir}/sub.mp4"], "-o {dir}/sub.mp4 is a directory"),
    (["export", "{run}/bag", "--topic", "/learner/stats", "-o", "{dir}"], "--output {dir} is a directory"),
    (["export", "{run}/bag", "--topic", "/learner/stats", "-o", "{file}/x.csv"], "is a file, not a directory"),
])
def test_every_output_path_is_checked_before_work_in_one_line(trained_run, tmp_path, capsys, command, says):
    run_dir, first, _seconds = trained_run
    assert first.returncode == 0
    (tmp_path / "taken").write_text("")
    (tmp_path / "sub.png").mkdir()
    (tmp_path / "sub.mp4").mkdir()
    values = {"run": str(run_dir), "file": str(tmp_path / "taken"), "dir": str(tmp_path)}
    argv = [part.format(**values) for part in command]
    assert goid_main(argv) == (1 if command[0] == "video" else 2)  # goid video's own errors end with 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says.format(**values) in err[0], err
    assert not list((tmp_path / "sub.mp4").iterdir()) and not list((tmp_path / "sub.png").iterdir())


def test_a_failed_export_leaves_no_file(trained_run, tmp_path, capsys, monkeypatch):
    from goid_curriculum.bag import export
    from goid_curriculum.bag.reader import BagError

    run_dir, _first, _seconds = trained_run

    def broken(bag, topic, out, fmt):
        out.write("a,b\n")
        raise BagError("chunk 3 of the file cannot be read")

    monkeypatch.setattr("goid_curriculum.cli.bag_commands.export_topic", broken)
    assert export is not None
    out = tmp_path / "stats.csv"
    assert goid_main(["export", str(run_dir / "bag"), "--topic", "/learner/stats", "-o", str(out)]) == 2
    assert "chunk 3" in capsys.readouterr().err and not out.exists() and not list(tmp_path.iterdir())
