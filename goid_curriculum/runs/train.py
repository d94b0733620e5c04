"""`goid train`: the whole graph (curriculum, sim, learner, recorder) in one process.

A run directory holds everything a run leaves:

    bags/NAME/
      run.json            the options, so `--resume bags/NAME` needs nothing else
      bag/                the rosbag2 MCAP bag of every topic (one more bag_<k>/ per resumed session)
      checkpoint/         the learner's and the curriculum's state after the last complete iteration
      figures/            the paper's figures, drawn from the bags at the end
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import Field, asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from goid_curriculum.common.tasks import MAX_NUM_ENVS, TASKS, logged_task_name, make_task
from goid_curriculum.curriculum.curriculum import LABELINGS, MAX_GOALS_PER_REQUEST
from goid_curriculum.curriculum.generators import GENERATORS
from goid_curriculum.runs.presets import PRESETS, preset_parameters
from goid_curriculum.runs.run_data import load_run, logged_env, write_run_figures
from goid_curriculum.runs.run_dir import RUN_FILE, bag_name
from learner_node import VALUE_BASELINES

# The registries' names (tasks, generators, labelings), in their order.
ENVS = tuple(TASKS)
METHODS = tuple(GENERATORS)


class TrainError(ValueError):
    """Options or a run directory that cannot be used; the message names the bad value."""


@dataclass(frozen=True)
class TrainOptions:
    """Everything that defines a run; stored in run.json."""

    env: str = "point_mass_multipath"
    method: str = "perturbation"
    labeling: str = "training"
    iterations: int = 20
    seed: int = 0
    updates_per_iteration: int = 5
    samples_per_update: int = 0  # 0: the env's paper value (20,000 point mass, 100,000 ant)
    num_goid: int = 200
    num_easy: int = 100
    num_envs: int = 0  # 0: the sim node's default
    coverage_every: int = 5
    coverage_rollouts: int = 3
    sim_nodes: int = 1
    threads: int = 0  # CPU threads of each sim (its env shards) and of the learner's policy step; 0: every core
    value_baseline: str = "mlp"  # the learner's critic: mlp or linear (rllab's LinearFeatureBaseline)
    preset: str = "paper"  # a whole configuration (runs/presets.py), under the params below
    params: tuple[str, ...] = ()  # NODE.NAME=VALUE overrides of any other node parameter (`--param`)

    def check(self) -> TrainOptions:
        """Raise TrainError naming the first bad value."""
        for name, value, allowed in (("env", self.env, ENVS), ("method", self.method, METHODS),
                                     ("labeling", self.labeling, LABELINGS),
                                     ("value-baseline", self.value_baseline, VALUE_BASELINES),
                                     ("preset", self.preset, tuple(PRESETS))):
            if value not in allowed:
                raise TrainError(f"--{name} {value!r} is unknown; choose one of {', '.join(allowed)}")
        for name in ("iterations", "updates_per_iteration", "coverage_every", "coverage_rollouts", "sim_nodes"):
            if getattr(self, name) < 1:
                raise TrainError(f"--{name.replace('_', '-')} {getattr(self, name)} must be at least 1")
        for name in ("samples_per_update", "num_envs", "num_goid", "num_easy", "seed", "threads"):
            if getattr(self, name) < 0:
                raise TrainError(f"--{name.replace('_', '-')} {getattr(self, name)} must not be negative")
        if self.num_goid + self.num_easy < 1:
            raise TrainError("--num-goid and --num-easy are both 0; ask for at least one goal")
        if self.num_goid + self.num_easy > MAX_GOALS_PER_REQUEST:
            raise TrainError(f"--num-goid {self.num_goid} + --num-easy {self.num_easy} is more than the "
                             f"{MAX_GOALS_PER_REQUEST:,} goals a request may ask for")
        if self.num_envs > MAX_NUM_ENVS:
            raise TrainError(f"--num-envs {self.num_envs} is more than a sim node steps ({MAX_NUM_ENVS:,})")
        curriculum = {**preset_parameters(self.preset).get("curriculum", {}), **parameter_overrides(self)["curriculum"]}
        if self.method == "uniform" and curriculum.get("uniform_feasible_only", True):
            from goid_curriculum.curriculum_node import check_uniform_feasible
            from goid_curriculum.ros.parameters import ParameterError

            try:  # before any run directory is made
                check_uniform_feasible(make_task(self.env), "uniform", True)
            except ParameterError as error:
                raise TrainError(f"--method uniform on {self.env}: {str(error).split(': ', 1)[1]} "
                                 "(--param curriculum.uniform_feasible_only=false)") from None
        return self


RESUME_OPTIONS = ("iterations", "threads")  # what `--resume` may change
PARAM_NODES = ("curriculum", "learner", "sim")  # the nodes `--param NODE.NAME=VALUE` may address
# The option to use instead, for the parameters goid train sets itself (node_parameters says which those are).
OWN_OPTION_OF = {"env": "--env", "generator": "--method", "labeling": "--labeling", "seed": "--seed",
                 "iterations": "--iterations", "updates_per_iteration": "--updates-per-iteration",
                 "samples_per_update": "--samples-per-update", "num_goid": "--num-goid", "num_easy": "--num-easy",
                 "num_envs": "--num-envs", "nthread": "--threads", "policy_threads": "--threads",
                 "coverage_every": "--coverage-every", "coverage_rollouts": "--coverage-rollouts",
                 "value_baseline": "--value-baseline", "resume": "--resume", "checkpoint_dir": "--out",
                 "sim_namespace": "--sim-nodes", "sim_namespaces": "--sim-nodes"}
TYPE_WORDS = {"integer": "an integer", "double": "a number", "bool": "true or false", "string": "a text"}


def node_parameter_fields(node: str) -> dict[str, Field]:
    """The declared parameters of one node of the graph, by name."""
    if node == "curriculum":
        from goid_curriculum.curriculum_node import CurriculumParameters as parameters
    elif node == "learner":
        from learner_node.node import LearnerParameters as parameters
    else:
        from sim_node.node import SimParameters as parameters
    return {f.name: f for f in fields(parameters)}


def parse_param(text: str) -> tuple[str, str, Any]:
    """`NODE.NAME=VALUE` as (node, name, value), the value read and checked as a `-p name:=value` would be."""
    from goid_curriculum.ros.arguments import parse_value
    from goid_curriculum.ros.parameters import ParameterError, check_wire_range, coerce, type_of

    where, equals, raw = text.partition("=")
    node, dot, name = where.strip().partition(".")
    if not equals or not dot or not name:
        raise TrainError(f"--param {text!r} is not NODE.NAME=VALUE (e.g. curriculum.max_size=60)")
    if node not in PARAM_NODES:
        raise TrainError(f"--param {text!r}: node {node!r} is unknown; choose one of {', '.join(PARAM_NODES)}")
    declared = node_parameter_fields(node)
    if name not in declared:
        raise TrainError(f"--param {text!r}: {node} has no parameter {name!r}; `{node}_node --help` lists them")
    own = node_parameters(TrainOptions(threads=1, num_envs=1), Path(), resume=False)[node]
    if name in own:
        raise TrainError(f"--param {text!r}: goid train sets {node}.{name} itself; use "
                         f"{OWN_OPTION_OF.get(name, 'its own options')}")
    field = declared[name]
    expected = type_of(field.default)
    try:
        value = coerce(parse_value(raw), expected, name, "--param")
    except ParameterError:
        wanted = TYPE_WORDS.get(expected.value, "a list")
        raise TrainError(f"--param {text!r}: {node}.{name} takes {wanted}, not {raw.strip()!r}") from None
    try:
        check_wire_range(value, f"{node}.{name}", "--param")
    except ParameterError as error:
        raise TrainError(f"--param {text!r}: {error}") from None
    verdict = field.metadata["validator"](value) if field.metadata.get("validator") else True
    if verdict is False or isinstance(verdict, str):
        raise TrainError(f"--param {text!r}: {node}.{name} {verdict or 'is out of range'}")
    return node, name, value


def parameter_overrides(options: TrainOptions) -> dict[str, dict[str, Any]]:
    """The checked `--param` overrides of each node; a name given twice keeps the last."""
    overrides: dict[str, dict[str, Any]] = {node: {} for node in PARAM_NODES}
    for text in options.params:
        node, name, value = parse_param(text)
        overrides[node][name] = value
    return overrides


def sim_namespaces(count: int) -> list[str]:
    """`/sim` for one sim node, `/sim_0` … `/sim_{k-1}` for several."""
    return ["/sim"] if count == 1 else [f"/sim_{i}" for i in range(count)]


def node_parameters(options: TrainOptions, run_dir: Path, resume: bool) -> dict[str, dict[str, Any]]:
    """Parameter overrides for each node of the graph, from the run's options."""
    namespaces = sim_namespaces(options.sim_nodes)
    curriculum = {
        "env": options.env, "generator": options.method, "labeling": options.labeling,
        "seed": options.seed, "coverage_every": options.coverage_every,
        "coverage_rollouts": options.coverage_rollouts, "sim_namespace": namespaces[0],
        "sim_namespaces": list(namespaces),  # evaluation goes on while any sim is alive (a copy: no YAML alias)
        "checkpoint_dir": str(run_dir / "checkpoint"),  # the learner's: the only place it may write
    }
    sim = {"env": options.env, "seed": options.seed}
    if options.num_envs:
        sim["num_envs"] = options.num_envs
    if options.threads:
        sim["nthread"] = options.threads
    learner = {
        "env": options.env, "iterations": options.iterations, "seed": options.seed,
        "updates_per_iteration": options.updates_per_iteration,
        "samples_per_update": options.samples_per_update, "num_goid": options.num_goid,
        "num_easy": options.num_easy, "sim_namespaces": list(namespaces),
        "checkpoint_dir": str(run_dir / "checkpoint"), "resume": resume,
        "value_baseline": options.value_baseline,
    }
    if options.threads:
        learner["policy_threads"] = options.threads
    preset = preset_parameters(options.preset)
    curriculum.update(preset.get("curriculum", {}))
    sim.update(preset.get("sim", {}))
    learner.update(preset.get("learner", {}))
    overrides = parameter_overrides(options)
    curriculum.update(overrides["curriculum"])
    sim.update(overrides["sim"])
    learner.update(overrides["learner"])
    return {"curriculum": curriculum, "sim": sim, "learner": learner}


