"""What caps the point mass: each of the anchor's learning settings alone, all together, and the oracle.

Every arm is `bench/reproduce.py` over one configuration (perturbation, training labels, 2 seeds x 200
iterations at the paper's budget per update), in its own run root `bags/ablation/<arm>`, two runs at a
time; arms run one after another and are resumable (`--resume`, the default). When an arm completes its
table lands in `results/ablation/<arm>.{md,json}` and `results/point_mass_ablation.{md,json,png}` is
written again from every arm done so far, beside the paper-settings row of results/point_mass.json
(perturbation, training labels, seeds 0-4, read at the same iterations).

    nice -n 10 .venv/bin/python bench/ablation.py                 # every arm, in order
    .venv/bin/python bench/ablation.py --arms anchor oracle        # some arms
    .venv/bin/python bench/ablation.py --table-only                # only the summary of what ran

The arms (docs/design.md §5 lists the anchor's values and their files):
  horizons        sim horizon 500, evaluation horizon 400 (maze_gan.py / maze_evaluate.py)
  timeouts        time-outs terminal, gamma 0.99, lambda 1 (rllab's sampler, maze_gan.py, batch_polopt.py)
  actor           (64, 64) Glorot actor, fixed std 1 (maze_gan_algo.py, rllab's GaussianMLPPolicy)
  linear          rllab's LinearFeatureBaseline with its time features as the critic
  noise           perturbation noise std 0.5 (variance 0.25; the anchor's goal_noise_level)
  anchor          all of the above at once (--preset anchor)
  oracle          the oracle curriculum with the paper's settings
  oracle_anchor   the oracle with --preset anchor
  feasible        perturbations drawn again where they land in a wall (ours: neither the paper's nor the anchor's)
  paper           today's configuration (the GOID paper's learner), the reference
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))  # the sibling benchmarks whose measurements the table reuses
ARMS: dict[str, dict] = {
    "anchor": {"preset": "anchor"},
    "oracle": {"method": "oracle"},
    "horizons": {"params": ["sim.horizon=500", "sim.evaluate_horizon=400"]},
    "timeouts": {"params": ["learner.bootstrap_timeouts=false", "learner.gamma=0.99", "learner.lam=1.0"]},
    "actor": {"params": ["learner.actor_hidden_sizes=[64, 64]", "learner.actor_init=glorot",
                         "learner.learn_std=false", "learner.init_log_std=0.0"]},
    "linear": {"value_baseline": "linear"},
    "noise": {"params": ["curriculum.noise_variance=0.25"]},
    "oracle_anchor": {"method": "oracle", "preset": "anchor"},
    "feasible": {"params": ["curriculum.perturb_feasible_only=true"]},
    "paper": {},  # today's configuration under the same budget, for the bag diagnostics beside the arms
}
READ_AT = (100, 200)  # the table's iterations
PAPER_ROW = ROOT / "results" / "point_mass.json"
PAPER_LABEL = "paper, 500-iteration runs"  # results/point_mass.json's perturbation rows, read at READ_AT


def arm_command(arm: str, args: argparse.Namespace) -> list[str]:
    """bench/reproduce.py for one arm."""
    spec = ARMS[arm]
    command = [sys.executable, str(ROOT / "bench" / "reproduce.py"), "--env", "point_mass_multipath",
               "--methods", spec.get("method", "perturbation"), "--labeling", "training",
               "--seeds", *map(str, args.seeds), "--iterations", str(args.iterations), "--jobs", str(args.jobs),
               "--root", str(args.root / arm), "--results", str(args.results / "ablation"), "--name", arm,
               "--domain-base", str(args.domain_base), "--resume"]
    if spec.get("preset"):
        command += ["--preset", spec["preset"]]
    if spec.get("value_baseline"):
        command += ["--value-baseline", spec["value_baseline"]]
    for param in spec.get("params", []):
        command += ["--param", param]
    return command


def coverage_at(curve: dict, iteration: int) -> float:
    """Coverage of a run's curve at `iteration` (nan if it has not got there)."""
    iterations, coverage = np.asarray(curve["iterations"]), np.asarray(curve["coverage"])
    hit = np.flatnonzero(iterations == iteration)
    return float(coverage[hit[0]]) if len(hit) else float("nan")


def run_curves(table: dict) -> list[dict]:
    """Each run's coverage curve of a reproduce.py results JSON."""
    return [row["curve"] for row in table.get("rows", []) if row.get("curve")]


