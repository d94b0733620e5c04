"""`goid train`, `goid launch`, `goid plot`, `goid eval`: parser → typed command → library call."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TextIO

from goid_curriculum.cli.main import CliError
from goid_curriculum.cli.paths import checked_output_dir, checked_output_file
from goid_curriculum.runs.presets import PRESET_VALUE_BASELINE, PRESETS
from goid_curriculum.runs.train import ENVS, LABELINGS, METHODS, TrainError, TrainOptions


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by `train` and `launch` (defaults None: resume keeps the stored ones)."""
    defaults = TrainOptions()
    # No argparse choices: TrainOptions.check names a bad value in one line, without the usage block.
    parser.add_argument("--env", metavar="ENV", help=f"task: {', '.join(ENVS)} (default {defaults.env})")
    parser.add_argument("--method", metavar="METHOD",
                        help=f"goal generator: {', '.join(METHODS)} (the paper's perturbation, GoalGAN, "
                             f"trajectory, uniform; default {defaults.method})")
    parser.add_argument("--labeling", metavar="LABELING",
                        help=f"success estimates from {' or '.join(LABELINGS)} (training episodes or "
                             f"separate rollouts; default {defaults.labeling})")
    parser.add_argument("--iterations", type=int, help=f"outer iterations N (default {defaults.iterations})")
    parser.add_argument("--seed", type=int, help=f"random seed (default {defaults.seed})")
    parser.add_argument("--updates-per-iteration", type=int,
                        help=f"TRPO updates K per outer iteration (default {defaults.updates_per_iteration})")
    parser.add_argument("--samples-per-update", type=int,
                        help="samples per TRPO update (default: the paper's 20,000 point mass / 100,000 ant)")
    parser.add_argument("--num-goid", type=int, help=f"GOID goals per iteration (default {defaults.num_goid})")
    parser.add_argument("--num-easy", type=int, help=f"easy goals per iteration (default {defaults.num_easy})")
    parser.add_argument("--num-envs", type=int, help="environments per sim node (default: the sim's)")
    parser.add_argument("--coverage-every", type=int,
                        help=f"evaluate coverage every N iterations (default {defaults.coverage_every})")
    parser.add_argument("--threads", type=int,
                        help="CPU threads of each sim node (its env shards) and of the learner's policy step "
                             "(default: every core; on a machine shared with other runs, its share)")
    parser.add_argument("--value-baseline", metavar="KIND",
                        help="the learner's critic: mlp or linear (rllab's LinearFeatureBaseline, as the "
                             "anchor code; default: the preset's, mlp for paper, linear for anchor)")
    parser.add_argument("--preset", metavar="NAME",
                        help=f"a whole configuration: {' or '.join(PRESETS)} (the GOID paper's learner, or "
                             f"GoalGAN's code: horizons 500/400, gamma 0.99, lambda 1, time-outs terminal, "
                             f"(64, 64) Glorot actor with std 1, linear critic, noise std 0.5; "
                             f"docs/design.md §5; default {defaults.preset}); --param overrides it")
    parser.add_argument("--coverage-rollouts", type=int,
                        help=f"rollouts per coverage goal (default {defaults.coverage_rollouts})")
    parser.add_argument("--param", dest="params", action="append", metavar="NODE.NAME=VALUE",
                        help="set any other parameter of the curriculum, learner or sim nodes, e.g. "
                             "curriculum.max_size=60 or curriculum.noise_variance=0.25 (repeatable; kept in "
                             "run.json; `curriculum_node --help` and the others list them)")
    place = parser.add_mutually_exclusive_group()
    place.add_argument("--out", type=Path,
                       help="new run directory, e.g. bags/NAME (default bags/<env>_<method>_<labeling>_s<seed>)")
    place.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue the run in RUN_DIR")


def add_discovery_option(parser: argparse.ArgumentParser) -> None:
    """`--discovery-range`, shared by `train` and `launch` (the environment of a session, not stored in run.json)."""
    parser.add_argument("--discovery-range", metavar="RANGE",
                        help="DDS discovery of the graph: LOCALHOST (this machine only: no multicast, peer localhost), "
                             "SUBNET (multicast on the network, to reach nodes on other machines), OFF or "
                             "SYSTEM_DEFAULT; sets ROS_AUTOMATIC_DISCOVERY_RANGE (default: that variable, else "
                             "LOCALHOST unless ROS_STATIC_PEERS or CYCLONEDDS_URI is set)")