def params_document(options: TrainOptions, run_dir: Path, resume: bool, bag_path: Path) -> dict[str, Any]:
    """One ROS params file for the whole graph, keyed by each node's fully qualified name.

    The graph's one spec: `goid launch` writes it as RUN/params.yaml, `config/<env>.yaml` is it for the
    paper's runs (`goid params --env ENV`), and the ROS 2 launch file starts the nodes with that file.
    """
    params = node_parameters(options, run_dir, resume)
    document: dict[str, Any] = {
        "/curriculum": {"ros__parameters": params["curriculum"]},
        "/learner": {"ros__parameters": params["learner"]},
        "/recorder": {"ros__parameters": {"output": str(bag_path)}},
    }
    for namespace in sim_namespaces(options.sim_nodes):
        document[f"{namespace}/sim_node"] = {"ros__parameters": dict(params["sim"])}  # copies: no YAML aliases
    return document


def experiment_params(env: str, method: str = "perturbation", labeling: str = "training", seed: int = 0,
                      iterations: int = 500) -> dict[str, Any]:
    """The params document of a paper-budget run of `env`, writing under bags/<env>/ (config/<env>.yaml)."""
    options = TrainOptions(env=env, method=method, labeling=labeling, seed=seed, iterations=iterations).check()
    run_dir = Path("bags") / env
    return params_document(options, run_dir, resume=False, bag_path=run_dir / "bag")


