"""Reproduce Table 1 and Fig. 3 of the paper: methods x labeling modes x seeds, one `goid train` per cell.

Each cell is one `goid train` subprocess with its own run directory (ROOT/<env>_<method>_<labeling>_s<seed>)
and its own DDS domain id on loopback. Cells are resumable: a cell whose checkpoint already holds the
requested iterations is skipped; a cell that stopped early (killed, machine restarted, or a larger
--iterations asked for) is continued with `goid train --resume` when --resume is given, and reported
otherwise. At the end (and with --table-only, without running anything) the results are written:

    RESULTS/<name>.md     Table-1-style markdown: final coverage mean ± std over seeds, wall-clock per run
    RESULTS/<name>.json   the same numbers per cell, with each run's coverage curve
    RESULTS/<name>.png    Fig. 3: coverage against iterations and samples, a band per method over its
                          complete runs, runs still going drawn apart (plots.coverage_figure)

Default budget is the paper's: 500 iterations x 5 updates x 20,000 samples, perturbation and goalgan,
both labeling modes, 5 seeds, on the point-mass maze. Reduce with the flags, e.g.

    nice -n 10 .venv/bin/python bench/reproduce.py --iterations 60 --labeling training --seeds 0 --jobs 1
    .venv/bin/python bench/reproduce.py --iterations 60 --labeling training --seeds 0 --table-only

Where the kernel groups processes by session (sched_autogroup_enabled, Debian and Ubuntu's default),
`nice` only ranks processes of one terminal or `setsid` session against each other; to keep a
background run out of another session's way, lower its whole group: `echo 19 > /proc/PID/autogroup`.

Wall-clock per run is the sum of the run's `goid train` sessions (process start to exit) as measured here,
less the time they were stopped together with this script (Ctrl-Z, `kill -STOP -- -PGID`, a suspend).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from goid_curriculum.common.cores import available_cores, cpu_times, steal_share
from goid_curriculum.ros import loopback_env
from goid_curriculum.runs.train import ENVS, LABELINGS, METHODS
from learner_node import VALUE_BASELINES
from learner_node.training import PauseClock


def paper_env(env: str) -> str:
    """The Table 1 row of an env: its variants (the ants' RK4 and 20 Hz ones) share their base task's."""
    for suffix in ("_rk4", "_20hz"):
        env = env.removesuffix(suffix)
    return env


CELL_FILE = "reproduce.json"  # sessions of this cell, written by this script next to run.json
PAPER_TABLE_1 = {  # paper Table 1: (GoalGAN rollout, GoalGAN, Perturbation rollout, Perturbation)
    "maze_ant": {("goalgan", "rollouts"): 0.59, ("goalgan", "training"): 0.55,
                 ("perturbation", "rollouts"): 0.55, ("perturbation", "training"): 0.54},
    "free_ant": {("goalgan", "rollouts"): 0.88, ("goalgan", "training"): 0.80,
                 ("perturbation", "rollouts"): 0.88, ("perturbation", "training"): 0.91},
    "point_mass_multipath": {("goalgan", "rollouts"): 0.85, ("goalgan", "training"): 0.91,
                             ("perturbation", "rollouts"): 0.93, ("perturbation", "training"): 0.93},
}


def paper_value(env: str, method: str, labeling: str) -> float | None:
    """The paper's Table 1 coverage for a cell of `env` (None where the paper has none)."""
    return PAPER_TABLE_1.get(paper_env(env), {}).get((method, labeling))


@dataclass(frozen=True)
class Cell:
    """One run of the grid."""

    env: str
    method: str
    labeling: str
    seed: int
    domain_id: int
    run_dir: Path

    @property
    def name(self) -> str:
        """Directory name of the run, as `goid train` would choose it."""
        return self.run_dir.name


def make_cells(args: argparse.Namespace) -> list[Cell]:
    """The grid in run order: seeds outermost, so every method gets a first seed before any gets a second."""
    cells = []
    for seed in args.seeds:
        for labeling in args.labeling:
            for method in args.methods:
                # Fixed by the cell, not its place in this invocation: separate invocations never share one.
                index = (seed * len(LABELINGS) + LABELINGS.index(labeling)) * len(METHODS) + METHODS.index(method)
                domain_id = args.domain_base + index
                if domain_id > 232:
                    raise SystemExit(f"domain id {domain_id} of {method}/{labeling}/seed {seed} > 232: "
                                     f"lower --domain-base (default 120)")
                name = f"{args.env}_{method}_{labeling}_s{seed}"
                cells.append(Cell(args.env, method, labeling, seed, domain_id, args.root / name))
    return cells


def completed_iterations(run_dir: Path) -> int:
    """Iteration of the run's last complete checkpoint (0 if none)."""
    manifest = run_dir / "checkpoint" / "manifest.json"
    if not manifest.is_file():
        return 0
    return int(json.loads(manifest.read_text()).get("iteration", 0))


def read_sessions(run_dir: Path) -> list[dict]:
    """The `goid train` sessions this script ran for a cell."""
    path = run_dir / CELL_FILE
    return json.loads(path.read_text())["sessions"] if path.is_file() else []


def write_sessions(run_dir: Path, sessions: list[dict]) -> None:
    """Store the cell's sessions atomically (a killed script leaves the previous file)."""
    path = run_dir / CELL_FILE
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"sessions": sessions}, indent=2) + "\n")
    tmp.replace(path)


