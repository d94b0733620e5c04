"""The paper's figures, drawn from plain arrays (see `goid_curriculum.runs.run_data` for reading a bag).

- `goal_evolution_figure`: Figs. 1, 2 and 4 — coverage maps (top row) and the goals of the same
  iterations coloured easy / GOID / hard (bottom row), over the maze walls.
- `coverage_figure`: Fig. 3 — coverage against outer iterations and against samples, several runs
  of a method averaged with a band of one standard deviation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # figures are files; never needs a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.cm import ScalarMappable  # noqa: E402
from matplotlib.colors import LinearSegmentedColormap, Normalize  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from matplotlib.ticker import EngFormatter  # noqa: E402

from goid_curriculum.curriculum.labels import LABEL_EASY, LABEL_GOID, LABEL_HARD, LABEL_UNLABELED  # noqa: E402

# The paper's colours: success 1 brown, 0 blue; labels green easy, blue GOID, red hard.
COVERAGE_CMAP = LinearSegmentedColormap.from_list("goid_coverage", ["#2c5aa0", "#f2efe6", "#8c510a"])
LABEL_COLOURS = {LABEL_EASY: "#2ca02c", LABEL_GOID: "#1f5fd1", LABEL_HARD: "#d62728", LABEL_UNLABELED: "#b0b0b0"}
LABEL_NAMES = {LABEL_EASY: "easy", LABEL_GOID: "GOID", LABEL_HARD: "hard", LABEL_UNLABELED: "no episode"}
WALL_COLOUR = "#4d4d4d"


@dataclass(frozen=True)
class Arena:
    """What a panel draws besides data: goal-space bounds, wall boxes, start, grid spacing."""

    low: tuple[float, float]
    high: tuple[float, float]
    walls: tuple[tuple[float, float, float, float], ...]  # (centre x, centre y, half x, half y)
    start: tuple[float, float]
    spacing: float = 0.5
    # An N-dim task's feasible box (all its dimensions): drawn in the first two, and the distance of goals
    # from it in the others is given; its coverage cells are the box's grid cells.
    feasible_low: tuple[float, ...] | None = None
    feasible_high: tuple[float, ...] | None = None
    cell: tuple[float, float] | None = None  # coverage cell size in x, y (default: spacing)

    def off_plane_distance(self, goals: np.ndarray) -> np.ndarray:
        """(N,) L2 distance of goals from the feasible box in the dimensions past the first two (0 in 2-D)."""
        goals = np.asarray(goals, dtype=float)
        if self.feasible_low is None or goals.shape[1] <= 2:
            return np.zeros(len(goals))
        rest = goals[:, 2:]
        excess = np.maximum(rest - np.asarray(self.feasible_high[2:]), 0) + np.maximum(
            np.asarray(self.feasible_low[2:]) - rest, 0)
        return np.sqrt((excess ** 2).sum(axis=1))


@dataclass(frozen=True)
class EvolutionPanel:
    """One column of a goal-evolution figure."""

    iteration: int
    grid: np.ndarray | None  # (G, 2) coverage goals, or None if no coverage was logged
    grid_success: np.ndarray | None  # (G,)
    goals: np.ndarray  # (N, 2) goals trained on in this iteration
    labels: np.ndarray  # (N,) label codes


def arena_for_env(env: str) -> Arena:
    """The arena of a registered environment, walls included."""
    from goid_curriculum.common.tasks import make_task

    task = make_task(env)
    if task.feasible_low is None:
        return Arena(low=tuple(task.goal_low[:2]), high=tuple(task.goal_high[:2]), walls=task.walls,
                     start=tuple(task.start[:2]))
    low, high = task.sampling_box()
    counts = task.coverage_axis_counts(0.5)
    return Arena(low=tuple(task.goal_low[:2]), high=tuple(task.goal_high[:2]), walls=task.walls,
                 start=tuple(task.start[:2]), feasible_low=task.feasible_low, feasible_high=task.feasible_high,
                 cell=tuple(float((high[i] - low[i]) / counts[i]) for i in range(2)))


def _draw_arena(ax: plt.Axes, arena: Arena) -> None:
    margin = 0.25
    for cx, cy, hx, hy in arena.walls:
        ax.add_patch(Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, color=WALL_COLOUR, zorder=3, lw=0))
    if arena.feasible_low is not None:
        (x0, y0), (x1, y1) = arena.feasible_low[:2], arena.feasible_high[:2]
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec=WALL_COLOUR, lw=0.8, ls="--", zorder=3))
    ax.plot(*arena.start, marker="*", color="black", markersize=10, zorder=5)
    ax.set_xlim(arena.low[0] - margin, arena.high[0] + margin)
    ax.set_ylim(arena.low[1] - margin, arena.high[1] + margin)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _draw_coverage(ax: plt.Axes, arena: Arena, grid: np.ndarray, success: np.ndarray) -> None:
    """One cell per (x, y) of the grid; an N-dim grid's points sharing an (x, y) are averaged."""
    half_x, half_y = (c / 2 for c in arena.cell) if arena.cell else (arena.spacing / 2,) * 2
    cells, where = np.unique(np.round(np.asarray(grid)[:, :2], 6), axis=0, return_inverse=True)
    where = where.reshape(-1)
    mean = np.bincount(where, weights=np.asarray(success, dtype=float)) / np.bincount(where)
    for (x, y), p in zip(cells, mean):
        ax.add_patch(Rectangle((x - half_x, y - half_y), 2 * half_x, 2 * half_y,
                               color=COVERAGE_CMAP(float(p)), zorder=1, lw=0))