def env_revision(env: str) -> int | None:
    """The revision of a registered task (None for a name the registry lacks; check() names it)."""
    return make_task(env).revision if env in ENVS else None


def resumed_env(run_dir: Path, stored: dict[str, Any]) -> str:
    """The task a stored run trained on: its env at the revision it ran, renamed where the name moved on.

    run.json records `env_revision`; older ones do not, and then the run's bag says which revision ran.
    """
    revision = stored.get("env_revision")
    if revision is None:
        return logged_env(run_dir) or str(stored["env"])
    return logged_task_name(str(stored["env"]), revision)


def stored_options(run_dir: Path) -> dict[str, Any]:
    """run.json of a run as TrainOptions fields, each checked for its type; TrainError naming the bad one."""
    run_file = run_dir / RUN_FILE
    if not run_file.is_file():
        raise TrainError(f"--resume {run_dir}: no {RUN_FILE} there; give the directory a run wrote")
    try:
        stored = json.loads(run_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise TrainError(f"--resume {run_dir}: {run_file} is not readable JSON ({error})") from None
    if not isinstance(stored, dict):
        raise TrainError(f"--resume {run_dir}: {run_file} holds a {type(stored).__name__}, not the run's options")
    stored.setdefault("value_baseline", "mlp")  # runs from before the option had the MLP critic
    stored.setdefault("preset", "paper")  # runs from before presets had the paper's configuration
    params = stored.get("params", ())
    if not isinstance(params, (list, tuple)) or not all(isinstance(p, str) for p in params):
        raise TrainError(f"--resume {run_dir}: {run_file} field params is not a list of NODE.NAME=VALUE texts")
    stored["params"] = tuple(params)
    for option in fields(TrainOptions):
        if option.name in stored and option.name != "params":
            wanted = type(option.default)
            value = stored[option.name]
            if not isinstance(value, wanted) or (wanted is int and isinstance(value, bool)):
                kind = {int: "an integer", str: "a text"}.get(wanted, wanted.__name__)
                raise TrainError(f"--resume {run_dir}: {run_file} field {option.name} is {value!r}, not {kind}")
    if "env" in stored:
        stored["env"] = resumed_env(run_dir, stored)
    known = {f.name for f in fields(TrainOptions)}
    return {k: v for k, v in stored.items() if k in known}


def check_resumable(run_dir: Path, options: TrainOptions) -> None:
    """The run's last complete checkpoint reads and fits its run.json: TrainError naming the file otherwise.

    Everything a resume would load is checked here, before any node starts: the manifest and its
    checksums, the learner's files, the policy's dimensions against the env, the critic, and the
    curriculum's file against the run's method and labeling.
    """
    from goid_curriculum.curriculum.curriculum import (
        CurriculumInputError,
        read_checkpoint,
        stored_config_and_space,
    )
    from learner_node.checkpoint import CheckpointError, latest_checkpoint, read_learner_files

    checkpoint_dir = run_dir / "checkpoint"
    if not checkpoint_dir.is_dir():
        raise TrainError(f"--resume {run_dir}: no checkpoint/ yet (the run ended before iteration 1)")
    try:
        directory = latest_checkpoint(checkpoint_dir)
        if directory is None:
            raise TrainError(f"--resume {run_dir}: no complete checkpoint in {checkpoint_dir} (no manifest.json); "
                             f"start the run again with --out")
        meta, _tensors = read_learner_files(directory)
    except CheckpointError as error:
        raise TrainError(f"--resume {run_dir}: {error}") from None
    task = make_task(options.env)
    where = directory / "learner.json"
    dims = (meta.get("obs_dim"), meta.get("act_dim"))
    if dims != (task.obs_dim, task.act_dim):
        raise TrainError(f"--resume {run_dir}: {where} holds a policy for obs_dim {dims[0]}, act_dim {dims[1]}; "
                         f"{options.env} (run.json's env) needs {task.obs_dim}, {task.act_dim}")
    critic = meta.get("value_baseline", "mlp")
    if critic != options.value_baseline:
        raise TrainError(f"--resume {run_dir}: {where} holds a {critic} critic, run.json says value_baseline "
                         f"{options.value_baseline}")
    curriculum_file = directory / "curriculum.safetensors"
    if not curriculum_file.is_file():
        raise TrainError(f"--resume {run_dir}: {curriculum_file} is missing")
    try:
        config, space = stored_config_and_space(read_checkpoint(str(curriculum_file))[1])
    except CurriculumInputError as error:
        raise TrainError(f"--resume {run_dir}: {curriculum_file}: {error}") from None
    for name, stored, wanted in (("method", config.generator, options.method),
                                 ("labeling", config.labeling, options.labeling)):
        if stored != wanted:
            raise TrainError(f"--resume {run_dir}: {curriculum_file} is a {name} {stored!r} curriculum, run.json "
                             f"says {name} {wanted!r}")
    if len(space.low) != task.goal_dim:
        raise TrainError(f"--resume {run_dir}: {curriculum_file} has {len(space.low)}-dimensional goals, "
                         f"{options.env} has {task.goal_dim}")


_LOCKS: dict[Path, Any] = {}  # run directory -> its open lock file, held until the process ends
LOCK_FILE = ".lock"


def lock_run_dir(run_dir: Path) -> None:
    """Keep other processes off a run directory while this one uses it (an flock the kernel drops at exit).

    A lock left by a process that died is free again at once; TrainError names a live holder.
    """
    import fcntl

    key = run_dir.resolve()
    if key in _LOCKS:
        return
    path = run_dir / LOCK_FILE
    try:
        handle = open(path, "a+")
    except OSError as error:
        raise TrainError(f"{run_dir}: cannot open its lock file {path} ({error.strerror or error})") from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise TrainError(f"{run_dir} is in use by {holder}; wait for it to end, or stop it first") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"process {os.getpid()} ({' '.join(sys.argv[:2]) or 'python'})\n")
    handle.flush()
    _LOCKS[key] = handle


