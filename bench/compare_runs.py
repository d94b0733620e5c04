"""Coverage of groups of runs side by side (Fig. 3 style), one line and band per group, from the bags alone.

Each group is a directory of run directories (what `bench/reproduce.py --root` makes), labelled by
`--labels`; e.g. the value-baseline comparison of the point-mass maze:

    .venv/bin/python bench/compare_runs.py bags/baseline/linear bags/baseline/mlp --labels linear mlp \\
        --out results/point_mass_value_baseline.png --title "point_mass_multipath: value baseline"
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from goid_curriculum.runs.plots import coverage_figure
from goid_curriculum.runs.run_data import load_run


def main() -> None:
    """Load every run of each group, print its coverage every 10 iterations, draw the figure."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("groups", nargs="+", type=Path, help="directories holding run directories")
    parser.add_argument("--labels", nargs="+", required=True, help="one label per group")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--title", default="")
    args = parser.parse_args()
    if len(args.labels) != len(args.groups):
        parser.error(f"{len(args.groups)} groups but {len(args.labels)} labels")
    series = {}
    for label, group in zip(args.labels, args.groups):
        runs = sorted(p for p in group.iterdir() if (p / "run.json").is_file())
        if not runs:
            parser.error(f"{group} holds no run directories (with run.json)")
        series[label] = []
        for path in runs:
            run = load_run(path)
            curve = run.coverage_series()
            series[label].append(curve)
            every = [f"{c:.2f}" for i, c in zip(curve.iterations, curve.coverage) if i % 10 == 0]
            print(f"{label:10s} {path.name}: coverage every 10 iterations {' '.join(every)}; "
                  f"final {curve.coverage[-1]:.3f}, max {np.max(curve.coverage):.3f}")
    print(f"wrote {coverage_figure(series, args.out, title=args.title)}")


if __name__ == "__main__":
    main()