def apply_discovery_range(value: str | None) -> None:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE from `--discovery-range` (the nodes of `launch` inherit it)."""
    from goid_curriculum.ros.config import DISCOVERY_RANGES

    if value is None:
        return
    if value.strip().upper() not in DISCOVERY_RANGES:
        raise CliError(f"--discovery-range {value!r} is unknown; choose one of {', '.join(DISCOVERY_RANGES)}")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = value.strip().upper()


def options_from_args(args: argparse.Namespace) -> tuple[TrainOptions, dict]:
    """TrainOptions from the command line, and the values the user gave explicitly."""
    given = {}
    for name in TrainOptions.__dataclass_fields__:
        value = getattr(args, name, None)
        if value is not None:
            given[name] = tuple(value) if isinstance(value, list) else value
    chosen = dict(given)
    if "value_baseline" not in chosen and chosen.get("preset") in PRESET_VALUE_BASELINE:
        chosen["value_baseline"] = PRESET_VALUE_BASELINE[chosen["preset"]]
    try:
        return TrainOptions(**chosen).check(), given
    except TrainError as error:
        raise CliError(str(error)) from None


class ProgressBar:
    """Progress over outer iterations: coverage, success rate, samples/s and ETA.

    On a terminal a tqdm bar redraws in place after every update; into a file or a pipe (a log,
    CI, `nohup`) it prints one plain line after the bootstrap and after each iteration instead of a
    stream of carriage returns.
    """

    BAR = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}] {postfix}"
    LINE = "{desc}{n_fmt}/{total_fmt}, elapsed {elapsed}, ETA {remaining}{postfix}"  # tqdm ends desc with ": "

    def __init__(self, total: int, initial: int, stream: TextIO | None = None) -> None:
        from tqdm import tqdm

        self.stream = sys.stderr if stream is None else stream
        self.interactive = self.stream.isatty()
        # The line mode keeps tqdm for its rate and ETA but draws nothing itself.
        self.sink = None if self.interactive else open(os.devnull, "w")  # noqa: SIM115 (closed in close)
        self.bar = tqdm(total=total, initial=initial, unit="it", dynamic_ncols=True,
                        file=self.stream if self.interactive else self.sink,
                        bar_format=self.BAR if self.interactive else self.LINE)
        self.coverage = self.success = float("nan")
        self.rate = 0.0

    def __call__(self, info: dict) -> None:
        """Called by the learner after the bootstrap, each update and each iteration."""
        coverage = info.get("coverage")
        if coverage is not None and coverage == coverage:  # NaN until the curriculum measures it
            self.coverage = float(coverage)
        event = info.get("event")
        if event == "bootstrap":
            self.bar.set_description("bootstrap done" if self.interactive else "bootstrap done, iteration")
            self.show(line=True)
            return
        iteration = int(info.get("iteration", self.bar.n))
        self.bar.set_description(f"iteration {iteration} update {info.get('update', '-')}"
                                 if self.interactive else "iteration")
        if event == "update":
            self.success = float(info.get("success_rate", float("nan")))
            self.rate = float(info.get("samples_per_second", 0.0))
        self.bar.set_postfix_str(f"coverage {self.coverage:.2f} success {self.success:.2f} "
                                 f"{self.rate:,.0f} samples/s", refresh=False)
        if event == "iteration":
            self.bar.update(max(0, iteration - self.bar.n))
        self.show(line=event == "iteration")

    def show(self, line: bool) -> None:
        """Redraw the bar, or in line mode print the current state as one line when `line`."""
        if self.interactive:
            self.bar.refresh()
        elif line:
            self.stream.write(f"{self.bar}\n")  # one write, so a log line from another thread cannot split it
            self.stream.flush()

    def unpause(self) -> None:
        """Leave the time since the last redraw out of elapsed and ETA (the process was stopped: Ctrl-Z, SIGSTOP)."""
        self.bar.unpause()

    def close(self) -> None:
        """Finish the bar line."""
        self.bar.close()
        if self.sink is not None:
            self.sink.close()


def install_stop_handlers(stop: threading.Event) -> None:
    """Ctrl-C / SIGTERM stop the run after the current step; a second Ctrl-C is the user insisting."""
    def handler(signum, frame):
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        print("\nstopping: finishing the bag and keeping the last checkpoint (Ctrl-C again to force)",
              file=sys.stderr)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def completed_iterations(run_dir: Path) -> int:
    """The iteration of the run's last complete checkpoint (0 for a new run)."""
    manifest = run_dir / "checkpoint" / "manifest.json"
    if not manifest.is_file():
        return 0
    return int(json.loads(manifest.read_text()).get("iteration", 0))