def unlock_run_dir(run_dir: Path) -> None:
    """Let the run directory go (the process's exit does it too)."""
    handle = _LOCKS.pop(run_dir.resolve(), None)
    if handle is not None:
        handle.close()


def prepare_run_dir(out: Path | None, resume: Path | None, options: TrainOptions,
                    overrides: dict[str, Any]) -> tuple[Path, TrainOptions, Path]:
    """Create or reopen (and lock) the run directory; returns (run_dir, options, new bag path).

    A resume is checked whole first (`check_resumable`): every problem is one TrainError line.
    """
    if resume is not None:
        run_dir = Path(resume)
        if not run_dir.is_dir():
            raise TrainError(f"--resume {run_dir}: no such directory; give the directory a run wrote")
        try:
            options = TrainOptions(**stored_options(run_dir))
        except TypeError as error:
            raise TrainError(f"--resume {run_dir}: {run_dir / RUN_FILE} does not hold a run's options ({error})"
                             ) from None
        # Only the budget and the machine's threads may change on resume; the rest defines the run.
        try:
            options = replace(options, **{k: v for k, v in overrides.items() if k in RESUME_OPTIONS}).check()
        except TrainError as error:
            raise TrainError(f"--resume {run_dir}: {run_dir / RUN_FILE}: {error}") from None
        lock_run_dir(run_dir)
        check_resumable(run_dir, options)
    else:
        run_dir = Path(out)
        if run_dir.exists() and not run_dir.is_dir():
            raise TrainError(f"--out {run_dir} is a file; give a new directory")
        if run_dir.exists() and any(run_dir.iterdir()):
            raise TrainError(f"--out {run_dir} already holds a run; use --resume {run_dir} or a new --out")
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise TrainError(f"--out {run_dir}: cannot create it ({error.strerror or error})") from None
        lock_run_dir(run_dir)
    try:
        record = {**asdict(options), "env_revision": env_revision(options.env)}
        (run_dir / RUN_FILE).write_text(json.dumps(record, indent=2) + "\n")
    except OSError as error:
        raise TrainError(f"--out {run_dir}: cannot write {RUN_FILE} ({error.strerror or error})") from None
    session = 0
    while (run_dir / bag_name(session)).exists():
        session += 1
    return run_dir, options, run_dir / bag_name(session)


