"""GoalGAN's N-dimensional point mass: final coverage against the goal space's dimension, per method.

For each N in --dims, `bench/reproduce.py` runs perturbation, GoalGAN and uniform sampling over the
whole goal box (`curriculum.uniform_feasible_only=false`, GoalGAN's baseline) with training labels,
--seeds each, in run roots `bags/point_nd/point_nd<N>`, two runs at a time, resumable; each N's table
lands in `results/point_nd/point_nd<N>.{md,json,png}`, and `results/point_nd.{md,json,png}` (final
coverage against N, the figure GoalGAN's paper draws) is written again from every N done so far.

    nice -n 10 .venv/bin/python bench/point_nd.py --iterations 200           # every N, in order
    .venv/bin/python bench/point_nd.py --dims 2 --methods perturbation --seeds 0  # the sizing run
    .venv/bin/python bench/point_nd.py --table-only

Coverage is the success rate on the grid over the feasible box (`Task.coverage_grid`: 4 x 20 x
2^(N-2) goals, 3 rollouts each); the anchor measures it on 50 uniform feasible goals. The budget is
the anchor's, 200 outer iterations x 5 updates x 20,000 samples: a first point_nd2 run (perturbation,
seed 0) reached coverage 0.98 at iteration 5 and 1.00 from 10 on, in 16 min beside a free-ant run, so
the anchor's 200 leave the higher dimensions room (3-7 min per run, two at a time, on a quiet machine).

    .venv/bin/python bench/point_nd.py --feasible-perturbations --dims 4 5 6   # our extension, its own column
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("perturbation", "goalgan", "uniform")
# Columns of the summary: the three methods, then our extension (neither the paper's nor GoalGAN's).
COLUMNS = (*METHODS, "feasible")
LABELS = {"perturbation": "perturbation (GOID)", "goalgan": "GoalGAN", "uniform": "uniform over the goal box",
          "feasible": "perturbation, feasible draws only (ours)"}
FEASIBLE_PARAM = "curriculum.perturb_feasible_only=true"


def table_name(dim: int, feasible: bool) -> str:
    """Results name of one N's runs: the three methods, or the feasible-draws extension."""
    return f"point_nd{dim}_feasible" if feasible else f"point_nd{dim}"


def dim_command(dim: int, args: argparse.Namespace) -> list[str]:
    name = table_name(dim, args.feasible_perturbations)
    # Runs already tabulated stay in the table (and are not run again) when their bags are gone.
    table = args.results / "point_nd" / f"{name}.json"
    include = ["--include", str(table)] if table.is_file() else []
    methods = ["perturbation"] if args.feasible_perturbations else args.methods
    extension = ["--param", FEASIBLE_PARAM] if args.feasible_perturbations else []
    return [sys.executable, str(ROOT / "bench" / "reproduce.py"), "--env", f"point_nd{dim}",
            "--methods", *methods, "--labeling", "training", "--seeds", *map(str, args.seeds),
            "--iterations", str(args.iterations), "--jobs", str(args.jobs),
            "--root", str(args.root / name), "--results", str(args.results / "point_nd"),
            "--name", name, "--domain-base", str(args.domain_base), "--resume",
            "--param", "curriculum.uniform_feasible_only=false", *extension, *include]


def final_coverage(table: dict) -> dict[str, list[float]]:
    """method -> each complete run's last measured coverage (a run stopped before its budget is left out)."""
    found: dict[str, list[float]] = {}
    for row in table.get("rows", []):
        curve = row.get("curve")
        complete = row.get("iterations_done", 0) >= row.get("iterations_asked", float("inf"))
        if complete and curve and curve.get("coverage"):
            found.setdefault(row["method"], []).append(float(curve["coverage"][-1]))
    return found