def arm_row(name: str, curves: list[dict]) -> dict:
    """Coverage at READ_AT, mean and std over runs."""
    row = {"arm": name, "runs": len(curves)}
    for iteration in READ_AT:
        values = [v for v in (coverage_at(c, iteration) for c in curves) if np.isfinite(v)]
        row[f"coverage_{iteration}"] = values
    return row


def run_diagnostics(run_dir: Path, last_iteration: int) -> dict:
    """What a finished run's bag says beside coverage: labels, in-wall goals, buffer staleness, k per cell."""
    from buffer_staleness import staleness
    from reachability import policy_reach_times, racing_line_times, speed_ratio_per_cell

    from goid_curriculum.common.tasks import make_task
    from goid_curriculum.curriculum.labels import LABEL_EASY, LABEL_GOID, LABEL_HARD
    from goid_curriculum.runs.run_data import load_run

    task = make_task("point_mass_multipath")
    run = load_run(run_dir)
    later = [i for i in sorted(run.labels) if i >= 4]  # from iteration 4 on, as the demo's counts
    counts = {name: float(np.mean([np.sum(run.labels[i][2] == code) for i in later])) if later else float("nan")
              for name, code in (("easy", LABEL_EASY), ("goid", LABEL_GOID), ("hard", LABEL_HARD))}
    in_wall = float(np.mean([np.mean(~task.is_feasible(run.labels[i][0])) for i in later])) if later else float("nan")
    stale_rows = [row for row in staleness(run_dir) if row["iteration"] > last_iteration - 50]
    stale = float(np.mean([row["buffer_easy_share"] for row in stale_rows])) if stale_rows else float("nan")
    goals = task.coverage_grid()
    policy, iteration = policy_reach_times(run_dir, None, 400, goals)
    cells = speed_ratio_per_cell(policy, racing_line_times(1000, goals), goals, 400)
    return {"labels_per_iteration": counts, "in_wall_share": in_wall, "goid_buffer_easy_share": stale,
            "policy_iteration": iteration, "k_per_cell": [row["k"] for row in cells],
            "reached_per_cell": [row["reached"] for row in cells]}


def diagnostics_of(arm: str, args: argparse.Namespace) -> list[dict]:
    """Each finished run of an arm, measured once and kept in results/ablation/<arm>_diagnostics.json."""
    path = args.results / "ablation" / f"{arm}_diagnostics.json"
    if path.is_file():
        return json.loads(path.read_text())
    root = args.root / arm
    runs = sorted(d for d in root.glob("*_s*") if (d / "run.json").is_file()) if root.is_dir() else []
    found = []
    for run_dir in runs:
        manifest = run_dir / "checkpoint" / "manifest.json"
        done = json.loads(manifest.read_text()).get("iteration", 0) if manifest.is_file() else 0
        if done < args.iterations:
            return []  # measured once every run of the arm is done
        found.append({"run": run_dir.name, **run_diagnostics(run_dir, args.iterations)})
    if found:
        path.write_text(json.dumps(found, indent=1) + "\n")
    return found


def mean_of(diagnostics: list[dict], key: str) -> float:
    values = [d[key] for d in diagnostics if np.isfinite(d[key])]
    return float(np.mean(values)) if values else float("nan")


def cell(values: list[float]) -> str:
    if not values:
        return "—"
    if len(values) == 1:
        return f"{values[0]:.3f} (1 run)"
    return f"{np.mean(values):.3f} ± {np.std(values, ddof=1):.3f}"