def default_discovery_env() -> None:
    """`goid train` needs no setup: LOCALHOST discovery unless the user chose otherwise.

    LOCALHOST is Jazzy's: no multicast, localhost as the only peer (goid_curriculum.ros.config);
    `--discovery-range`, ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_STATIC_PEERS or CYCLONEDDS_URI widen it.
    """
    # An empty variable is no choice, as for rcl.
    if not any(os.environ.get(k, "").strip() for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY",
                                                       "CYCLONEDDS_URI", "ROS_STATIC_PEERS")):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


RUN_NODES = ("/recorder", "/curriculum", "/learner")  # every run's graph has them, whatever its sims
DISCOVERY_SETTLE_S = 1.0  # long enough for a new participant on loopback to see the ones already there


def check_no_other_run(settle_s: float = DISCOVERY_SETTLE_S, keep_context: bool = True) -> None:
    """TrainError in one line when this domain already holds another run's graph, before anything is made.

    Two runs on one ROS_DOMAIN_ID would take each other's reports and checkpoint calls, and each bag
    would record both; a run's graph is its own, so the second refuses to start and names the first.
    """
    from goid_curriculum import ros

    default_discovery_env()
    ros.init([], install_signal_handlers=False)
    context = ros.get_context()
    try:
        time.sleep(max(0.0, settle_s))
        own = {node.get_fully_qualified_name() for node in context.nodes}
        present = {namespace.rstrip("/") + "/" + name for namespace, name, _info in context.discovered_nodes()}
        taken = sorted(name for name in present - own if name in RUN_NODES or name.startswith("/sim"))
    finally:
        if not keep_context:
            ros.shutdown()
    if taken:
        raise TrainError(f"ROS_DOMAIN_ID {context.domain_id} already holds a run's graph ({', '.join(taken)}); "
                         f"start this run with another ROS_DOMAIN_ID (export ROS_DOMAIN_ID=N, 1 to 101), "
                         f"or stop that run first")