def goal_evolution_figure(arena: Arena, panels: Sequence[EvolutionPanel], path: str | Path,
                          title: str = "") -> Path:
    """Coverage (top) and goals by label (bottom) at each panel's iteration; saves a PNG."""
    if not panels:
        raise ValueError("no iterations to draw: the bag has no /curriculum/labels messages")
    n = len(panels)
    # N-dim goals get a second title line (their distance off the feasible box): room for it between rows.
    two_lines = arena.feasible_low is not None and any(p.goals.ndim == 2 and p.goals.shape[1] > 2 for p in panels)
    fig, axes = plt.subplots(2, n, figsize=(2.6 * n + 0.8, 5.9 if two_lines else 5.6), squeeze=False,
                             gridspec_kw={"wspace": 0.05, "hspace": 0.24 if two_lines else 0.12})
    any_coverage = False
    for column, panel in enumerate(panels):
        top, bottom = axes[0, column], axes[1, column]
        if panel.grid is not None and panel.grid_success is not None:
            _draw_coverage(top, arena, panel.grid, panel.grid_success)
            any_coverage = True
            top.set_title(f"iteration {panel.iteration}: coverage {np.mean(panel.grid_success):.2f}",
                          fontsize=9)
        else:
            top.set_title(f"iteration {panel.iteration}: no coverage logged", fontsize=9)
        _draw_arena(top, arena)
        for code in (LABEL_UNLABELED, LABEL_HARD, LABEL_GOID, LABEL_EASY):
            chosen = panel.labels == code
            if np.any(chosen):
                bottom.scatter(panel.goals[chosen, 0], panel.goals[chosen, 1], s=7,
                               color=LABEL_COLOURS[code], label=LABEL_NAMES[code], zorder=4, lw=0)
        off = arena.off_plane_distance(panel.goals) if len(panel.goals) else np.zeros(0)
        beyond = arena.feasible_low is not None and panel.goals.ndim == 2 and panel.goals.shape[1] > 2 and len(off)
        bottom.set_title(f"goals of iteration {panel.iteration}" + (
            f"\nmedian {np.median(off):.2f} off the box in x3..x{panel.goals.shape[1]}" if beyond else ""),
            fontsize=8 if beyond else 9)
        _draw_arena(bottom, arena)
        top.text(0.02, 0.98, f"({chr(ord('a') + column)})", transform=top.transAxes, va="top", fontsize=9)
        bottom.text(0.02, 0.98, f"({chr(ord('a') + n + column)})", transform=bottom.transAxes,
                    va="top", fontsize=9)
    handles = [plt.Line2D([], [], ls="", marker="o", color=LABEL_COLOURS[c], label=LABEL_NAMES[c])
               for c in (LABEL_EASY, LABEL_GOID, LABEL_HARD, LABEL_UNLABELED)]
    fig.legend(handles=handles, loc="lower center", ncol=4, frameon=False, fontsize=9)
    if any_coverage:
        scale = ScalarMappable(norm=Normalize(0.0, 1.0), cmap=COVERAGE_CMAP)
        bar = fig.colorbar(scale, ax=axes.ravel().tolist(), fraction=0.02, pad=0.01, shrink=0.5, anchor=(0, 1))
        bar.set_label("success probability", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=11)
    return _save(fig, path)


@dataclass(frozen=True)
class CoverageSeries:
    """Coverage of one run at the iterations it was evaluated, with cumulative samples then."""

    iterations: np.ndarray
    samples: np.ndarray
    coverage: np.ndarray


