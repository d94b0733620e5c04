"""The repository's shape: it stands alone, and its imports go one way (docs/design.md §7).

Both checks read the source (ast, text), so they fail on the line that breaks the rule.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP_DIRS = {".git", ".venv", ".venv-ros", "bags", "build", "install", "log", "__pycache__", ".pytest_cache",
             ".ruff_cache", ".hypothesis"}
TEXT_SUFFIXES = {".py", ".md", ".txt", ".toml", ".cfg", ".yaml", ".yml", ".xml", ".json", ".sh", ".msg", ".srv",
                 ".rviz", ""}


def repository_files(suffixes: set[str]) -> list[Path]:
    """Files of the repository (tracked, or new and not ignored; no venv, caches or run outputs) by suffix."""
    try:
        listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                                capture_output=True, text=True, check=True).stdout.splitlines()
        paths = [ROOT / name for name in listed]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: walk it, skipping the usual outputs
        paths = [path for path in ROOT.rglob("*")
                 if not any(part in SKIP_DIRS or part.endswith(".egg-info") for part in path.relative_to(ROOT).parts)]
    return [path for path in paths if path.is_file() and path.suffix in suffixes]


# A path that leaves the checkout: the team's reference shelf beside it, or an absolute machine path.
OUTSIDE = re.compile(r"\.\./shared\b|(?<!design\.md )(?<![\w/])DESIGN §|/work/|"
                     r"(?<![\w./-])shared/(DESIGN|STYLE|ros2-wire|paper|data)\b|\b(DESIGN|STYLE)\.md\b|ros2-wire\.md")


def test_no_file_reads_or_links_a_path_outside_the_repository():
    hits = []
    for path in repository_files(TEXT_SUFFIXES):
        if path == Path(__file__).resolve():  # the patterns themselves
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()[:100]}")
    assert not hits, "paths outside the repository:\n" + "\n".join(hits)


def test_outside_path_pattern_catches_what_it_should():
    shelf = "shared"  # spelled apart, so this file holds no outside path itself
    bad_lines = (f"see ../{shelf}/DESIGN.md", f'Path("/work/{shelf}/data/x")', "ros2-wire.md", "DESIGN.md §3",
                 "see DESIGN §5")
    for bad in bad_lines:
        assert OUTSIDE.search(bad), bad
    for good in ("docs/design.md §3", "tests/data/ros2-bags/talker", "shared_typestore()", "share/goid_interfaces"):
        assert not OUTSIDE.search(good), good


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Every module a file imports (absolute names; relative imports resolved), at any depth of the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


def project_files() -> dict[str, Path]:
    files = {}
    for top in ("goid_curriculum", "sim_node", "learner_node", "policy_node"):
        for path in (ROOT / top).rglob("*.py"):
            files[module_name(path)] = path
    return files


def project_modules() -> dict[str, set[str]]:
    return {module: imports_of(path) for module, path in project_files().items()}


def module_imports(path: Path, known: set[str], root: Path = ROOT) -> set[str]:
    """The project modules a file imports, at any depth of the file (`TYPE_CHECKING` and function bodies too).

    `from a.b import c` imports the module a.b.c where there is one, else a.b; the parent packages
    Python runs before any submodule are not counted (every module of a package would import them).
    """
    tree = ast.parse(path.read_text(), filename=str(path))
    this = module_name(path, root)
    package = this if path.name == "__init__.py" else this.rpartition(".")[0]

    def deepest(name: str) -> str | None:
        parts = name.split(".")
        while parts and ".".join(parts) not in known:
            parts.pop()
        return ".".join(parts) or None

    targets: set[str | None] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets.update(deepest(alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets.update(deepest(f"{base}.{alias.name}") for alias in node.names)
    return {target for target in targets if target is not None and target != this}


def import_graph() -> dict[str, set[str]]:
    files = project_files()
    return {module: module_imports(path, set(files)) for module, path in files.items()}


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan), each sorted: every import circle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        on_stack.add(module)
        for target in sorted(graph.get(module, ())):
            if target not in index:
                visit(target)
                low[module] = min(low[module], low[target])
            elif target in on_stack:
                low[module] = min(low[module], index[target])
        if low[module] == index[module]:
            group = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                group.append(member)
                if member == module:
                    break
            if len(group) > 1:
                cycles.append(sorted(group))

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return sorted(cycles)


def test_no_import_cycles():
    graph = import_graph()
    assert "goid_curriculum.curriculum.curriculum" in graph and graph["sim_node.node"]
    cycles = import_cycles(graph)
    described = ["  " + " <-> ".join(group) + ": " + "; ".join(
        f"{module} imports {', '.join(sorted(graph[module] & set(group)))}" for module in group) for group in cycles]
    assert not cycles, "import circles:\n" + "\n".join(described)


def test_cycle_finder_finds_planted_circles():
    planted = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"f"}, "f": {"e"}, "g": {"g"}}
    assert import_cycles(planted) == [["a", "b", "c"], ["e", "f"]]
    assert import_cycles({"a": {"b"}, "b": set()}) == []


def test_submodule_import_is_not_an_import_of_its_package(tmp_path):
    source = tmp_path / "pkg" / "mod.py"
    source.parent.mkdir()
    source.write_text("from pkg import other\nfrom pkg.sub import Name\nimport pkg.sub.deep\n")
    known = {"pkg", "pkg.mod", "pkg.other", "pkg.sub", "pkg.sub.deep"}
    assert module_imports(source, known, root=tmp_path) == {"pkg.other", "pkg.sub", "pkg.sub.deep"}


def under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


# Modules whose logic is pure: no DDS runtime, no node, no CLI (a message helper like pointcloud may use
# the generated message classes, so it is not listed).
PURE = ["goid_curriculum.curriculum", "goid_curriculum.common.tasks", "goid_curriculum.common.policy",
        "goid_curriculum.common.experience", "goid_curriculum.common.cores", "goid_curriculum.common.parameter_fields",
        "goid_curriculum.common.scene", "learner_node.trpo", "learner_node.kernels", "learner_node.critic",
        "learner_node.checkpoint", "sim_node.batched_env", "sim_node.runner", "policy_node.driver"]
# The runtime's message definitions: the bag reader and the package's __init__ use them without DDS.
DEFINITIONS = ["goid_curriculum.ros.interface_packages", "goid_curriculum.ros.definitions"]
RUNTIME = ["goid_curriculum.ros", "cyclonedds"]
LIBRARY = ["goid_curriculum.ros", "goid_curriculum.bag", "goid_curriculum.common", "goid_curriculum.curriculum"]
NODES = ["sim_node.node", "learner_node.node", "policy_node.node", "goid_curriculum.curriculum_node",
         "goid_curriculum.bag.recorder_node"]
APPLICATION = ["goid_curriculum.runs", "goid_curriculum.cli"]
# Every goid package but the runtime (`from goid_curriculum import ros` names the top package too).
BESIDE_ROS = ["goid_curriculum.bag", "goid_curriculum.cli", "goid_curriculum.common", "goid_curriculum.curriculum",
              "goid_curriculum.runs", "goid_curriculum.curriculum_node", "sim_node", "learner_node", "policy_node"]


def violations(rule: str, sources: list[str], forbidden: list[str], modules: dict[str, set[str]],
               allowed: tuple[str, ...] = ()) -> list[str]:
    """`rule: module imports name` for each module under `sources` importing a name under `forbidden`.

    A module may always import inside the source it belongs to, and anything under `allowed`.
    """
    found = []
    for module, imported in sorted(modules.items()):
        if not any(under(module, source) for source in sources):
            continue
        own = [s for s in sources if under(module, s)] + list(allowed)
        for name in sorted(imported):
            if any(under(name, bad) for bad in forbidden) and not any(under(name, s) for s in own):
                found.append(f"{rule}: {module} imports {name}")
    return found


def test_imports_go_one_way():
    modules = project_modules()
    assert "sim_node.node" in modules and "goid_curriculum.common.tasks" in modules
    problems = (
        violations("sim_node -> learner_node", ["sim_node"], ["learner_node"], modules)
        + violations("learner_node -> sim_node", ["learner_node"], ["sim_node"], modules)
        + violations("training nodes -> policy_node", ["sim_node", "learner_node"], ["policy_node"], modules)
        + violations("common layer -> node or application", ["goid_curriculum.common", "goid_curriculum.curriculum"],
                     ["sim_node", "learner_node", "policy_node"] + NODES + APPLICATION, modules)
        + violations("pure core -> ROS runtime", PURE, RUNTIME + NODES + APPLICATION, modules)
        + violations("library -> application", LIBRARY, NODES + APPLICATION, modules,
                     allowed=("goid_curriculum.bag.recorder_node",))
        + violations("ros -> another goid package", ["goid_curriculum.ros"], BESIDE_ROS, modules)
        + violations("bag -> a goid package but ros", ["goid_curriculum.bag"], BESIDE_ROS, modules)
        + violations("message definitions -> DDS runtime", DEFINITIONS, RUNTIME, modules, allowed=tuple(DEFINITIONS))
        + violations("run application -> CLI", ["goid_curriculum.runs"], ["goid_curriculum.cli"], modules)
    )
    assert not problems, "\n".join(problems)


def test_package_top_holds_the_packages_and_the_curriculum_node():
    top = ROOT / "goid_curriculum"
    modules = sorted(path.name for path in top.glob("*.py"))
    packages = sorted(path.name for path in top.iterdir() if (path / "__init__.py").is_file())
    assert modules == ["__init__.py", "curriculum_node.py"]
    assert packages == ["bag", "cli", "common", "curriculum", "ros", "runs"]


def test_import_rule_finds_a_planted_violation(tmp_path):
    planted = {"sim_node.node": {"learner_node.trpo"}, "goid_curriculum.curriculum.buffers": {"goid_curriculum.ros"}}
    assert violations("x", ["sim_node"], ["learner_node"], planted) == ["x: sim_node.node imports learner_node.trpo"]
    assert violations("y", PURE, RUNTIME, planted) == [
        "y: goid_curriculum.curriculum.buffers imports goid_curriculum.ros"]


def test_runtime_and_bag_name_no_application_package():
    """The DDS runtime and the bag library take interface packages as registered, never by name."""
    hits = []
    generic = [ROOT / "goid_curriculum" / "ros", ROOT / "goid_curriculum" / "bag"]
    for path in [path for folder in generic for path in folder.rglob("*.py")]:
        tree = ast.parse(path.read_text())
        docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                      if isinstance(node, (ast.Module, ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef))
                      and node.body and isinstance(node.body[0], ast.Expr)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings \
                    and "goid_interfaces" in node.value:
                hits.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not hits, "goid_interfaces named in the generic layers: " + ", ".join(hits)


@pytest.mark.parametrize("module", ["goid_curriculum.curriculum.curriculum", "sim_node.runner", "learner_node.trpo"])
def test_pure_cores_load_without_the_dds_runtime(module):
    """Of the runtime only its package and message definitions load (the package registers goid_interfaces)."""
    allowed = ["goid_curriculum.ros"] + DEFINITIONS
    code = (f"import sys, {module}; "
            f"bad = sorted(m for m in sys.modules if m.startswith(('cyclonedds', 'goid_curriculum.ros')) "
            f"and m not in {allowed!r}); "
            "print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize("module", ["goid_curriculum.bag.reader", "goid_curriculum.runs.run_data"])
def test_reading_bags_loads_no_dds(module):
    code = (f"import sys, {module}; bad = sorted(m for m in sys.modules if m.startswith('cyclonedds')); "
            "print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout + result.stderr


def test_pip_install_brings_what_the_package_imports():
    """Every third-party module the package imports comes from a dependency in pyproject's [project]."""
    import importlib.metadata

    import tomllib

    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    declared_names = {re.split(r"[<>=!~; \[]", spec, maxsplit=1)[0].lower().replace("_", "-") for spec in declared}
    distributions = importlib.metadata.packages_distributions()
    ours = {"goid_curriculum", "sim_node", "learner_node", "policy_node"}
    missing = set()
    for imported in set().union(*project_modules().values()):
        top = imported.split(".")[0]
        if not top or top in ours or top in sys.stdlib_module_names or top == "__future__":
            continue
        names = {name.lower().replace("_", "-") for name in distributions.get(top, [top])}
        if not names & declared_names:
            missing.add(f"{top} ({', '.join(sorted(names))})")
    assert not missing, "imported but not in [project].dependencies: " + ", ".join(sorted(missing))
