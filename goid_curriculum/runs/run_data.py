"""What a run's bags say, as arrays the figures need; nothing here needs the run to be alive.

The figures are drawn from the bags alone: goals and labels from `/curriculum/labels`, coverage
maps from `/curriculum/coverage_map` (both carry an `iteration` field), the environment from the
`hardware_id` of `/curriculum/stats`, the method from its `generator` value, and environment samples
from `/learner/stats`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from goid_curriculum.bag.reader import BagError, open_bag
from goid_curriculum.common.pointcloud import cloud_to_goals
from goid_curriculum.common.tasks import logged_task_name
from goid_curriculum.runs.run_dir import RUN_FILE, run_bags

LABELS_TOPIC = "/curriculum/labels"
COVERAGE_TOPIC = "/curriculum/coverage_map"
CURRICULUM_STATS_TOPIC = "/curriculum/stats"
LEARNER_STATS_TOPIC = "/learner/stats"
POLICY_TOPIC = "/learner/policy"
SCENE_TOPIC = "/sim/scene"
MARKERS_TOPIC = "/curriculum/markers"
GOID_BUFFER_TOPIC = "/curriculum/goid_buffer"


@dataclass
class RunData:
    """One run, possibly spread over several bags (one per resumed session)."""

    name: str
    env: str = ""
    method: str = ""
    labels: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    coverage_maps: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    goid_buffers: dict[int, np.ndarray] = field(default_factory=dict)  # after each closed iteration (non-empty)
    samples_at: dict[int, float] = field(default_factory=dict)  # cumulative samples after iteration
    # /curriculum/stats per closed iteration: label counts, buffer sizes, served goals (numbers only).
    curriculum_stats: dict[int, dict[str, float]] = field(default_factory=dict)
    scene: Any = None  # the last /sim/scene MarkerArray (the maze as RViz draws it)
    goal_markers: Any = None  # the last /curriculum/markers MarkerArray (labelled goals)

    def last_coverage(self) -> tuple[int, float] | None:
        """(iteration, coverage) of the run's last coverage measurement; None before its first."""
        if not self.coverage_maps:
            return None
        series = self.coverage_series()
        return int(series.iterations[-1]), float(series.coverage[-1])

    def coverage_series(self):
        """(iterations, samples, coverage) at each iteration whose coverage was logged."""
        from goid_curriculum.runs.plots import CoverageSeries

        iterations = np.array(sorted(self.coverage_maps), dtype=float)
        coverage = np.array([float(np.mean(self.coverage_maps[int(i)][1])) for i in iterations])
        samples = np.array([self.samples_at.get(int(i), np.nan) for i in iterations])
        if len(samples) and np.any(np.isnan(samples)):
            # Older or partial bags: estimate samples from the iterations that have them.
            known = ~np.isnan(samples)
            samples = np.interp(iterations, iterations[known], samples[known]) if known.any() else iterations
        return CoverageSeries(iterations=iterations, samples=samples, coverage=coverage)


def bag_paths(path: str | Path) -> list[Path]:
    """A run directory's bags (bag, bag_1, …), or the path itself if it is a bag or an .mcap."""
    path = Path(path)
    if (path / RUN_FILE).is_file():
        return run_bags(path)
    return [path]


def diagnostic_values(message) -> dict[str, str]:
    """Key -> value of a DiagnosticArray's statuses (hardware_id included)."""
    values = {}
    for status in message.status:
        values["hardware_id"] = status.hardware_id
        for item in status.values:
            values[item.key] = item.value
    return values


def numeric_values(values: dict[str, str]) -> dict[str, float]:
    """The values of a DiagnosticStatus that are numbers, as floats."""
    numbers = {}
    for key, value in values.items():
        try:
            numbers[key] = float(value)
        except ValueError:
            continue
    return numbers


def logged_env(path: str | Path) -> str | None:
    """The task a run's first bag says it trained on (its logged env and revision), or None if no bag tells."""
    for bag_path in bag_paths(path):
        try:
            with open_bag(bag_path) as bag:
                if CURRICULUM_STATS_TOPIC not in bag.topics:
                    continue
                for item in bag.messages([CURRICULUM_STATS_TOPIC]):
                    values = diagnostic_values(item.message)
                    if values.get("hardware_id"):
                        return logged_task_name(values["hardware_id"], values.get("env_revision"))
        except BagError:
            continue
    return None