def summarize(args: argparse.Namespace) -> None:
    """results/point_mass_ablation.{md,json,png} from every arm's results JSON and its runs' bags."""
    rows = []
    curves_of: dict[str, list[dict]] = {}
    if PAPER_ROW.is_file():
        paper = json.loads(PAPER_ROW.read_text())
        curves = [r["curve"] for r in paper.get("rows", []) if r.get("curve") and r.get("method") == "perturbation"
                  and r.get("labeling") == "training"]
        rows.append(arm_row(PAPER_LABEL, curves))
        curves_of[PAPER_LABEL] = curves
    for arm in ARMS:
        path = args.results / "ablation" / f"{arm}.json"
        if path.is_file():
            curves = run_curves(json.loads(path.read_text()))
            row = arm_row(arm, curves)
            diagnostics = diagnostics_of(arm, args)
            if diagnostics:
                row["diagnostics"] = diagnostics
            rows.append(row)
            curves_of[arm] = curves
    lines = ["# Point mass: what caps coverage (perturbation, training labels)", "",
             f"Coverage of the 272-goal grid at iterations {READ_AT[0]} and {READ_AT[1]} (mean ± std over seeds) "
             "for each of the anchor's learning settings alone, all of them (`anchor`), and the oracle "
             "(`bench/ablation.py`, which describes each arm). `paper` is today's configuration at the same budget; "
             "its 500-iteration runs of results/point_mass.json are read at the same iterations. "
             "From iteration 4 on: the labels of the 300 served goals per iteration, "
             "the share of served goals inside walls; over the last 50 iterations the share of the GOID buffer "
             "already easy (`bench/buffer_staleness.py`); k: the final policy's reach time (mean action) over "
             "the racing line's (`bench/reachability.py`), median over corridor cells 1-8 and 9-16 it reaches.",
             "",
             "| arm | runs | coverage @100 | coverage @200 | easy / GOID / hard per iteration | in walls | "
             "GOID buffer easy | k, cells 1-8 | k, cells 9-16 |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        d = row.get("diagnostics", [])
        if d:
            labels = " / ".join(f"{np.mean([x['labels_per_iteration'][n] for x in d]):.0f}"
                                for n in ("easy", "goid", "hard"))
            ks = np.array([x["k_per_cell"] for x in d], dtype=float)
            near = np.nanmedian(ks[:, 1:9]) if np.isfinite(ks[:, 1:9]).any() else float("nan")
            far = np.nanmedian(ks[:, 9:]) if np.isfinite(ks[:, 9:]).any() else float("nan")
            extra = (f"{labels} | {mean_of(d, 'in_wall_share'):.0%} | {mean_of(d, 'goid_buffer_easy_share'):.0%} | "
                     f"{near:.2f} | " + (f"{far:.2f}" if np.isfinite(far) else "—"))
        else:
            extra = "— | — | — | — | —"
        lines.append(f"| {row['arm']} | {row['runs']} | {cell(row['coverage_100'])} | {cell(row['coverage_200'])} | "
                     f"{extra} |")
    (args.results / "point_mass_ablation.md").write_text("\n".join(lines) + "\n")
    (args.results / "point_mass_ablation.json").write_text(json.dumps({"rows": rows}, indent=1) + "\n")
    write_figure(curves_of, args.results / "point_mass_ablation.png", args.iterations)
    print("\n".join(lines))


def write_figure(curves_of: dict[str, list[dict]], out: Path, iterations: int) -> None:
    """Mean coverage against iterations per arm (a band: min to max over its seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, ax = plt.subplots(figsize=(8, 4.8), dpi=120)
    colours = plt.get_cmap("tab10")
    for k, (arm, curves) in enumerate(curves_of.items()):
        if not curves:
            continue
        grid = np.arange(0, iterations + 1, 5)
        values = np.array([np.interp(grid, c["iterations"], c["coverage"], right=np.nan) for c in curves])
        mean = np.nanmean(values, axis=0)
        style = {"color": "black", "lw": 2.2} if arm.startswith("paper") else {"color": colours(k % 10), "lw": 1.4}
        if arm.startswith("oracle"):
            style["ls"] = "--"
        ax.plot(grid, mean, label=f"{arm} ({len(curves)})", **style)
        ax.fill_between(grid, np.nanmin(values, axis=0), np.nanmax(values, axis=0), color=style["color"], alpha=0.12,
                        lw=0)
    ax.set_xlim(0, iterations)
    ax.set_ylim(0, 1)
    ax.set_xlabel("outer iteration (100,000 samples each)")
    ax.set_ylabel("coverage of the 272 grid goals")
    ax.set_title("Point-mass maze: the anchor's settings one at a time\n"
                 "(perturbation, training labels; band: min-max over seeds)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, title="arm (runs)")
    figure.savefig(out, bbox_inches="tight")
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arms", nargs="+", choices=list(ARMS), default=list(ARMS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--domain-base", type=int, default=150)  # benchmarks use 100 and up; the tests 1..99
    parser.add_argument("--root", type=Path, default=Path("bags/ablation"))
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--table-only", action="store_true")
    args = parser.parse_args()
    (args.results / "ablation").mkdir(parents=True, exist_ok=True)
    if not args.table_only:
        for arm in args.arms:
            print(f"== arm {arm}: {' '.join(arm_command(arm, args))}", flush=True)
            status = subprocess.call(arm_command(arm, args))
            if status:
                print(f"arm {arm} stopped with status {status}", flush=True)
                break
            summarize(args)
    summarize(args)


if __name__ == "__main__":
    main()