def _mean_band(series: Sequence[CoverageSeries], x_of) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over runs on a common x grid (linear interpolation, shortest run's range)."""
    x_end = min(float(x_of(s)[-1]) for s in series)
    x_start = max(float(x_of(s)[0]) for s in series)
    grid = np.linspace(x_start, x_end, 100) if x_end > x_start else np.array([x_start])
    values = np.stack([np.interp(grid, x_of(s), s.coverage) for s in series])
    return grid, values.mean(axis=0), values.std(axis=0)


UNFINISHED_SUFFIX = ", unfinished"  # coverage_figure: a legend entry of runs that are not finished


def coverage_figure(runs: Mapping[str, Sequence[CoverageSeries]], path: str | Path, title: str = "") -> Path:
    """Fig. 3: coverage against iterations and against samples, one line + band per method.

    A name ending in UNFINISHED_SUFFIX is drawn dashed in the colour of the name without it.
    """
    runs = {name: [s for s in series if len(s.iterations)] for name, series in runs.items()}
    runs = {name: series for name, series in runs.items() if series}
    if not runs:
        raise ValueError("no coverage to draw: the bags have no coverage in /curriculum/stats")
    fig, (by_iteration, by_samples) = plt.subplots(1, 2, figsize=(10, 3.8))
    # "<name>, unfinished" (runs stopped early or still going) keeps the colour of <name>, dashed.
    bases = sorted({name.removesuffix(UNFINISHED_SUFFIX) for name in runs})
    colours = dict(zip(bases, plt.cm.tab10.colors))
    for name, series in sorted(runs.items()):
        colour, style = colours[name.removesuffix(UNFINISHED_SUFFIX)], "--" if name.endswith(UNFINISHED_SUFFIX) else "-"
        label = f"{name} (n={len(series)})"
        for ax, x_of in ((by_iteration, lambda s: s.iterations), (by_samples, lambda s: s.samples)):
            if len(series) == 1:
                # Dots only where they can be told apart (a few dozen coverage measurements).
                marker = "." if len(series[0].iterations) <= 40 else None
                ax.plot(x_of(series[0]), series[0].coverage, color=colour, label=label, marker=marker, linestyle=style)
                continue
            x, mean, std = _mean_band(series, x_of)
            ax.plot(x, mean, color=colour, label=label, linestyle=style)
            ax.fill_between(x, np.clip(mean - std, 0, 1), np.clip(mean + std, 0, 1), color=colour, alpha=0.2)
    by_iteration.set_xlabel("outer iteration")
    by_samples.set_xlabel("environment samples")
    by_samples.xaxis.set_major_formatter(EngFormatter())
    for ax in (by_iteration, by_samples):
        ax.set_ylabel("coverage")
        ax.set_ylim(0, 1)
        ax.set_xlim(left=0)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    # Below both axes, where it covers no curve (_save's tight bounding box keeps it in the image).
    handles, labels = by_iteration.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 0.0),
               ncol=2 if len(labels) > 2 else len(labels), frameon=False)
    return _save(fig, path)


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)
    return path


# Label counts and buffer sizes of /curriculum/stats: (stats key, legend name, colour)
CURRICULUM_SERIES = {
    "labels": (("labels/easy", "easy", LABEL_COLOURS[LABEL_EASY]), ("labels/goid", "GOID", LABEL_COLOURS[LABEL_GOID]),
               ("labels/hard", "hard", LABEL_COLOURS[LABEL_HARD]),
               ("labels/unlabeled", "no episode", LABEL_COLOURS[LABEL_UNLABELED])),
    "buffers": (("goid_buffer/size", "GOID buffer", LABEL_COLOURS[LABEL_GOID]),
                ("easy_buffer/size", "easy buffer", LABEL_COLOURS[LABEL_EASY])),
}


# What `goid_buffer/size` counts for each generator: the goals it draws from (its /curriculum/goid_buffer).
GENERATOR_STORES = {"goalgan": "GOID goals the GAN trains on", "trajectory": "last iteration's visited states",
                    "oracle": "grid goals of intermediate success"}


def curriculum_figure(stats: Mapping[int, Mapping[str, float]], path: str | Path, title: str = "",
                      generator: str = "perturbation") -> Path:
    """Label counts of each labeling and the two buffers' sizes against outer iterations (/curriculum/stats)."""
    iterations = np.array(sorted(stats))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, (group, series) in zip(axes, CURRICULUM_SERIES.items()):
        for key, name, colour in series:
            if key == "goid_buffer/size":
                name = GENERATOR_STORES.get(generator, name)
            values = np.array([stats[i].get(key, np.nan) for i in iterations])
            if np.any(np.isfinite(values)):
                ax.plot(iterations, values, color=colour, label=name, lw=1.2)
        ax.set_xlabel("outer iteration")
        ax.set_ylabel("goals labelled" if group == "labels" else "goals in the buffer")
        ax.set_xlim(left=0)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[0].set_title("labels of the iteration's goals", fontsize=9)
    axes[1].set_title("buffers after the update", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=11, y=1.02)
    return _save(fig, path)


