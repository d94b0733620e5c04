"""How stale is a perturbation run's GOID buffer? Read from the run's bag alone.

Per closed iteration it prints the GOID buffer's size, the share of its goals the policy already
reaches (success > success_max at the nearest goal of the last coverage map), how many served goals
were labelled GOID, how many of those lay within `min_distance` of a goal already in the buffer
(Algorithm 1 refuses them), and how many the buffer took in:

    .venv/bin/python bench/buffer_staleness.py bags/diag/default/s0 [--every 10] [--json out.json]

A buffer whose goals are mostly easy serves mostly easy perturbations, so few goals sit at the
frontier; a buffer below its size cap evicts nothing, so its easy goals stay.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from goid_curriculum.curriculum.buffers import pairwise_distances
from goid_curriculum.curriculum.labels import LABEL_GOID
from goid_curriculum.runs.run_data import load_run


def success_at(points: np.ndarray, grid: np.ndarray, success: np.ndarray) -> np.ndarray:
    """Success (N,) of the coverage-grid goal nearest each point."""
    return success[np.argmin(pairwise_distances(points, grid), axis=1)]


def staleness(path: Path, min_distance: float = 0.3, success_max: float = 0.9) -> list[dict[str, float]]:
    """One row per iteration that has a buffer, labels and an earlier coverage map."""
    run = load_run(path)
    buffers = run.goid_buffers
    coverage_iterations = sorted(run.coverage_maps)
    rows = []
    for iteration in sorted(buffers):
        earlier = [c for c in coverage_iterations if c <= iteration]
        if not earlier or iteration not in run.labels or iteration - 1 not in buffers:
            continue
        grid, grid_success = run.coverage_maps[earlier[-1]]
        buffer = buffers[iteration]
        goals, _, labels = run.labels[iteration]
        goid = goals[labels == LABEL_GOID]
        before = buffers[iteration - 1]
        near = (pairwise_distances(goid, before).min(axis=1) < min_distance if len(goid)
                else np.zeros(0, dtype=bool))
        stats = run.curriculum_stats.get(iteration, {})
        rows.append({
            "iteration": iteration,
            "buffer_size": len(buffer),
            "buffer_easy_share": float(np.mean(success_at(buffer, grid, grid_success) > success_max)),
            "goid_labels": int(len(goid)),
            "goid_near_buffer": int(near.sum()),
            "inserted": int(stats.get("goid_buffer/inserted", -1)),
            "coverage_iteration": earlier[-1],
        })
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (or bags)")
    parser.add_argument("--every", type=int, default=10, help="print every N-th iteration")
    parser.add_argument("--min-distance", type=float, default=0.3, help="the buffer's distance filter (m)")
    parser.add_argument("--json", type=Path, help="write every row of every run here")
    args = parser.parse_args()
    everything = {}
    for path in args.runs:
        rows = staleness(path, args.min_distance)
        everything[str(path)] = rows
        print(f"{path}")
        print("  iteration  buffer  easy share  GOID labels  near the buffer  inserted")
        for row in rows:
            if row["iteration"] % args.every == 0:
                print(f"  {row['iteration']:9d}  {row['buffer_size']:6d}  {row['buffer_easy_share']:10.2f}  "
                      f"{row['goid_labels']:11d}  {row['goid_near_buffer']:15d}  {row['inserted']:8d}")
        late = [row for row in rows if row["iteration"] > 10]
        if late:
            labels = sum(row["goid_labels"] for row in late)
            near = sum(row["goid_near_buffer"] for row in late)
            print(f"  after iteration 10: easy share median {np.median([r['buffer_easy_share'] for r in late]):.2f}, "
                  f"GOID labels median {np.median([r['goid_labels'] for r in late]):.0f}, "
                  f"{near / max(labels, 1):.0%} of them near the buffer, "
                  f"insertions mean {np.mean([r['inserted'] for r in late]):.1f}")
    if args.json:
        args.json.write_text(json.dumps(everything, indent=1))


if __name__ == "__main__":
    main()