def route_logs_around(bar: ProgressBar, verbose: bool) -> None:
    """Node log lines print above the bar; below WARN only with --verbose (all reach /rosout and the bag)."""
    from tqdm import tqdm

    from goid_curriculum.ros.logging import set_console

    set_console(lambda line: tqdm.write(line, file=sys.stderr), level="info" if verbose else "warn")


def default_out(options: TrainOptions) -> Path:
    """bags/<env>_<method>_<labeling>_s<seed>, numbered if taken."""
    base = Path("bags") / f"{options.env}_{options.method}_{options.labeling}_s{options.seed}"
    path, k = base, 1
    while path.exists():
        path, k = Path(f"{base}_{k}"), k + 1
    return path


def check_ros_environment() -> None:
    """The ROS variables the graph will use, checked before a run directory is made (CliError naming one)."""
    from goid_curriculum.ros.config import discovery_range, domain_id

    try:
        domain_id()
        discovery_range()
    except ValueError as error:
        raise CliError(str(error)) from None


def cmd_train(args: argparse.Namespace) -> int:
    """Run the whole graph in this process."""
    from goid_curriculum.runs.train import check_no_other_run, prepare_run_dir, train

    apply_discovery_range(args.discovery_range)
    check_ros_environment()
    options, given = options_from_args(args)
    out = None if args.resume else (args.out or default_out(options))
    try:
        check_no_other_run()  # before the run directory is touched: a refused run leaves nothing behind
        run_dir, options, bag_path = prepare_run_dir(out, args.resume, options, given)
    except TrainError as error:
        raise CliError(str(error)) from None
    print(f"run {run_dir}: {options.env}, {options.method}, labeling {options.labeling}, "
          f"{options.iterations} iterations, seed {options.seed}", file=sys.stderr)
    stop = threading.Event()
    install_stop_handlers(stop)
    bar = ProgressBar(options.iterations, completed_iterations(run_dir))
    signal.signal(signal.SIGCONT, lambda signum, frame: bar.unpause())  # after Ctrl-Z / fg: no hours-long ETA
    route_logs_around(bar, verbose=args.verbose)
    try:
        result = train(options, run_dir, bag_path, resume=args.resume is not None, progress=bar, stop=stop)
    except TrainError as error:
        raise CliError(str(error)) from None
    finally:
        bar.close()
    state = "interrupted" if result.interrupted else "done"
    print(f"{state} after iteration {result.completed_iterations}: bag {result.bag}, "
          f"checkpoint {run_dir / 'checkpoint'}")
    if result.coverage is not None:
        # The progress line of the last iteration comes before that iteration's coverage measurement.
        print(f"coverage {result.coverage[1]:.3f} at iteration {result.coverage[0]} (its last measurement)")
    for figure in result.figures:
        print(f"figure {figure}")
    if result.interrupted:
        print(f"continue with: goid train --resume {run_dir}")
    return 130 if result.interrupted else 0


def launch_options(args: argparse.Namespace) -> tuple[TrainOptions, dict, Path | None]:
    """`goid launch`'s options, the values given explicitly, and the new run's directory (None on --resume)."""
    options, given = options_from_args(args)
    if args.sim_nodes < 1:
        raise CliError(f"--sim-nodes {args.sim_nodes} must be at least 1")
    options = TrainOptions(**{**options.__dict__, "sim_nodes": args.sim_nodes})
    return options, given, None if args.resume else (args.out or default_out(options))


def cmd_launch(args: argparse.Namespace) -> int:
    """Every node as its own OS process, shut down together."""
    from goid_curriculum.runs.launch import launch

    apply_discovery_range(args.discovery_range)
    check_ros_environment()
    options, given, out = launch_options(args)
    try:
        return launch(options, out, args.resume, given)
    except TrainError as error:
        raise CliError(str(error)) from None


