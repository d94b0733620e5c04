"""The paper's Figure 5: goals from the last iteration's visited states (`trajectory`) on the free ant.

`bench/reproduce.py` runs the free ant with the `trajectory` method, training labels, seed 0 at the
paper's budget (500 x 5 x 100,000 samples; coverage every 10 iterations) in `bags/fig5`, resumable,
and draws its coverage curve beside the perturbation and GoalGAN runs of the same seed that
results/free_ant.json holds (same axes). When the run is complete, its Fig. 1-style goal panels and its
labels-and-buffers figure are drawn from its bag into results/.

    nice -n 10 .venv/bin/python bench/fig5.py             # run (or continue) it, then the figures
    .venv/bin/python bench/fig5.py --table-only           # only the table and the figures of what ran
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NAME = "fig5_free_ant_trajectory"
RUN = "free_ant_trajectory_training_s0"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--root", type=Path, default=ROOT / "bags" / "fig5")
    parser.add_argument("--results", type=Path, default=ROOT / "results")
    parser.add_argument("--table-only", action="store_true")
    args = parser.parse_args()
    command = [sys.executable, str(ROOT / "bench" / "reproduce.py"), "--env", "free_ant", "--methods", "trajectory",
               "--labeling", "training", "--seeds", "0", "--iterations", str(args.iterations),
               "--coverage-every", "10", "--root", str(args.root), "--results", str(args.results), "--name", NAME,
               "--domain-base", "125", "--resume", "--include", str(args.results / "free_ant.json")]
    if args.table_only:
        command.append("--table-only")
    status = subprocess.call(command)
    run_dir = args.root / RUN
    if (run_dir / "bag").is_dir():
        figures = run_dir / "figures"
        subprocess.call([sys.executable, "-m", "goid_curriculum.cli.main", "plot", str(run_dir), "--out", str(figures)])
        for kind in ("goals", "curriculum"):
            drawn = figures / f"{kind}_{RUN}.png"
            if drawn.is_file():
                shutil.copyfile(drawn, args.results / f"free_ant_{kind}_trajectory_s0.png")
                print(f"wrote {args.results / f'free_ant_{kind}_trajectory_s0.png'}")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