def cell_state(cell: Cell, iterations: int) -> str:
    """'new', 'done', 'partial' (has a checkpoint, fewer iterations) or 'broken' (no checkpoint)."""
    if not (cell.run_dir / "run.json").is_file():
        return "new"
    done = completed_iterations(cell.run_dir)
    if done >= iterations:
        return "done"
    return "partial" if done >= 1 else "broken"


def train_command(cell: Cell, args: argparse.Namespace, state: str) -> list[str]:
    """The `goid train` command line for a cell: a new run, or a resume of a partial one."""
    command = [sys.executable, "-m", "goid_curriculum.cli.main", "train"]
    # Cells side by side share the cores: each gets its share for the sims and the policy step.
    share = args.threads or (max(1, available_cores() // args.jobs) if args.jobs > 1 else 0)
    threads = ["--threads", str(share)] if share else []
    if state == "partial":
        return command + ["--resume", str(cell.run_dir), "--iterations", str(args.iterations), *threads]
    command += threads + ["--env", cell.env, "--method", cell.method, "--labeling", cell.labeling,
                "--seed", str(cell.seed), "--iterations", str(args.iterations),
                "--updates-per-iteration", str(args.updates_per_iteration),
                "--coverage-every", str(args.coverage_every),
                "--coverage-rollouts", str(args.coverage_rollouts), "--out", str(cell.run_dir)]
    if args.value_baseline:
        command += ["--value-baseline", args.value_baseline]
    if getattr(args, "preset", ""):  # tables rebuilt from older invocations have none
        command += ["--preset", args.preset]
    if args.samples_per_update:
        command += ["--samples-per-update", str(args.samples_per_update)]
    if args.num_envs:
        command += ["--num-envs", str(args.num_envs)]
    for param in args.param:
        command += ["--param", param]
    return command


POLL_S = 2.0  # run_grid checks its running cells this often
STEAL_NOTE_SHARE = 0.02  # the tables name runs whose host took more CPU time than this (steal)
PAUSE_GAP_S = 10.0  # more than this between two polls: the script and its runs were stopped


class Session:
    """A running `goid train` subprocess of one cell, with its start time and log."""

    def __init__(self, cell: Cell, command: list[str], log_path: Path) -> None:
        self.cell = cell
        self.from_iteration = completed_iterations(cell.run_dir)
        self.log = open(log_path, "ab")
        self.log.write(f"\n$ {' '.join(command)}\n".encode())
        self.log.flush()
        env = {**os.environ, **loopback_env(cell.domain_id)}
        self.started = time.time()
        self.cpu_at_start = cpu_times()
        self.paused_s = 0.0  # added by run_grid's PauseClock (stops of this script and its runs)
        self.process = subprocess.Popen(command, stdout=self.log, stderr=subprocess.STDOUT, env=env)

    def finish(self) -> dict:
        """Record the finished session in the cell's file; returns the record (wall_s without pauses)."""
        wall = time.time() - self.started - self.paused_s
        self.log.close()
        record = {"started": self.started, "wall_s": round(wall, 1), "paused_s": round(self.paused_s, 1),
                  "rc": self.process.returncode, "from_iteration": self.from_iteration,
                  "to_iteration": completed_iterations(self.cell.run_dir)}
        stolen = steal_share(self.cpu_at_start, cpu_times())
        if stolen is not None:
            record["cpu_steal"] = round(stolen, 3)
        if self.cell.run_dir.is_dir():
            write_sessions(self.cell.run_dir, read_sessions(self.cell.run_dir) + [record])
        return record


def include_file_rows(paths: list[Path]):
    """(file, row) for every row of the --include results files, in order."""
    for path in paths:
        for row in json.loads(path.read_text())["rows"]:
            yield path, row


def invocation_settings(args: argparse.Namespace) -> str:
    """run_settings of the runs this invocation starts."""
    return run_settings({"preset": getattr(args, "preset", ""), "value_baseline": getattr(args, "value_baseline", ""),
                         "num_envs": getattr(args, "num_envs", 0), "params": getattr(args, "param", [])})


def recorded_complete(paths: list[Path], iterations: int, settings: str = "") -> dict[str, str]:
    """Cell name -> the --include file that holds its complete run at these settings (its bag may be gone)."""
    found = {}
    for path, row in include_file_rows(paths):
        if row.get("iterations_done", 0) >= iterations and row.get("settings", "") == settings:
            found.setdefault(row["name"], path.name)
    return found


def run_grid(cells: list[Cell], args: argparse.Namespace) -> None:
    """Run the cells that need it, at most --jobs at a time."""
    pending = []
    recorded = recorded_complete(args.include, args.iterations, invocation_settings(args))
    for cell in cells:
        state = cell_state(cell, args.iterations)
        if state == "new" and cell.name in recorded:
            print(f"skip {cell.name}: recorded complete in {recorded[cell.name]}", flush=True)
        elif state == "done":
            print(f"skip {cell.name}: done ({completed_iterations(cell.run_dir)} iterations)", flush=True)
        elif state == "new":
            pending.append((cell, state))
        elif not args.resume:
            print(f"skip {cell.name}: {state} at iteration {completed_iterations(cell.run_dir)}; "
                  f"pass --resume to continue it", flush=True)
        elif state == "broken":
            # No complete iteration to resume from: set the stub aside and start the cell again.
            aside = cell.run_dir.with_name(f"{cell.name}.aborted-{int(time.time())}")
            cell.run_dir.rename(aside)
            print(f"{cell.name}: no checkpoint; moved to {aside.name}, starting again", flush=True)
            pending.append((cell, "new"))
        else:
            pending.append((cell, state))
    if not pending:
        return
    args.root.mkdir(parents=True, exist_ok=True)
    running: list[Session] = []

    def reap(session: Session) -> None:
        running.remove(session)
        record = session.finish()
        print(f"end {session.cell.name}: rc {record['rc']}, iterations {record['from_iteration']}"
              f"->{record['to_iteration']}, {record['wall_s'] / 60:.1f} min"
              + (f" (and {record['paused_s'] / 60:.1f} min paused)" if record["paused_s"] else ""), flush=True)

    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    # Started in the background by a non-interactive shell, Python would inherit SIGINT ignored.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    clock = PauseClock(PAUSE_GAP_S, poll=POLL_S)
    try:
        while pending or running:
            while pending and len(running) < args.jobs:
                cell, state = pending.pop(0)
                command = train_command(cell, args, state)
                print(f"start {cell.name} ({state}, domain {cell.domain_id}): {' '.join(command[3:])}",
                      flush=True)
                running.append(Session(cell, command, args.root / f"{cell.name}.log"))
            time.sleep(POLL_S)
            paused = clock.tick()
            for session in running:
                session.paused_s += paused
            for session in [s for s in running if s.process.poll() is not None]:
                reap(session)
    except KeyboardInterrupt:
        # Stop the runs as Ctrl-C would (bag finished, checkpoint kept) and record their sessions.
        print("stopping: SIGINT to the running cells; continue later with --resume", flush=True)
        for session in running:
            session.process.send_signal(signal.SIGINT)
        for session in list(running):
            session.process.wait()
            reap(session)
        raise SystemExit(130) from None


def first_reaching(series, level: float | None) -> int | None:
    """The first iteration of a coverage series whose coverage is >= level (the paper's final value), or None."""
    if level is None:
        return None
    reached = np.flatnonzero(np.asarray(series.coverage) >= level)
    return int(series.iterations[reached[0]]) if reached.size else None


def final_coverage(series) -> tuple[float, int]:
    """(coverage, iteration) of the last point of a coverage series; (nan, 0) if it is empty."""
    if not len(series.iterations):
        return float("nan"), 0
    return float(series.coverage[-1]), int(series.iterations[-1])


def session_steal(sessions: list[dict]) -> float | None:
    """The CPU share the hypervisor took over a run's sessions (weighted by wall-clock), if recorded."""
    recorded = [s for s in sessions if s.get("cpu_steal") is not None and s["wall_s"] > 0]
    if not recorded:
        return None
    return round(sum(s["cpu_steal"] * s["wall_s"] for s in recorded) / sum(s["wall_s"] for s in recorded), 3)


def run_settings(config: dict) -> str:
    """A run's settings beyond the paper's defaults (run.json's fields): what sets its table row apart."""
    from goid_curriculum.runs.presets import PRESET_VALUE_BASELINE

    preset = config.get("preset") or "paper"
    settings = [] if preset == "paper" else [f"preset {preset}"]
    if config.get("value_baseline") not in ("", None, PRESET_VALUE_BASELINE.get(preset)):
        settings.append(f"value_baseline {config['value_baseline']}")
    if config.get("num_envs"):
        settings.append(f"num_envs {config['num_envs']}")
    settings += config.get("params", [])
    return ", ".join(settings)


def with_settings(text: str, row: dict) -> str:
    """A method or run name as the tables give it: with the run's settings, where it has any."""
    return f"{text} ({row['settings']})" if row.get("settings") else text


def summarize(cells: list[Cell], args: argparse.Namespace) -> list[dict]:
    """Per-cell numbers (and coverage curve) from the bags and the session records."""
    from goid_curriculum.runs.run_data import load_run
    from goid_curriculum.runs.train import stored_options

    rows = []
    for cell in cells:
        if not (cell.run_dir / "run.json").is_file():
            continue
        run = load_run(cell.run_dir)
        series = run.coverage_series()
        coverage, at_iteration = final_coverage(series)
        sessions = read_sessions(cell.run_dir)
        wall = sum(s["wall_s"] for s in sessions)
        done = completed_iterations(cell.run_dir)
        run_samples = max(run.samples_at.values()) if run.samples_at else float("nan")
        settings = run_settings(stored_options(cell.run_dir))
        rows.append({"name": cell.name, "method": cell.method, "labeling": cell.labeling, "seed": cell.seed,
                     "settings": settings,
                     "iterations_done": done, "iterations_asked": args.iterations,
                     "coverage": coverage, "coverage_iteration": at_iteration, "samples": run_samples,
                     "first_at_paper": first_reaching(series, paper_value(args.env, cell.method, cell.labeling)),
                     "wall_s": wall, "sessions": len(sessions),
                     "s_per_iteration": wall / done if done and wall else float("nan"),
                     "cpu_steal": session_steal(sessions),
                     "notes": [s["note"] for s in sessions if s.get("note")],
                     "curve": {"iterations": series.iterations.tolist(), "samples": series.samples.tolist(),
                               "coverage": series.coverage.tolist()}})
    return rows


def figure_series(rows: list[dict]) -> dict[str, list]:
    """Fig. 3's runs by legend entry: complete runs per method and labeling, runs still going apart.

    Why apart: a band is drawn over the x range every run of it covers, so one run stopped at
    iteration 100 would cut its method's band short there.
    """
    from goid_curriculum.runs.plots import UNFINISHED_SUFFIX, CoverageSeries

    series: dict[str, list] = {}
    for row in sorted(rows, key=lambda r: (with_settings(r["method"], r), r["labeling"], r["seed"])):
        curve = row.get("curve")  # older results files have none
        if not curve or not curve["iterations"]:
            continue
        settings = f", {row['settings']}" if row.get("settings") else ""
        key = f"{row['method']}{settings} (labeling {row['labeling']})"
        if row["iterations_done"] < row["iterations_asked"]:
            key += UNFINISHED_SUFFIX
        series.setdefault(key, []).append(CoverageSeries(*(np.asarray(curve[k], dtype=float)
                                                           for k in ("iterations", "samples", "coverage"))))
    return series


def mean_std(values: list[float]) -> str:
    """'m ± s' over seeds (sample std, ddof 1), 'm' for a single seed."""
    values = [v for v in values if v == v]
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.3f} (1 seed)"
    return f"{np.mean(values):.3f} ± {np.std(values, ddof=1):.3f}"


def table_markdown(summary: dict, args: argparse.Namespace) -> str:
    """Table 1 layout: one row per method x labeling, final coverage over seeds, wall-clock per run."""
    from goid_curriculum.common.tasks import make_task

    samples = args.samples_per_update or make_task(args.env).samples_per_update
    # GoalGAN's N-dim point mass is not in the GOID paper: its budget is GoalGAN's code's, 200 x 5 x 20,000.
    reference = ("the anchor's goal_point_nd_gan.py: 200 x 5 x 20,000" if args.env.startswith("point_nd")
                 else f"the paper: 500 x 5 x {samples:,}")
    lines = [f"# {args.env}: final coverage (reproduction of Table 1)", "",
             f"Budget: {args.iterations} iterations x {args.updates_per_iteration} updates x {samples:,} "
             f"samples per run ({reference}); coverage every {args.coverage_every} "
             f"iterations, {args.coverage_rollouts} rollouts per grid goal. `bench/reproduce.py` on "
             f"{os.cpu_count()} cores, " + ("the table rebuilt from the runs' records (--table-only)" if getattr(
                                                args, "table_only", False) else f"--jobs {args.jobs}") + ".", "",
             "| method | labeling | final coverage (mean ± std over complete seeds) | seeds | per seed "
             "| first ≥ the paper's value at iteration | wall-clock per complete run (min) | s / iteration | paper |",
             "|---|---|---|---|---|---|---|---|---|"]
    groups: dict[tuple[str, str], list[dict]] = {}
    for row in summary["rows"]:
        groups.setdefault((with_settings(row["method"], row), row["labeling"]), []).append(row)
    for (label, labeling), rows in sorted(groups.items()):
        method = rows[0]["method"]
        rows = sorted(rows, key=lambda r: r["seed"])
        # A run stopped early is listed with its last coverage but kept out of the mean and the wall-clock.
        complete = [r for r in rows if r["iterations_done"] >= r["iterations_asked"]]
        per_seed = ", ".join(
            f"s{r['seed']}: " + ("no coverage yet" if np.isnan(r["coverage"])  # final_coverage's (nan, 0)
                                 else f"{r['coverage']:.3f}@{r['coverage_iteration']}")
            + ("" if r in complete else f" (stopped at {r['iterations_done']}/{r['iterations_asked']})")
            for r in rows)
        firsts = [r.get("first_at_paper", r.get("first_093")) for r in rows]  # first_093: older results files
        first = ", ".join(f"s{r['seed']}: {'–' if at is None else at}" for r, at in zip(rows, firsts))
        stopped = len(rows) - len(complete)
        seeds = f"{len(complete)}" + (f" (+{stopped} stopped early)" if stopped else "")
        walls = [r["wall_s"] / 60 for r in complete if r["wall_s"]]
        wall = f"{np.mean(walls):.1f}" if walls else "–"
        rates = [r["s_per_iteration"] for r in rows if r["s_per_iteration"] == r["s_per_iteration"]]
        rate = f"{np.median(rates):.1f}" if rates else "–"
        paper = paper_value(args.env, method, labeling)
        lines.append(f"| {label} | {labeling} | {mean_std([r['coverage'] for r in complete])} | {seeds} | "
                     f"{per_seed} | {first} | {wall} | {rate} | {paper if paper is not None else '–'} |")
    for row in summary["rows"]:
        run = with_settings(row["name"], row)
        if (row.get("cpu_steal") or 0) >= STEAL_NOTE_SHARE:
            lines.append(f"\n{run}: the host took {row['cpu_steal']:.0%} of the machine's CPU time "
                         "during its sessions (/proc/stat steal), which lengthens its wall-clock by as much")
        for note in row.get("notes", []):
            lines.append(f"\n{run}: {note}")
    sources = sorted({row["included_from"] for row in summary["rows"] if row.get("included_from")})
    if sources:
        included = sorted(row["name"] for row in summary["rows"] if row.get("included_from"))
        lines += ["", f"Rows of {', '.join(included)} are from {', '.join(sources)} (their bags are not "
                  "here; Fig. 3 draws those of them whose results file kept the coverage curve)."]
    lines += ["", "per seed: coverage@iteration it was measured. Wall-clock: `goid train` process start to "
              "exit, summed over resumed sessions (bootstrap, coverage evaluations and figures included; "
              "time stopped with bench/reproduce.py left out); "
              "s / iteration: the median over the runs, stopped ones included."]
    if summary["figure"]:
        lines += ["", f"![coverage]({Path(summary['figure']).name})"]
    return "\n".join(lines) + "\n"


def included_rows(paths: list[Path], present: list[dict]) -> list[dict]:
    """Rows of earlier results files (their runs' bags may be gone), minus runs present here."""
    # A cell's name says env, method, labeling and seed; a rerun at other settings is another run.
    runs = {(row["name"], row.get("settings", "")) for row in present}
    rows = []
    for path, row in include_file_rows(paths):
        if (row["name"], row.get("settings", "")) not in runs:
            runs.add((row["name"], row.get("settings", "")))
            rows.append({**row, "included_from": path.name})
    return rows


def shown(path: Path) -> str:
    """A path as the results file records it: relative to the working directory where it lies inside it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def write_results(cells: list[Cell], args: argparse.Namespace) -> None:
    """Write RESULTS/<name>.md, .json and .png from the runs there are (and the --include rows)."""
    from goid_curriculum.runs.plots import coverage_figure

    args.results.mkdir(parents=True, exist_ok=True)
    rows = summarize(cells, args)
    rows += included_rows(args.include, rows)
    series = figure_series(rows)
    figure = coverage_figure(series, args.results / f"{args.name}.png",
                             title=f"{args.env}: coverage ({args.iterations} iterations x "
                                   f"{args.updates_per_iteration} updates budget)") if series else None
    summary = {"rows": rows, "figure": shown(figure) if figure else None}
    markdown = table_markdown(summary, args)
    (args.results / f"{args.name}.md").write_text(markdown)
    budget = {k: ([shown(p) for p in v] if isinstance(v, list) and v and isinstance(v[0], Path)
                  else shown(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    (args.results / f"{args.name}.json").write_text(json.dumps({"budget": budget, **summary}, indent=2) + "\n")
    print(markdown)


def main() -> None:
    """Run (or only tabulate) the grid."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", choices=ENVS, default="point_mass_multipath")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=["perturbation", "goalgan"])
    parser.add_argument("--labeling", nargs="+", choices=LABELINGS, default=["training", "rollouts"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--updates-per-iteration", type=int, default=5)
    parser.add_argument("--samples-per-update", type=int, default=0, help="0: the env's paper value")
    parser.add_argument("--num-envs", type=int, default=0, help="0: the sim's default")
    parser.add_argument("--coverage-every", type=int, default=5)
    parser.add_argument("--coverage-rollouts", type=int, default=3)
    parser.add_argument("--value-baseline", choices=VALUE_BASELINES, default="",
                        help="the learner's critic (default: goid train's)")
    parser.add_argument("--preset", default="", help="goid train's --preset for every new cell (default: its own)")
    parser.add_argument("--param", action="append", default=[], metavar="NODE.NAME=VALUE",
                        help="goid train's --param for every new cell (repeatable)")
    parser.add_argument("--jobs", type=int, default=1, help="cells run at once")
    parser.add_argument("--threads", type=int, default=0,
                        help="goid train's --threads per cell (default: the cores shared by --jobs; set it when "
                             "two invocations run side by side)")
    parser.add_argument("--domain-base", type=int, default=120, help="DDS domain id of the first cell")
    parser.add_argument("--root", type=Path, default=Path("bags/reproduce"), help="run directories")
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--name", default="", help="results file name (default reproduce_<env>)")
    parser.add_argument("--resume", action="store_true", help="continue cells that stopped early")
    parser.add_argument("--table-only", action="store_true", help="only write the results of existing runs")
    parser.add_argument("--include", nargs="+", type=Path, default=[], metavar="JSON",
                        help="also tabulate the rows of earlier results files (cells whose bags are gone; "
                             "Fig. 3 draws them where the file kept their coverage curve)")
    args = parser.parse_args()
    if args.iterations % args.coverage_every:
        parser.error(f"--iterations {args.iterations} is not a multiple of --coverage-every "
                     f"{args.coverage_every}: the final coverage would not be measured at the last iteration")
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    args.name = args.name or f"reproduce_{args.env}"
    cells = make_cells(args)
    if not args.table_only:
        start = time.time()
        run_grid(cells, args)
        print(f"grid finished in {(time.time() - start) / 60:.1f} min", flush=True)
    write_results(cells, args)


if __name__ == "__main__":
    main()