def load_run(path: str | Path) -> RunData:
    """Read a run directory (or one bag) into RunData."""
    path = Path(path)
    run = RunData(name=path.name)
    topics = [LABELS_TOPIC, COVERAGE_TOPIC, GOID_BUFFER_TOPIC, CURRICULUM_STATS_TOPIC, LEARNER_STATS_TOPIC,
              SCENE_TOPIC, MARKERS_TOPIC]
    for bag_path in bag_paths(path):
        with open_bag(bag_path) as bag:
            present = [t for t in topics if t in bag.topics]
            for item in bag.messages(present):
                if item.topic == SCENE_TOPIC:
                    run.scene = item.message
                elif item.topic == MARKERS_TOPIC:
                    run.goal_markers = item.message
                elif item.topic == CURRICULUM_STATS_TOPIC:
                    values = diagnostic_values(item.message)
                    if values.get("hardware_id"):
                        run.env = logged_task_name(values["hardware_id"], values.get("env_revision"))
                    numbers = numeric_values(values)
                    if "iteration" in numbers:
                        run.curriculum_stats[int(numbers["iteration"])] = numbers
                    run.method = values.get("generator", run.method) or run.method
                elif item.topic == LEARNER_STATS_TOPIC:
                    values = diagnostic_values(item.message)
                    if "iteration" in values and "total_samples" in values:
                        run.samples_at[int(float(values["iteration"]))] = float(values["total_samples"])
                else:
                    goals, attributes = cloud_to_goals(item.message)
                    if not len(goals) or "iteration" not in attributes:
                        continue
                    iteration = int(attributes["iteration"][0])
                    if item.topic == LABELS_TOPIC:
                        run.labels[iteration] = (goals, attributes["success"], attributes["label"].astype(int))
                    elif item.topic == GOID_BUFFER_TOPIC:
                        run.goid_buffers[iteration] = goals
                    else:
                        run.coverage_maps[iteration] = (goals, attributes["success"])
    # Iteration 0 is the initial policy: no training samples yet.
    run.samples_at.setdefault(0, 0.0)
    return run


def pick_iterations(available: Sequence[int], count: int = 4) -> list[int]:
    """`count` iterations spread evenly over those available, first and last included."""
    available = sorted(available)
    if len(available) <= count:
        return available
    positions = np.linspace(0, len(available) - 1, count).round().astype(int)
    return [available[i] for i in positions]


def evolution_panels(run: RunData, iterations: Sequence[int] | None = None):
    """Panels for the goal-evolution figure: each with the coverage map logged nearest before it."""
    from goid_curriculum.runs.plots import EvolutionPanel

    # By default, prefer iterations whose coverage was measured: their top panel is a real map.
    measured = [i for i in run.labels if i in run.coverage_maps]
    chosen = list(iterations) if iterations else pick_iterations(measured or list(run.labels))
    panels = []
    for iteration in chosen:
        if iteration not in run.labels:
            raise ValueError(f"iteration {iteration} has no labels in {run.name}; "
                             f"labelled iterations: {min(run.labels)}..{max(run.labels)}")
        goals, _, labels = run.labels[iteration]
        earlier = [i for i in run.coverage_maps if i <= iteration]
        grid = success = None
        if earlier:
            grid, success = run.coverage_maps[max(earlier)]
        panels.append(EvolutionPanel(iteration=iteration, grid=grid, grid_success=success,
                                     goals=goals, labels=labels))
    return panels


def write_figures(paths: Sequence[str | Path], out_dir: str | Path,
                  iterations: Sequence[int] | None = None) -> list[Path]:
    """Goal evolution per run and one coverage figure per environment; returns the PNG paths."""
    return write_run_figures([load_run(p) for p in paths], out_dir, iterations)


def write_run_figures(runs: Sequence[RunData], out_dir: str | Path,
                      iterations: Sequence[int] | None = None) -> list[Path]:
    """`write_figures` of runs already read."""
    from goid_curriculum.runs.plots import (
        arena_for_env,
        coverage_figure,
        curriculum_figure,
        goal_evolution_figure,
        scene_figure,
    )

    out_dir = Path(out_dir)
    written = []
    for run in runs:
        if run.labels and run.env:
            title = f"{run.env}: {run.method or 'goals'} ({run.name})"
            written.append(goal_evolution_figure(arena_for_env(run.env), evolution_panels(run, iterations),
                                                 out_dir / f"goals_{run.name}.png", title=title))
        if run.scene is not None:
            written.append(scene_figure(run.scene, run.goal_markers, out_dir / f"scene_{run.name}.png",
                                        title=f"{run.env or run.name}: /sim/scene and /curriculum/markers"))
        if len(run.curriculum_stats) > 1:
            written.append(curriculum_figure(run.curriculum_stats, out_dir / f"curriculum_{run.name}.png",
                                             title=f"{run.env}: {run.method or 'goals'} ({run.name})",
                                             generator=run.method or "perturbation"))
    by_env: dict[str, dict[str, list]] = {}
    for run in runs:
        if run.coverage_maps:
            by_env.setdefault(run.env or "unknown", {}).setdefault(run.method or run.name, []).append(
                run.coverage_series())
    for env, methods in by_env.items():
        written.append(coverage_figure(methods, out_dir / f"coverage_{env}.png", title=f"{env}: coverage"))
    if not written:
        raise ValueError("nothing to draw: no /curriculum/labels or /curriculum/coverage_map in the bags")
    return written