@dataclass
class TrainResult:
    """What a finished or interrupted run left."""

    run_dir: Path
    bag: Path
    completed_iterations: int
    interrupted: bool
    figures: list[Path]
    coverage: tuple[int, float] | None = None  # (iteration, coverage) of the last measurement in the bags


def train(options: TrainOptions, run_dir: Path, bag_path: Path, resume: bool,
          progress: Callable[[dict[str, Any]], None] | None = None,
          stop: threading.Event | None = None) -> TrainResult:
    """Run the graph in this process until the iterations are done or `stop` is set."""
    from goid_curriculum import ros
    from goid_curriculum.bag.recorder import Recorder
    from goid_curriculum.curriculum_node import CurriculumNode
    from learner_node.node import LearnerNode
    from learner_node.training import LearnerError
    from sim_node.node import SimNode

    default_discovery_env()
    params = node_parameters(options, run_dir, resume)
    ros.init([], install_signal_handlers=False)
    nodes = []
    failure = ""
    recorder = None
    executor = ros.MultiThreadedExecutor(num_threads=4 + options.sim_nodes)
    interrupted = False
    completed = 0
    try:
        recorder_node = ros.Node("recorder")
        nodes.append(recorder_node)
        recorder = Recorder(recorder_node, bag_path)
        recorder.start()
        nodes.append(CurriculumNode(parameter_overrides=params["curriculum"]))
        for namespace in sim_namespaces(options.sim_nodes):
            nodes.append(SimNode(namespace=namespace, parameter_overrides=params["sim"]))
        learner = LearnerNode(parameter_overrides=params["learner"])
        nodes.append(learner)
        for node in nodes:
            executor.add_node(node)
        threading.Thread(target=executor.spin, name="goid-executor", daemon=True).start()
        # Let the recorder discover the graph's topics before the first message flows.
        time.sleep(1.0)
        completed = learner.run(progress=progress, stop=stop)
        interrupted = bool(stop is not None and stop.is_set())
    except KeyboardInterrupt:
        interrupted = True
    except (ros.ParameterError, ValueError) as error:  # a node refused its parameters
        failure = str(error)
    except LearnerError as error:
        failure = f"the learner stopped: {error}"
    finally:
        if recorder is not None:
            # Give latched topics and the last stats a moment to reach the recorder.
            time.sleep(0.5)
            recorder.stop()
        executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        ros.shutdown()
    if failure:
        raise TrainError(f"{failure} (the bag is in {bag_path})")
    figures, coverage = [], None
    try:
        run = load_run(run_dir)
        coverage = run.last_coverage()
        figures = write_run_figures([run], run_dir / "figures")
    except ValueError:
        pass  # nothing to draw yet
    return TrainResult(run_dir=run_dir, bag=bag_path, completed_iterations=completed,
                       interrupted=interrupted, figures=figures, coverage=coverage)
