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
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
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
}
READ_AT = (100, 200)  # the table's iterations
PAPER_ROW = ROOT / "results" / "point_mass.json"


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


def cell(values: list[float]) -> str:
    if not values:
        return "—"
    if len(values) == 1:
        return f"{values[0]:.3f} (1 run)"
    return f"{np.mean(values):.3f} ± {np.std(values, ddof=1):.3f}"


def summarize(args: argparse.Namespace) -> None:
    """results/point_mass_ablation.{md,json,png} from every arm's results JSON."""
    rows = []
    if PAPER_ROW.is_file():
        paper = json.loads(PAPER_ROW.read_text())
        curves = [r["curve"] for r in paper.get("rows", []) if r.get("curve") and r.get("method") == "perturbation"
                  and r.get("labeling") == "training"]
        rows.append(arm_row("paper (results/point_mass.json)", curves))
    for arm in ARMS:
        path = args.results / "ablation" / f"{arm}.json"
        if path.is_file():
            rows.append(arm_row(arm, run_curves(json.loads(path.read_text()))))
    lines = ["# Point mass: what caps coverage (perturbation, training labels)", "",
             f"Coverage of the 272-goal grid at iterations {READ_AT[0]} and {READ_AT[1]} (mean ± std over seeds; "
             "`bench/ablation.py`, arms described there).", "",
             "| arm | runs | coverage @100 | coverage @200 |", "|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['arm']} | {row['runs']} | {cell(row['coverage_100'])} | {cell(row['coverage_200'])} |")
    (args.results / "point_mass_ablation.md").write_text("\n".join(lines) + "\n")
    (args.results / "point_mass_ablation.json").write_text(json.dumps({"rows": rows}, indent=2) + "\n")
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arms", nargs="+", choices=list(ARMS), default=list(ARMS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--domain-base", type=int, default=60)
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