def params_yaml(env: str, method: str = "perturbation", labeling: str = "training", seed: int = 0,
                iterations: int = 500) -> str:
    """config/<env>.yaml's text: a header saying how to use it, then the graph's params document."""
    import yaml

    from goid_curriculum.runs.train import experiment_params

    document = experiment_params(env, method, labeling, seed, iterations)
    return (f"# {env}: the paper's experiment (appendix A), made by `goid params --env {env}`.\n"
            f"# `ros2 launch goid_curriculum goid_launch.py env:={env}` reads it; so does any node with\n"
            f"# `--ros-args --params-file config/{env}.yaml`. Keys are fully qualified node names.\n"
            + yaml.safe_dump(document, sort_keys=False))


def cmd_params(args: argparse.Namespace) -> int:
    """Print the graph's params file for one experiment."""
    try:
        sys.stdout.write(params_yaml(args.env, args.method, args.labeling, args.seed, args.iterations))
    except TrainError as error:
        raise CliError(str(error)) from None
    return 0


# The launch arguments `goid prepare-launch` takes besides OUT and --resume (launch/goid_launch.py passes them).
PREPARED_FIELDS = ("env", "method", "labeling", "seed", "iterations")


def cmd_prepare_launch(args: argparse.Namespace) -> int:
    """What the ROS 2 launch file runs: prepare its run directory, print where things are as one JSON line.

    The launch file runs in ROS 2's own Python, which need not have this project's dependencies, so it
    asks the installed `goid` (the nodes' Python) instead of importing the package. With --hold the
    directory stays locked until standard input closes: the launch process holds the pipe as long as it
    lives, so the run directory is in use for exactly as long as the launch.
    """
    from goid_curriculum.runs.launch import prepare_launch_run

    given = {name: getattr(args, name) for name in PREPARED_FIELDS}
    try:
        run_dir, params_file, bag_path, resumed = prepare_launch_run(args.out, args.resume, **given)
    except TrainError as error:
        raise CliError(str(error)) from None
    print(json.dumps({"run_dir": str(run_dir), "params_file": str(params_file), "bag": str(bag_path),
                      "resumed": resumed}), flush=True)
    if args.hold:
        for signum in (signal.SIGINT, signal.SIGTERM):  # the terminal's Ctrl-C stops the nodes, not this lock
            signal.signal(signum, signal.SIG_IGN)
        sys.stdin.read()
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """The paper's figures from bags alone."""
    from goid_curriculum.bag.reader import BagError
    from goid_curriculum.runs.run_data import write_figures

    for path in args.bags:
        if not path.exists():
            raise CliError(f"{path} does not exist; give a run directory (bags/NAME) or a bag")
    out = checked_output_dir(args.out or (args.bags[0] / "figures" if len(args.bags) == 1 else Path("figures")),
                             "--out")
    try:
        written = write_figures(args.bags, out, iterations=args.iterations)
        if args.policy_iterations:
            from goid_curriculum.runs.evaluation import success_maps

            if args.rollouts < 1:
                raise CliError(f"--rollouts {args.rollouts} must be at least 1")
            for run in args.bags:
                written.append(success_maps(run, args.policy_iterations, out / f"success_{run.name}.png",
                                            rollouts=args.rollouts))
    except (BagError, ValueError) as error:
        raise CliError(str(error).splitlines()[0]) from None
    except OSError as error:
        raise CliError(f"--out {out}: {error.strerror or error}") from None
    for path in written:
        print(path)
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    """Coverage of a policy logged in a bag."""
    from goid_curriculum.bag.reader import BagError
    from goid_curriculum.runs.evaluation import evaluate_logged_policy

    if not args.bag.exists():
        raise CliError(f"{args.bag} does not exist; give a run directory (bags/NAME) or a bag")
    if args.rollouts < 1:
        raise CliError(f"--rollouts {args.rollouts} must be at least 1")
    if args.figure is not None:
        checked_output_file(args.figure, "--figure", suffixes=(".png", ".pdf", ".svg"))
    start = time.perf_counter()
    try:
        result = evaluate_logged_policy(args.bag, args.iteration, rollouts=args.rollouts, seed=args.seed,
                                        env=args.env, figure=args.figure)
    except (BagError, ValueError) as error:
        raise CliError(str(error).splitlines()[0]) from None
    except OSError as error:
        raise CliError(f"--figure {args.figure}: {error.strerror or error}") from None
    print(f"{result.env}: policy version {result.version} (iteration {result.iteration}) coverage "
          f"{result.coverage:.3f} over {result.grid_size} goals x {args.rollouts} rollouts "
          f"in {time.perf_counter() - start:.1f} s")
    if result.figure:
        print(f"figure {result.figure}")
    return 0