def summarize(args: argparse.Namespace) -> None:
    per_dim: dict[int, dict[str, list[float]]] = {}
    for dim in (2, 3, 4, 5, 6):
        path = args.results / "point_nd" / f"point_nd{dim}.json"
        if path.is_file():
            per_dim[dim] = final_coverage(json.loads(path.read_text()))
        extension = args.results / "point_nd" / f"{table_name(dim, True)}.json"
        if extension.is_file() and dim in per_dim:
            per_dim[dim]["feasible"] = final_coverage(json.loads(extension.read_text())).get("perturbation", [])
    if not per_dim:
        print("no point_nd results yet")
        return
    lines = ["# N-dimensional point mass: final coverage against the goal space's dimension", "",
             "`bench/point_nd.py`: training labels, final coverage of the grid over the feasible box "
             "(mean ± std over seeds); uniform draws goals over the whole goal box [-5, 5]^N, feasible or not; "
             "the last column draws a perturbation again where it lands off the feasible box "
             "(`--feasible-perturbations`, our extension: neither the GOID paper nor GoalGAN has it).", "",
             "| N | " + " | ".join(LABELS[m] for m in COLUMNS) + " |", "|---|" + "---|" * len(COLUMNS)]
    for dim, found in sorted(per_dim.items()):
        cells = []
        for method in COLUMNS:
            values = found.get(method, [])
            cells.append("—" if not values else f"{np.mean(values):.3f}" + (
                f" ± {np.std(values, ddof=1):.3f} ({len(values)})" if len(values) > 1 else " (1)"))
        lines.append(f"| {dim} | " + " | ".join(cells) + " |")
    (args.results / "point_nd.md").write_text("\n".join(lines) + "\n![coverage against N](point_nd.png)\n")
    (args.results / "point_nd.json").write_text(json.dumps({str(d): v for d, v in per_dim.items()}, indent=1) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, ax = plt.subplots(figsize=(5.5, 4), dpi=130)
    for index, (method, colour) in enumerate(zip(COLUMNS, ("#2c5aa0", "#d7191c", "#7f7f7f", "#7fb0e0"))):
        dims = [d for d in sorted(per_dim) if per_dim[d].get(method)]
        if not dims:
            continue
        means = np.array([np.mean(per_dim[d][method]) for d in dims])
        spread = np.array([np.std(per_dim[d][method]) for d in dims])
        # Side by side at each N, so methods with the same coverage stay visible.
        ax.errorbar(np.array(dims) + 0.07 * (index - 1.5), means, yerr=spread, marker="o", capsize=3,
                    color=colour, label=LABELS[method], ls="--" if method == "feasible" else "-")
    ax.set_xlabel("dimension N of the goal space")
    ax.set_ylabel("final coverage of the feasible goals")
    ax.set_xticks([2, 3, 4, 5, 6])
    ax.set_xlim(1.7, 6.3)
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    ax.set_title("N-dim point mass (GoalGAN's): the feasible goals\nfill a vanishing share of the goal box",
                 fontsize=10)
    figure.savefig(args.results / "point_nd.png", bbox_inches="tight")
    plt.close(figure)
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", nargs="+", type=int, default=[2, 3, 4, 5, 6], choices=[2, 3, 4, 5, 6])
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--domain-base", type=int, default=170)
    parser.add_argument("--root", type=Path, default=Path("bags/point_nd"))
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--feasible-perturbations", action="store_true",
                        help="run our extension instead: perturbation with infeasible draws drawn again")
    parser.add_argument("--table-only", action="store_true")
    args = parser.parse_args()
    (args.results / "point_nd").mkdir(parents=True, exist_ok=True)
    if not args.table_only:
        for dim in args.dims:
            command = dim_command(dim, args)
            print(f"== point_nd{dim}: {' '.join(command)}", flush=True)
            status = subprocess.call(command)
            if status:
                print(f"point_nd{dim} stopped with status {status}", flush=True)
                break
            summarize(args)
    summarize(args)


if __name__ == "__main__":
    main()