def success_map_figure(arena: Arena, maps: Sequence[tuple[int, np.ndarray, np.ndarray]], path: str | Path,
                       title: str = "") -> Path:
    """The policy's success per goal over the maze, one panel per (iteration, grid, success): the paper's top rows."""
    if not maps:
        raise ValueError("no policies to draw")
    n = len(maps)
    fig, axes = plt.subplots(1, n, figsize=(2.6 * n + 0.8, 3.0), squeeze=False, gridspec_kw={"wspace": 0.05})
    for column, (iteration, grid, success) in enumerate(maps):
        ax = axes[0, column]
        _draw_coverage(ax, arena, grid, success)
        _draw_arena(ax, arena)
        ax.set_title(f"iteration {iteration}: coverage {np.mean(success):.2f}", fontsize=9)
        ax.text(0.02, 0.98, f"({chr(ord('a') + column)})", transform=ax.transAxes, va="top", fontsize=9)
    scale = ScalarMappable(norm=Normalize(0.0, 1.0), cmap=COVERAGE_CMAP)
    bar = fig.colorbar(scale, ax=axes.ravel().tolist(), fraction=0.02, pad=0.01)
    bar.set_label("success probability", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=11)
    return _save(fig, path)


# visualization_msgs/Marker types drawn by scene_figure.
MARKER_CUBE, MARKER_SPHERE, MARKER_CYLINDER, MARKER_LINE_STRIP, MARKER_SPHERE_LIST = 1, 2, 3, 4, 7


def scene_figure(scene, goal_markers, path: str | Path, title: str = "") -> Path:
    """The bag's MarkerArrays seen from above, as RViz shows them in frame map (a screenshot-like picture).

    CUBEs are drawn as their footprint, a LINE_STRIP as its line, a CYLINDER and a SPHERE as discs of
    their diameter and SPHERE_LISTs as their points, each in its marker colour, lowest first.
    """
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    ax.set_facecolor((0.19, 0.19, 0.19))  # RViz's background
    markers = list(scene.markers) + (list(goal_markers.markers) if goal_markers is not None else [])
    for marker in sorted(markers, key=lambda m: m.pose.position.z):
        colour = (marker.color.r, marker.color.g, marker.color.b, marker.color.a)
        x, y = marker.pose.position.x, marker.pose.position.y
        if marker.type == MARKER_CUBE:
            ax.add_patch(Rectangle((x - marker.scale.x / 2, y - marker.scale.y / 2), marker.scale.x,
                                   marker.scale.y, color=colour, lw=0, zorder=2))
        elif marker.type in (MARKER_SPHERE, MARKER_CYLINDER):
            ax.add_patch(plt.Circle((x, y), marker.scale.x / 2, color=colour, lw=0, zorder=3))
        elif marker.type == MARKER_LINE_STRIP:
            ax.plot([p.x + x for p in marker.points], [p.y + y for p in marker.points], color=colour,
                    lw=1.5, zorder=4)
        elif marker.type == MARKER_SPHERE_LIST and len(marker.points):
            ax.scatter([p.x + x for p in marker.points], [p.y + y for p in marker.points], s=9, color=colour,
                       lw=0, zorder=5)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)
    return _save(fig, path)


@dataclass(frozen=True)
class DrivenPath:
    """One goal a playing policy was given: the path it drove, the goal and whether it got there."""

    points: np.ndarray  # (K, 2) x, y
    goal: tuple[float, float]
    reached: bool


def play_figure(arena: Arena, paths: Sequence[DrivenPath], success_radius: float, path: str | Path,
                title: str = "") -> Path:
    """The maze from above with each goal's disc (green reached, red not) and the path driven toward it."""
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    _draw_arena(ax, arena)
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, max(1, len(paths))))
    for number, (driven, colour) in enumerate(zip(paths, colours), start=1):
        outcome = "#1a9641" if driven.reached else "#d7191c"
        ax.add_patch(plt.Circle(driven.goal, success_radius, color=outcome, alpha=0.45, lw=0, zorder=4))
        ax.plot(driven.points[:, 0], driven.points[:, 1], color=colour, lw=1.6, zorder=6)
        ax.annotate(str(number), driven.goal, ha="center", va="center", fontsize=7, zorder=7)
    handles = [plt.Line2D([], [], color="#1a9641", marker="o", ls="", alpha=0.6, label="goal reached"),
               plt.Line2D([], [], color="#d7191c", marker="o", ls="", alpha=0.6, label="goal not reached"),
               plt.Line2D([], [], color=colours[0], lw=1.6, label="path driven")]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=3, frameon=False, fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    return _save(fig, path)