def register(subparsers) -> None:
    """Add train, launch, plot and eval to `goid`."""
    train = subparsers.add_parser("train", help="train with the whole graph in this process",
                                  description="Run curriculum, sim, learner and recorder nodes in one "
                                              "process on LOCALHOST DDS; writes a bag, a checkpoint and figures.")
    add_run_options(train)
    add_discovery_option(train)
    train.add_argument("--verbose", action="store_true", help="print the nodes' INFO log lines too")
    train.set_defaults(func=cmd_train)

    launch = subparsers.add_parser("launch", help="train with every node as its own process",
                                   description="Start curriculum, K sim, learner and recorder processes "
                                               "(as `ros2 launch` would) and stop them together.")
    add_run_options(launch)
    add_discovery_option(launch)
    launch.add_argument("--sim-nodes", type=int, default=1, help="sim node processes (default 1)")
    launch.set_defaults(func=cmd_launch)

    plot = subparsers.add_parser("plot", help="draw the paper's figures from bags",
                                 description="Goal evolution (Figs. 1, 2, 4) per run and coverage against "
                                             "iterations and samples (Fig. 3), runs of a method averaged.")
    plot.add_argument("bags", nargs="+", type=Path, metavar="RUN_OR_BAG")
    plot.add_argument("--out", type=Path, help="figure directory (default RUN/figures for one run)")
    plot.add_argument("--iterations", type=int, nargs="+", help="iterations for the goal panels")
    plot.add_argument("--policy-iterations", type=int, nargs="+", metavar="I",
                      help="also the logged policy's success per goal over the maze after these iterations "
                           "(rollouts in MuJoCo, like goid eval), one panel each")
    plot.add_argument("--rollouts", type=int, default=3, help="rollouts per goal for --policy-iterations")
    plot.set_defaults(func=cmd_plot)

    evaluate = subparsers.add_parser("eval", help="coverage of a policy logged in a bag",
                                     description="Rebuild the policy of /learner/policy at an iteration "
                                                 "and measure its coverage on the env's grid.")
    evaluate.add_argument("bag", type=Path, metavar="RUN_OR_BAG")
    evaluate.add_argument("--iteration", type=int, help="outer iteration (default: the last logged)")
    evaluate.add_argument("--rollouts", type=int, default=3, help="rollouts per grid goal (default 3)")
    evaluate.add_argument("--seed", type=int, default=0)
    evaluate.add_argument("--env", choices=ENVS, help="override the env recorded in the bag")
    evaluate.add_argument("--figure", type=Path, help="also draw the coverage map to this PNG")
    evaluate.set_defaults(func=cmd_eval)

    params = subparsers.add_parser("params", help="the graph's ROS params file for an experiment",
                                   description="Print the params file (YAML, every node's parameters) of a "
                                               "paper-budget run, as config/<env>.yaml holds it: for "
                                               "`ros2 launch` or `<node> --ros-args --params-file`.")
    params.add_argument("--env", default="point_mass_multipath", metavar="ENV", help=f"task: {', '.join(ENVS)}")
    params.add_argument("--method", default="perturbation", metavar="METHOD", help=f"{', '.join(METHODS)}")
    params.add_argument("--labeling", default="training", metavar="LABELING", help=f"{' or '.join(LABELINGS)}")
    params.add_argument("--seed", type=int, default=0)
    params.add_argument("--iterations", type=int, default=500)
    params.set_defaults(func=cmd_params)

    prepare = subparsers.add_parser(
        "prepare-launch", help="prepare a run directory for `ros2 launch` (the launch file runs this)",
        description="Prepare OUT as `ros2 launch goid_curriculum goid_launch.py` starts it: run.json, params.yaml "
                    "and the next bag, a new run or the one OUT holds; prints run_dir, params_file, bag and "
                    "resumed as one JSON line. Arguments as the launch file's (empty: not given).")
    prepare.add_argument("out", metavar="OUT", help="run directory")
    prepare.add_argument("--resume", default="auto", metavar="auto|true|false",
                         help="auto (default): continue OUT if it holds a run; true: continue it; false: a new run")
    for name in PREPARED_FIELDS:
        prepare.add_argument(f"--{name}", default="", help="as the launch argument (default: not given)")
    prepare.add_argument("--hold", action="store_true",
                         help="keep OUT locked until standard input closes (what the launch process does)")
    prepare.set_defaults(func=cmd_prepare_launch)
